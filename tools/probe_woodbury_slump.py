"""The velocity-space (Woodbury) preconditioner on the solver's own Newton matrix: a probe.

    python tools/probe_woodbury_slump.py --res 26 36 50 --rtol 1e-2
    python tools/probe_woodbury_slump.py --res 26 36 50 --rtol 1e-3 --rhs random
    python tools/probe_woodbury_slump.py --res 26 36 50 --rtol 1e-3 --rhs random --inner mgcg
    python tools/probe_woodbury_slump.py --res 26 36 50 --rtol 1e-3 --rhs random --outer gmres \
        --weighted --inner mg --smoother patches-gs --surface-neumann
    python tools/probe_woodbury_slump.py --res 26 36 50 --spectrum

For each resolution the paper's Bingham slump is stepped to ``--t`` (default 0.1 s) and held
right after the stress solve of the step that reaches it (``_common.bingham_slump_at``). The
matrix of that solve's last Newton step (``H``, the solver's own Hessian product: fraction
weights, free surface, walls, the rigid cells' curvature floor; without the 1e-10 proximal
term) is solved for ``-grad Phi`` at the end of the solve (``--rhs random``: a random
right-hand side on the stress unknowns) by CG to a relative residual of ``--rtol`` from 0,
with

* ``jacobi``: the solver's diagonal preconditioner (set up again at the final stresses);
* ``woodbury``: ``P^-1 = Ct^-1 - Ct^-1 B (M/dt + B^T Ct^-1 B)^-1 B^T Ct^-1``, where ``Ct``
  is the part of the potential's curvature that a cell inverts alone (its normal stresses'
  3x3 block, each edge's diagonal: the coupling of a cell's normal and shear stresses
  through ``f''`` is left out; ``--radial`` scales the radial curvature kept) plus a
  pressure curvature ``k`` times the cell's own deviatoric curvature (the few listed cells
  without curvature take the Jacobi diagonal instead). ``P`` is the exact inverse of
  ``B (dt M^-1) B^T + Ct``. The middle (velocity) solve, ``--inner``:

  - ``cg``: CG with the face operator's diagonal, to 1e-10 (P applied exactly);
  - ``mg``: ``--cycles`` V-cycles of a Galerkin multigrid on the faces
    (``_face_multigrid.py``: the face operator assembled by probing, MAC interpolation,
    ``--nu`` sweeps each way of the ``--smoother``, the rigid motions corrected exactly);
  - ``mgcg``: CG preconditioned by that V-cycle, to ``--inner-rtol`` (the outer CG is then
    the flexible, Polak-Ribiere, variant).

``--outer`` chooses the Krylov method around these pieces:

* ``cg``: CG on H with the Woodbury preconditioner above. P^-1 r is the difference of two
  terms each up to ``max eig(Ct^-1 B dt M^-1 B^T)`` times larger than itself, so the velocity
  solve's error comes out amplified by that much;
* ``gmres``: flexible GMRES on the saddle system H is the Schur complement of,
  ``K = [[C, B], [B^T, -M/dt]]`` on (stresses, velocities), preconditioned by the same block
  factorization with the velocity kept (``P = [[Ct, B], [B^T, -M/dt]]`` applied with the
  velocity solve), ``--weighted``: its residual measured with the inverse diagonals of H and
  of the face operator. The velocity solve's error now enters as the error of one block,
  not amplified;
* ``minres``: MINRES on K with the block-diagonal ``diag(Ct^-1, A^-1)`` (``--exact-c11``:
  the stress block solved exactly, C plus the pressure curvature);
* ``minres3``: MINRES on K with deviatoric stresses, velocities and pressures in three
  blocks, the pressure's by Cahouet and Chabard's sum ``gamma / c3 + L^-1`` (``--gamma``).

Each stops on the stress residual, ``|r - H s| <= rtol |r|``, as the CG does.

``--kernel-face-operator`` takes the face operator from the package's stencil kernel
(:mod:`taichi_vp.face_operator`, assembled element by element) instead of probing, prints
its largest difference from the probed matrix and the times of its setup and product
against a product with H; with ``--smoother patches-gs`` the finest level's sweeps are
the package's kernel too (:mod:`taichi_vp.face_smoother`), checked against the probe's.

Where the count grows from (the spectrum of ``P^-1 H``), with ``--outer cg --inner cg``:

* ``--ritz``: the extremes of that spectrum from the CG's Lanczos coefficients (converge
  far, ``--rtol 1e-8``), and for each extreme mode the shares of its curvature in the
  pressure term and in ``B D B^T``, of its stresses in pressures, in cut cells and in
  cells without ``f''``; ``--ritz-jacobi``: Jacobi's extremes too;
* ``--ct schwarz-weighted`` (or ``schwarz``): ``Ct^-1`` replaced by an additive Schwarz
  inverse of C over each cell's patch (its three normal stresses and twelve edges, each
  edge weighted 1/2, or 1), so that the normal-shear coupling is kept; ``--ct
  index-blocks``: block Jacobi over each storage index's six stresses instead; the face
  operator follows (probed with period 5), unless ``--a-from-block``; with ``--inner mg``,
  ``--coarse-from-block`` makes its coarse levels from the block Ct's face operator;
* ``--exact-stress`` (``--outer gmres``): the factorization's stress solves exact, the
  face operator still the block ``Ct``'s.

``--spectrum`` instead assembles ``H`` (a column per stress unknown) and prints the
eigenvalues of ``D^-1/2 H D^-1/2`` (D its diagonal, which is Jacobi's): the extremes, how
many lie below 1e-3 and 1e-2, and for the smallest modes the share of their curvature that
comes from ``B dt M^-1 B^T``.

Numpy around the solver's kernels, not a solver option: it measures what a preconditioner
would do before one is built."""

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from _common import bingham_slump_at, scene_at  # noqa: E402
from _face_multigrid import Hierarchy, Sparse  # noqa: E402
from taichi_vp.layout import PAD  # noqa: E402

E = np.ones(3) / np.sqrt(3.0)     # the direction of a cell's mean normal stress (pressure)


def ritz_extremes(coeffs, vectors=None):
    """The smallest and largest eigenvalues of the Lanczos matrix that a PCG's (alpha,
    beta) pairs define: estimates of the extremes of the preconditioned operator's
    spectrum (exact ones once CG has converged far). With the PCG's ``vectors`` (its
    z / sqrt(r.z)), also the two Ritz vectors: (low, high, x_low, x_high)."""
    a = np.array([c[0] for c in coeffs])
    bt = np.array([c[1] for c in coeffs])
    n = len(a)
    T = np.zeros((n, n))
    for j in range(n):
        T[j, j] = 1.0 / a[j] + (bt[j - 1] / a[j - 1] if j else 0.0)
        if j + 1 < n:
            T[j, j + 1] = T[j + 1, j] = np.sqrt(bt[j]) / a[j]
    if vectors is None:
        ev = np.linalg.eigvalsh(T)
        return float(ev[0]), float(ev[-1])
    ev, Y = np.linalg.eigh(T)
    V = [(-1) ** j * vectors[j] for j in range(n)]
    ritz = [sum(Y[j, i] * V[j] for j in range(n)) for i in (0, n - 1)]
    return float(ev[0]), float(ev[-1]), ritz[0], ritz[1]


def cg(A, b, M, rtol, maxit, flexible=False, coeffs=None, vectors=None):
    """PCG from 0; ``flexible``: Polak-Ribiere beta, for a preconditioner that varies;
    ``coeffs``: a list each iteration's (alpha, beta) is appended to (see ritz_extremes),
    ``vectors``: one its z / sqrt(r.z) are."""
    r_prev = None
    x = np.zeros_like(b)
    r = b.copy()
    z = M(r)
    p = z.copy()
    rz = float((r * z).sum())
    if vectors is not None:
        vectors.append(z / np.sqrt(rz))
    nb = np.sqrt(float((b * b).sum()))
    for it in range(1, maxit + 1):
        Ap = A(p)
        pap = float((p * Ap).sum())
        if pap <= 0.0:
            return x, it, "breakdown"
        a = rz / pap
        x += a * p
        if flexible:
            r_prev = r.copy()
        r -= a * Ap
        if np.sqrt(float((r * r).sum())) <= rtol * nb:
            return x, it, "converged"
        z = M(r)
        rz2 = float((r * z).sum())
        beta = (rz2 - float((r_prev * z).sum())) / rz if flexible else rz2 / rz
        if coeffs is not None:
            coeffs.append((a, beta))
        if vectors is not None:
            vectors.append(z / np.sqrt(rz2))
        p = z + beta * p
        rz = rz2
    return x, maxit, "capped"


def ct_inverse(coef, sig, smask, radial, k, deviatoric=False):
    """The inverse of Ct, the part of the potential's curvature that a cell inverts alone:
    a cell's normal block ``coef3 Qn + radial coef1 qs qs^T + k coef3 E E^T``, an edge's
    diagonal. ``deviatoric``: the normal block's pseudo-inverse without the pressure term.
    Returns (the inverse as a function on stress arrays, the cells inverted, coef3)."""
    from taichi_vp.layout import EDGE_CELLS
    Qn = (np.array([[2, -1, -1], [-1, 2, -1], [-1, -1, 2]]) / 6.0)
    qs = sig[..., :3] @ Qn
    c1 = radial * coef[..., 1]
    c3 = coef[..., 3]
    blk = (c3[..., None, None] * Qn + c1[..., None, None] * qs[..., :, None] * qs[..., None, :]
           + (np.ones_like(c3) if deviatoric else k * c3)[..., None, None] * np.outer(E, E))
    cell = smask[..., 0] & (c3 > 0.0)   # (a listed cell without curvature: none inverted)
    blk_inv = np.zeros_like(blk)
    blk_inv[cell] = np.linalg.inv(blk[cell])
    if deviatoric:
        # the deviatoric block alone: its pseudo-inverse (E is an eigenvector of blk, value 1)
        blk_inv[cell] -= np.outer(E, E)
    edge_inv = np.zeros(smask.shape[:3] + (3,))
    for s in range(3, 6):
        d = np.zeros(smask.shape[:3])
        for off in EDGE_CELLS[s]:
            sh = tuple(-v for v in off)
            d += 0.25 * np.roll(c3, sh, (0, 1, 2)) \
                + np.roll(c1, sh, (0, 1, 2)) * sig[..., s] ** 2 / 16.0
        ok = smask[..., s] & (d > 0.0)
        edge_inv[..., s - 3][ok] = 1.0 / d[ok]

    def apply(x):
        y = np.zeros_like(x)
        y[..., :3] = np.einsum("...ij,...j->...i", blk_inv, x[..., :3])
        y[..., 3:] = edge_inv * x[..., 3:]
        return y * smask

    return apply, cell, c3


def _stress_probes(C, smask):
    """C (a function on stress arrays) probed with period 3 along each axis, one stress
    component at a time: yields (component, colour, the indices probed, C of the probe).
    C's entries couple unknowns within one index, so a probe's response at an unknown
    comes from the one probed index within reach."""
    idx = np.indices(smask.shape[:3])
    for comp in range(6):
        for col in np.ndindex(3, 3, 3):
            sel = (idx[0] % 3 == col[0]) & (idx[1] % 3 == col[1]) & (idx[2] % 3 == col[2])
            e = np.zeros(smask.shape)
            e[..., comp] = sel
            yield comp, col, sel, C(e * smask)


def ct_schwarz(C, smask, cell, pen, weighted=False):
    """An additive Schwarz inverse of C plus the pressure curvature ``pen`` (a cell
    array): ``sum over the cells with curvature of R_c^T D M_c^-1 D R_c``, M_c the
    restriction of C to a cell's patch (its three normal stresses and its twelve edges),
    the pressure curvature added to its normal block; ``weighted``: D = 1/2 on the edges
    (each lies in up to four patches), ``"count"``: 1/sqrt(the patches that hold the edge)
    (taichi_vp.stress_patches' weights), else 1. C is probed (:func:`_stress_probes`).
    Returns the inverse as a function on stress arrays (0 on unknowns no patch holds)."""
    from taichi_vp.layout import CELL_EDGES
    resp = np.zeros((6, 3, 3, 3) + smask.shape)       # [component, colour] -> C of the probe
    for comp, col, _, y in _stress_probes(C, smask):
        resp[(comp,) + col] = y
    slots = [(s, (0, 0, 0)) for s in range(3)] + \
        [(s, o) for s in range(3, 6) for o in CELL_EDGES[s]]
    cells = np.argwhere(cell)
    nc, ns = len(cells), len(slots)
    J = [cells + np.array(o) for _, o in slots]            # each slot's index, per cell
    valid = np.stack([smask[j[:, 0], j[:, 1], j[:, 2], s] for j, (s, _) in zip(J, slots)], 1)
    M = np.zeros((nc, ns, ns))
    for b, (sb, _) in enumerate(slots):
        cb = J[b] % 3                                      # slot b's colour, per cell
        for a, (sa, _) in enumerate(slots):
            ja = J[a]
            M[:, a, b] = resp[sb, cb[:, 0], cb[:, 1], cb[:, 2], ja[:, 0], ja[:, 1], ja[:, 2], sa]
    Pn = np.outer(np.ones(3), np.ones(3)) / 3.0         # E E^T
    M[:, :3, :3] += pen[cells[:, 0], cells[:, 1], cells[:, 2]][:, None, None] * Pn
    vm = valid[:, :, None] & valid[:, None, :]
    M = np.where(vm, M, 0.0) + np.where(~valid, 1.0, 0.0)[:, :, None] * np.eye(ns)
    Minv = np.linalg.inv(M)
    if weighted == "count":
        held = np.zeros(smask.shape, int)               # the patches holding each edge
        for j, (s, _) in zip(J, slots):
            if s >= 3:
                np.add.at(held, (j[:, 0], j[:, 1], j[:, 2], np.full(nc, s)), 1)
        D = np.stack([np.ones(nc) if s < 3 else
                      1.0 / np.sqrt(np.maximum(held[j[:, 0], j[:, 1], j[:, 2], s], 1))
                      for j, (s, _) in zip(J, slots)], 1)
        Minv = Minv * (D[:, :, None] * D[:, None, :])
    else:
        D = np.where(np.arange(ns) < 3, 1.0, 0.5 if weighted else 1.0)
        Minv = Minv * (D[:, None] * D[None, :])

    def apply(x):
        xs = np.stack([x[j[:, 0], j[:, 1], j[:, 2], s] for j, (s, _) in zip(J, slots)], 1)
        ys = np.einsum("cab,cb->ca", Minv, np.where(valid, xs, 0.0)) * valid
        y = np.zeros_like(x)
        for a, (sa, _) in enumerate(slots):
            j = J[a]
            np.add.at(y, (j[:, 0], j[:, 1], j[:, 2], np.full(nc, sa)), ys[:, a])
        return y * smask

    return apply


def ct_index_blocks(C, smask, cell, pen):
    """Block Jacobi of C plus the pressure curvature ``pen`` over the storage indices: each
    index's six stresses (its cell's three normal stresses and the three edges stored with
    it) as one block, so that a cell's normal-shear coupling to those three edges, and
    theirs to one another, are kept (a partition: no overlap). C is probed
    (:func:`_stress_probes`). Returns the inverse as a function on stress arrays."""
    M = np.zeros(smask.shape[:3] + (6, 6))
    for comp, _, sel, y in _stress_probes(C, smask):
        M[sel, :, comp] = y[sel]
    M[..., :3, :3] += pen[..., None, None] * np.ones((3, 3)) / 3.0 * cell[..., None, None]
    vm = smask[..., :, None] & smask[..., None, :]
    M = np.where(vm, M, 0.0) + np.where(~smask, 1.0, 0.0)[..., :, None] * np.eye(6)
    # a listed cell without curvature has no normal block: none inverted (as in Ct)
    bare = smask[..., 0] & ~cell
    M[bare, :3, :] = 0.0
    M[bare, :, :3] = 0.0
    M[bare, :3, :3] = np.eye(3)
    Minv = np.linalg.inv(M)
    keep = smask.copy()
    keep[bare, :3] = False

    def apply(x):
        y = np.einsum("...ab,...b->...a", Minv, np.where(keep, x, 0.0))
        return np.where(keep, y, 0.0)

    return apply


def minres(K, b, Minv, maxit, done):
    """Preconditioned MINRES from 0 (Paige and Saunders' recurrences, in the form of Elman,
    Silvester and Wathen): K symmetric, Minv symmetric positive definite. ``done(x)`` is
    asked after each iteration whether the iterate is good enough (the caller's own test);
    returns (x, iterations, state)."""
    x = np.zeros_like(b)
    v_old = np.zeros_like(b)
    v = b.copy()
    z = Minv(v)
    gamma = np.sqrt(float(v @ z))
    gamma_old = 1.0
    eta = gamma
    s_old = s = 0.0
    c_old = c = 1.0
    w_old = np.zeros_like(b)
    w = np.zeros_like(b)
    for it in range(1, maxit + 1):
        z = z / gamma
        Kz = K(z)
        delta = float(Kz @ z)
        v_new = Kz - (delta / gamma) * v - (gamma / gamma_old) * v_old
        z_new = Minv(v_new)
        gamma_new = np.sqrt(max(float(z_new @ v_new), 0.0))
        a0 = c * delta - c_old * s * gamma
        a1 = np.sqrt(a0 * a0 + gamma_new * gamma_new)
        a2 = s * delta + c_old * c * gamma
        a3 = s_old * gamma
        c_new, s_new = a0 / a1, gamma_new / a1
        w_new = (z - a3 * w_old - a2 * w) / a1
        x = x + c_new * eta * w_new
        eta = -s_new * eta
        if done(x):
            return x, it, "converged"
        if gamma_new == 0.0:
            return x, it, "breakdown"
        v_old, v, z = v, v_new, z_new
        gamma_old, gamma = gamma, gamma_new
        c_old, c, s_old, s = c, c_new, s, s_new
        w_old, w = w, w_new
    return x, maxit, "capped"


def fgmres(K, b, Pinv, maxit, done, weight=None):
    """Flexible GMRES from 0, without restarts (right preconditioning, the preconditioned
    directions kept, so the iterate is at hand after each step for ``done(x)``). It
    minimizes the residual in the norm ``sqrt(r . weight r)`` (weight: a positive vector;
    None for the Euclidean). The package's (:func:`taichi_vp.saddle.fgmres`) with the
    probe's interface; returns (x, iterations, state)."""
    from taichi_vp.saddle import fgmres as package_fgmres
    wt = np.ones_like(b) if weight is None else weight

    def op(v):
        z = Pinv(v)
        return z, K(z)

    x, its, ok = package_fgmres(op, b, wt, lambda y: 0.0 if done(y) else 1.0, 0.5, maxit,
                                maxit)
    return x, its, "converged" if ok else ("capped" if its >= maxit else "breakdown")


def face_matrix(A, fmask, reach=1):
    """The face operator A (a function on face arrays) as a sparse matrix on the active
    faces, by probing: a face's row reaches faces at most ``reach`` indices away along each
    axis (one with the block Ct: through the stresses of its two cells and four edges of
    each family; two with the Schwarz Ct's patches), so faces ``2 reach + 1`` apart along
    every axis never share a row. (The same holds for H on the stress unknowns: ``fmask``
    may have any number of components.) Returns (matrix, logical indices of the faces,
    their component, the mask that flattens a face array onto them)."""
    where = np.argwhere(fmask)                      # (i, j, k, c), C order = fmask order
    nf = len(where)
    ids = -np.ones(fmask.shape, np.int64)
    ids[fmask] = np.arange(nf)
    shape = np.array(fmask.shape[:3])
    R = where[:, :3]
    rows, cols, vals = [], [], []
    idx = np.indices(fmask.shape[:3])
    for c0 in range(fmask.shape[-1]):
        m = 2 * reach + 1                 # (reach: how far a row reaches along an axis)
        for col in np.ndindex(m, m, m):
            e = np.zeros(fmask.shape)
            sel = (idx[0] % m == col[0]) & (idx[1] % m == col[1]) & (idx[2] % m == col[2])
            e[..., c0][sel] = 1.0
            e *= fmask
            y = A(e)[fmask]
            d = (np.array(col)[None, :] - R) % m
            d = np.where(d > reach, d - m, d)
            F = R + d
            ok = np.all((F >= 0) & (F < shape[None, :]), axis=1) & (y != 0.0)
            src = np.full(nf, -1, np.int64)
            src[ok] = ids[F[ok, 0], F[ok, 1], F[ok, 2], c0]
            ok &= src >= 0
            rows.append(np.nonzero(ok)[0])
            cols.append(src[ok])
            vals.append(y[ok])
    M = Sparse(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), nf)
    return M, R - PAD, where[:, 3], fmask


def median_s(fn, reps=5):
    """The median wall time (s) of ``reps`` calls of fn."""
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def kernel_face_matrix(so, sdt, fmask, k, radial, faces):
    """The face operator from :class:`taichi_vp.face_operator.FaceOperator` (the stencil
    kernel; the probe's own Ct when ``mass_floor`` is 0), as a Sparse matrix in the
    ordering of :func:`face_matrix`. Returns (matrix, median seconds of its setup, the
    operator)."""
    from taichi_vp.face_operator import FaceOperator
    fop = FaceOperator(so.grid, k=k, radial=radial)
    setup_s = median_s(lambda: fop.setup(so, sdt))

    # against the Newton matrix's own product, same process, same listed indices
    ws = so.grid.w_stress.to_numpy()
    so.cg.p.from_numpy(np.random.default_rng(7).standard_normal(ws.shape) * (ws > 0))
    h_s = median_s(lambda: so.hessian_product(so.cg.p, so.cg.hp, sdt, eps=0.0), 20)
    so.tv.from_numpy(np.random.default_rng(8).standard_normal(fmask.shape) * fmask)
    a_s = median_s(lambda: fop.apply(so, so.tv, so.tv2), 20)
    print(f"    a product with H {h_s * 1e3:.2f} ms, with the face stencil {a_s * 1e3:.2f} ms "
          f"(medians of 20); the stencil's setup {setup_s / h_s:.1f} products with H",
          flush=True)
    st = fop.stencil_numpy()                              # (q, c, c2, a, b, e)
    act = so.act.to_numpy()[:fop.n]
    nf = int(fmask.sum())
    ids = -np.ones(fmask.shape, np.int64)
    ids[fmask] = np.arange(nf)
    q, c, c2, a, b, e = np.nonzero(st)
    I = act[q]
    J = I + np.stack([a, b, e], 1) - 1
    shape = np.array(fmask.shape[:3])
    n = shape - 2 * PAD - 1
    for d in range(3):
        if so.grid.walls.periodic(d):                      # wrap
            J[:, d] = (J[:, d] - PAD) % n[d] + PAD
    rows = ids[I[:, 0], I[:, 1], I[:, 2], c]
    cols = ids[J[:, 0], J[:, 1], J[:, 2], c2]
    assert (rows >= 0).all() and (cols >= 0).all(), "a stencil entry off the active faces"
    return Sparse(rows, cols, st[q, c, c2, a, b, e], nf), setup_s, fop


def kernel_levels(so, fop, hier):
    """The coarse levels' operators by the package's Galerkin kernel
    (:class:`taichi_vp.face_multigrid.CoarseLevel`), checked against the probe's and
    timed (the median of 5 builds of all levels below the finest but the coarsest)."""
    from taichi_vp.face_multigrid import CoarseLevel
    g = so.grid
    serial = bool(so.serial_kernels())
    levels = []
    n = g.n
    for _ in range(len(hier.levels) - 1):
        levels.append(CoarseLevel(n, g.real))
        n = levels[-1].n
    def build():
        fine = fop.level(so)
        for lv in levels:
            lv.build(fine, True, serial)
            fine = lv.level()

    build_s = median_s(build)
    worst = 0.0
    for lvl, lv in enumerate(levels, start=1):
        ex = lv.exists.to_numpy() > 0
        ids = -np.ones(ex.shape, np.int64)
        ids[ex] = np.arange(ex.sum())
        st = lv.stencil_numpy()
        act = lv.act.to_numpy()[:lv.n_act]
        q, c, c2, a, b, e = np.nonzero(st)
        I = act[q]
        J = I + np.stack([a, b, e], 1) - 2
        Ak = Sparse(ids[I[:, 0], I[:, 1], I[:, 2], c], ids[J[:, 0], J[:, 1], J[:, 2], c2],
                    st[q, c, c2, a, b, e], int(ex.sum()))
        Ap = hier.levels[lvl][0]
        y = np.random.default_rng(10 + lvl).standard_normal(Ap.n)
        assert Ak.n == Ap.n, (lvl, Ak.n, Ap.n)
        worst = max(worst, float(np.abs(Ak @ y - Ap @ y).max() / np.abs(Ap.diag).max()))
    print(f"    Galerkin kernel: levels {[lv.faces() for lv in levels]} faces, "
          f"{build_s * 1e3:.1f} ms (median of 5), largest difference from the "
          f"probe's {worst:.1e} of the largest diagonal entry", flush=True)


def kernel_vcycle(so, fop, hier, fmask, nu, coarsest, coarse_nu=None):
    """The whole V-cycle by the package's kernels (:class:`taichi_vp.face_vcycle.
    FaceMultigrid`), checked against the probe's, timed against a product with H, and
    used in its place from here on."""
    from taichi_vp.face_vcycle import FaceMultigrid
    mg = FaceMultigrid(so.grid, nu=nu, coarsest=coarsest, coarse_nu=coarse_nu)
    setup_s = median_s(lambda: mg.setup(so, fop), 3)
    bf, xf = so.tv, so.tv2

    def vcycle(b):
        full = np.zeros(fmask.shape)
        full[fmask] = b
        bf.from_numpy(full)
        mg.vcycle(bf, xf)
        return xf.to_numpy()[fmask]

    b = np.random.default_rng(11).standard_normal(hier.levels[0][0].n)
    want = hier.vcycle(b)
    err = np.abs(vcycle(b) - want).max() / np.abs(want).max()
    if coarse_nu is not None and coarse_nu != nu:
        err = float("nan")            # (another cycle than the probe's: nothing to compare)
    cycle_s = median_s(lambda: mg.vcycle(bf, xf))
    print(f"    V-cycle kernels: {len(mg.levels)} levels, setup {setup_s * 1e3:.1f} ms "
          f"(median of 3, the face operator's excluded), a V-cycle "
          f"{cycle_s * 1e3:.2f} ms (median of 5), relative difference from the "
          f"probe's {err:.1e}", flush=True)
    hier.vcycle = lambda b, lvl=0: vcycle(b)


def kernel_smoother(so, fop, hier, fmask):
    """The finest level's Gauss-Seidel sweeps by the package's kernel
    (:class:`taichi_vp.face_smoother.EdgePatchGS`, the same patches in the same order),
    checked against the probe's sweep once and timed against a product with H."""
    from taichi_vp.face_smoother import EdgePatchGS
    gs = EdgePatchGS()
    t0 = time.perf_counter()
    gs.setup(fop.level(so), bool(so.serial_kernels()))
    setup_s = time.perf_counter() - t0
    bf, xf = so.tv, so.tv2

    def sweep(b, x, reverse=False):
        full = np.zeros(fmask.shape)
        full[fmask] = b
        bf.from_numpy(full)
        full[fmask] = x
        xf.from_numpy(full)
        gs.sweep(bf, xf, reverse)
        return xf.to_numpy()[fmask]

    rng = np.random.default_rng(9)
    b, x = rng.standard_normal(hier.levels[0][0].n), rng.standard_normal(hier.levels[0][0].n)
    want = hier.patches[0].sweep(b, x, reverse=True)
    err = np.abs(sweep(b, x, True) - want).max() / np.abs(want).max()
    sweep_s = median_s(lambda: gs.sweep(bf, xf))
    print(f"    patch Gauss-Seidel kernel: setup {setup_s * 1e3:.1f} ms, a sweep "
          f"{sweep_s * 1e3:.2f} ms (median of 5), relative difference from the "
          f"probe's sweep {err:.1e}", flush=True)
    hier.patches[0].sweep = sweep


def plug_rigid_modes(coef, wc, coords, comp, floor, verbose=False, min_cells=8):
    """The six rigid motions of each connected region of stiff cells (fluid cells whose
    Newton curvature is the floor: the rigid ones and those just yielded), on the faces of
    its cells: the motions of a stiff plug within softer fluid, which only the soft layer
    around it resists."""
    from _face_multigrid import label_regions, rigid_modes
    rigid = (wc > 0.0) & (coef[..., 3] <= 1.0001 * floor * wc)
    lab = label_regions(rigid)
    st = coords + PAD                                  # storage indices of the faces
    cols = []
    sizes = []
    for r in range(1, lab.max() + 1):
        cells = lab == r
        if cells.sum() < min_cells:
            continue
        sizes.append(int(cells.sum()))
        lower = st.copy()
        lower[np.arange(len(comp)), comp] -= 1         # a face's two cells: I and I - e_c
        on = cells[st[:, 0], st[:, 1], st[:, 2]] | cells[lower[:, 0], lower[:, 1], lower[:, 2]]
        Z = rigid_modes(coords, comp) * on[:, None]
        cols.append(Z)
    if verbose:
        print(f"    rigid regions (cells): {sizes}", flush=True)
    return np.concatenate(cols, 1) if cols else None


def vcycle_work(hier):
    """Multiply-adds of one V-cycle, level by level: each sweep (Gauss-Seidel patches: each
    patch's rows and its small inverse; damped Jacobi: a residual and a scaling), the
    residuals, the rigid corrections, the transfers, the dense solve at the coarsest."""
    total = 0
    for lvl, (A, _, _, P) in enumerate(hier.levels):
        if P is None:
            total += 2 * A.n * A.n
            break
        pt = hier.patches[lvl]
        if pt is None:
            sweep = len(A.vals) + A.n
        else:
            nnz_row = np.diff(np.searchsorted(A.rows, np.arange(A.n + 1)))
            sweep = int((nnz_row[pt.safe] * pt.valid).sum()) + int((pt.valid.sum(1) ** 2).sum())
        total += 2 * hier.nu * sweep
        Z = hier.rigid[lvl]
        zq = 0 if Z is None else 2 * (len(A.vals) + 2 * Z.size)
        total += len(A.vals) + zq + 2 * P[1].size      # residual, rigid, the transfers
    return total


def vcycle_rate(A, hier, its=8):
    """The V-cycle's contraction in the energy norm, iterating on A x = 0 from random."""
    x = np.random.default_rng(2).standard_normal(A.n)
    e0 = float(x @ (A @ x))
    for _ in range(its):
        x -= hier.vcycle(A @ x)
    return (float(x @ (A @ x)) / e0) ** (0.5 / its)


def measure(res, o):
    """One resolution's CG counts; o: the command line's options (see main)."""
    t, k, rtol, verbose, rhs_kind = o.t, o.k, o.rtol, o.verbose, o.rhs
    inner_kind, nu, cycles, radial, inner_rtol = o.inner, o.nu, o.cycles, o.radial, o.inner_rtol
    diagnose, surface_block, rigid, interp = o.diagnose, o.surface_block, not o.no_rigid, o.interp
    smoother, coarsest, plug_modes = o.smoother, o.coarsest, o.plug_modes
    surface_neumann, mass_floor = o.surface_neumann, o.mass_floor
    from taichi_vp import operators as ops

    newton = []

    def snapshot(solver):               # the coefficients of each Newton matrix of the step
        newton.append((solver.coef.to_numpy(), solver.sigma.to_numpy()))

    sim, dt = scene_at(o.scene, res, t, snapshot if o.stale is not None else None)
    so = sim.win.solver
    g = so.grid
    sdt = dt / so.density
    inv_h = 1.0 / g.h
    ws = g.w_stress.to_numpy()
    wf = g.w_face.to_numpy()
    coef = so.coef.to_numpy()
    sig = so.sigma.to_numpy()
    smask = ws > 0.0
    fmask = wf > 0.0
    x_in = so.cg.p
    out = so.cg.hp
    tmp_s = so.tv  # (3-vector faces) scratch
    vel = so.tv2
    so.precond.setup(so)      # (its diagonal was set before the last line search)
    pinv = so.precond.diagonal.to_numpy()
    if rhs_kind == "gradient":
        rhs = -so.grad.to_numpy() * smask     # the last Newton step's right-hand side
    else:
        rhs = np.random.default_rng(0).standard_normal(ws.shape) * smask
        # not on the listed cells without curvature: with no fluid face either, their
        # normal stresses are a null space of H (the solver's proximal term aside)
        c3_ = coef[..., 3]
        rhs[..., :3] *= (c3_ > 0.0)[..., None]
    stress_nd = so.cg.z

    def H(x):
        x_in.from_numpy(x)
        so.hessian_product(x_in, out, sdt, eps=0.0)
        return out.to_numpy() * smask

    def B(v):
        vel.from_numpy(v * fmask)
        ops.fill_face_ghosts(vel, g.walls_vec)
        ops.strain_plus_potential(vel, so.sigma, so.sigma, so.coef, g.w_stress, so.diag_b,
                                  stress_nd, inv_h, 0.0, ops.MODE_STRAIN)
        return stress_nd.to_numpy() * smask

    def BT(x):
        stress_nd.from_numpy(x * smask)
        so._divergence(stress_nd, tmp_s)
        return tmp_s.to_numpy() * fmask

    three_field = o.outer == "minres3"
    Ct_inv, cell, c3 = ct_inverse(coef, sig, smask, radial, k, three_field)
    Ct_block = Ct_inv
    if o.ct != "block":
        d_face_ = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)
        C_ = lambda x: H(x) - B(d_face_ * BT(x))  # noqa: E731
        if o.ct == "index-blocks":
            Ct_inv = ct_index_blocks(C_, smask, cell, k * c3)
        else:
            Ct_inv = ct_schwarz(C_, smask, cell, k * c3, weighted=o.ct == "schwarz-weighted")

    # the preconditioner's face mass: the fractions', or at least mass_floor of a full face
    # (then P approximates H there instead of being exact)
    mass = np.where(fmask, np.maximum(wf, mass_floor) / sdt, 0.0)
    inner = []

    Ct_face = Ct_block if o.a_from_block else Ct_inv

    def A(v):
        return (mass * v + BT(Ct_face(B(v)))) * fmask

    V = so.rheology.mubar * dt / (so.density * g.h ** 2)    # the viscous number
    # A assembled (its diagonal preconditions the exact velocity solve)
    A_sp, coords, comp, faces = face_matrix(A, fmask, 1 if Ct_face is Ct_block else 2)
    if verbose:
        print(f"    face operator: {len(A_sp.vals) / A_sp.n:.1f} entries a row", flush=True)
    if o.kernel_face_operator:
        # the same operator from the package's stencil kernel (assembled element by element)
        A_k, assemble_s, fop = kernel_face_matrix(so, sdt, fmask, k, radial, faces)
        err = np.abs((A_k @ np.ones(A_k.n)) - (A_sp @ np.ones(A_sp.n))).max()
        y = np.random.default_rng(6).standard_normal(A_sp.n)
        err = max(err, float(np.abs(A_k @ y - A_sp @ y).max()))
        print(f"    face operator kernel: {assemble_s * 1e3:.1f} ms (median of 5), "
              f"largest difference from probing {err / np.abs(A_sp.diag).max():.1e} of the "
              f"largest diagonal entry", flush=True)
        A_sp = A_k
    diag_a = np.zeros(wf.shape)
    diag_a[faces] = A_sp.diag
    inv_diag_a = np.where(fmask & (diag_a > 0.0), 1.0 / np.where(diag_a > 0.0, diag_a, 1.0), 0.0)

    # listed cells without curvature (no fluid cell of the grid's interior): Jacobi there
    bare = np.zeros(ws.shape, bool)
    bare[..., :3] = (smask[..., 0] & ~cell)[..., None]

    if inner_kind in ("mg", "mgcg"):
        t0 = time.perf_counter()
        block = None
        if surface_block < 1.0:
            block = np.nonzero(wf[faces] < surface_block)[0]
        modes = None
        if plug_modes:
            modes = plug_rigid_modes(coef, g.w_cell.to_numpy(), coords, comp,
                                     so.options.rigid_curvature / so.rheology.mubar, verbose)
        A_mg = A_sp
        if o.stale is not None:
            # the hierarchy of an earlier Newton matrix of the step, for the final one
            c_old, s_old = newton[o.stale]
            Ct_old = ct_inverse(c_old, s_old, smask, radial, k, three_field)[0]
            A_mg = face_matrix(lambda v: (mass * v + BT(Ct_old(B(v)))) * fmask, fmask)[0]
            if verbose:
                print(f"    hierarchy from Newton matrix {o.stale} of {len(newton)}")
        coarse_from = None
        if o.coarse_from_block and Ct_face is not Ct_block:
            coarse_from = face_matrix(lambda v: (mass * v + BT(Ct_block(B(v)))) * fmask,
                                      fmask)[0]
        if o.hierarchy_from_block and Ct_face is not Ct_block:
            # every level from the block Ct's face operator; the residuals of the later
            # cycles (--cycles) with Ct's own: a defect correction around the block V-cycle
            A_mg = face_matrix(lambda v: (mass * v + BT(Ct_block(B(v)))) * fmask, fmask)[0]
        hier = Hierarchy(A_mg, coords, comp, nu=nu, block=block, rigid=rigid, modes=modes,
                         linear=interp == "linear", smoother=smoother, coarsest=coarsest,
                         surface_neumann=surface_neumann, coarse_from=coarse_from)
        if o.kernel_face_operator and o.stale is None:
            if surface_neumann and interp == "linear" and mass_floor == 0.0:
                kernel_levels(so, fop, hier)
            if smoother == "patches-gs":
                kernel_smoother(so, fop, hier, fmask)
                if surface_neumann and interp == "linear" and mass_floor == 0.0 and \
                        rigid and modes is None and block is None:
                    kernel_vcycle(so, fop, hier, fmask, nu, coarsest, o.coarse_nu)
        setup_s = time.perf_counter() - t0
        rho = vcycle_rate(A_sp, hier)
        if o.work:
            H_sp = face_matrix(H, smask)[0]
            y = np.random.default_rng(5).standard_normal(ws.shape) * smask
            assert np.allclose(H_sp @ y[smask], H(y)[smask]), "H reaches further"
            work = vcycle_work(hier)
            print(f"    work: H {len(H_sp.vals)} nonzeros ({len(H_sp.vals) / H_sp.n:.1f} a row), "
                  f"face operator {len(A_sp.vals)} ({len(A_sp.vals) / A_sp.n:.1f} a row); "
                  f"a V-cycle {work} multiply-adds = {work / len(H_sp.vals):.1f} products "
                  f"with H, {work / len(A_sp.vals):.1f} with the face operator", flush=True)
        if diagnose:
            # the largest ratio of the viscous part of A to its mass part: how much the
            # preconditioner can amplify the velocity solve's error (P^-1 lies between
            # P^-1 exact and rho Ct^-1 + (1 - rho) P^-1 exact, and Ct^-1 P = I + Ct^-1 B D B^T)
            mv = mass[faces]
            y = np.random.default_rng(4).standard_normal(A_sp.n)
            lam = 0.0
            for _ in range(60):
                z = (A_sp @ y - mv * y) / mv
                lam = float(np.linalg.norm(z) / np.linalg.norm(y))
                y = z / np.linalg.norm(z)
            print(f"    largest eigenvalue of M^-1 B^T Ct^-1 B (dt): {lam:.3g} (V {V:.0f})",
                  flush=True)
            x = np.random.default_rng(3).standard_normal(A_sp.n)
            for _ in range(30):
                x -= hier.vcycle(A_sp @ x)
                x /= np.sqrt(x @ (A_sp @ x))
            wfv = wf[faces]
            en = x * (A_sp @ x)
            for lo_, hi_ in ((0, 0.1), (0.1, 0.5), (0.5, 0.99), (0.99, 2)):
                sel = (wfv > lo_) & (wfv <= hi_)
                print(f"    slowest mode: faces with W_f in ({lo_}, {hi_}]: {sel.sum()} faces,"
                      f" {en[sel].sum():.2f} of its energy", flush=True)
            print("    by component", [round(float(en[comp == c].sum()), 2) for c in range(3)])
            top = np.argsort(-np.abs(en))[:8]
            for f in top:
                print(f"    face {comp[f]} at {tuple(int(v) for v in coords[f])}: energy "
                      f"{en[f]:.3f}, W_f {wfv[f]:.3f}, mass / diagonal "
                      f"{mass[faces][f] / A_sp.diag[f]:.2e}")
            dd = A_sp.diag
            print("    slow mode: x.Ax / x.Dx =", float(x @ (A_sp @ x)) / float(x @ (dd * x)))
        if verbose:
            print("    entries a row by level: " + ", ".join(
                f"{len(lv[0].vals) / lv[0].n:.0f}" for lv in hier.levels), flush=True)
            print(f"    face multigrid: levels {hier.sizes}, setup {setup_s:.1f} s, "
                  f"V-cycle contraction {rho:.3f}", flush=True)
            for lv, pt in enumerate(hier.patches):
                if pt is not None:
                    print(f"    level {lv}: {len(pt.ids)} patches, {int(pt.valid.sum())} "
                          f"patch faces ({pt.valid.sum() / pt.n:.2f} per face)", flush=True)

        def inner_solve(b):
            bv = b[faces]
            if inner_kind == "mgcg":
                xv, its, _ = cg(lambda q: A_sp @ q, bv, hier.vcycle, inner_rtol, 500)
                inner.append(its)
            else:
                xv = hier.vcycle(bv)
                for _ in range(cycles - 1):
                    xv += hier.vcycle(bv - A_sp @ xv)
                inner.append(cycles)
            v = np.zeros_like(b)
            v[faces] = xv
            return v
    else:
        rho = None

        def inner_solve(b):
            v, its, _ = cg(A, b, lambda q: inv_diag_a * q, 1e-10, 20000)
            inner.append(its)
            return v

    if not o.exact_stress:
        stress_solve = Ct_inv
    else:
        # the stress block C + k c3 E E^T solved exactly (CG with Ct, off the bare cells);
        # the face operator stays A = M/dt + B^T Ct^-1 B
        d_face = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)

        def c11(s):
            s = np.where(bare, 0.0, s)
            y = H(s) - B(d_face * BT(s))
            y[..., :3] += (k * c3 * (s[..., :3] @ E))[..., None] * E
            return np.where(bare, 0.0, y)

        def stress_solve(r):
            x, its, _ = cg(c11, np.where(bare, 0.0, r), Ct_inv, 1e-10, 5000)
            exact_its.append(its)
            return x
    exact_its = []

    def factorization(r_s, r_u):
        """P^-1 (r_s, r_u), P = [[Ct, B], [B^T, -M/dt]] by its block factorization, A^-1
        by the velocity solve (Jacobi on the bare cells): (stress part, velocity part)."""
        u = inner_solve(BT(stress_solve(r_s)) - r_u)
        return stress_solve(r_s - B(u)) + np.where(bare, pinv * r_s, 0.0), u

    def woodbury(r):
        """The Woodbury preconditioner of H: the factorization's stress part at r_u = 0."""
        z = factorization(r, 0.0)[0]
        if verbose:
            print(f"    outer {len(inner)}: inner {inner[-1]}", flush=True)
        return z

    _, n_j, s_j = cg(H, rhs, lambda r: pinv * r, rtol, 5000)
    print(f"  {res} cells: Jacobi {n_j} ({s_j})", flush=True)
    if o.outer in ("minres", "minres3", "gmres"):
        pressure = None
        if three_field:
            pressure = _pressure_schur(H, cell, c3, o.gamma, inner)
        weight = None
        if o.weighted:                   # the inverse diagonals of H and of the face operator
            weight = (pinv[smask], o.velocity_weight * inv_diag_a[faces])
        n_w, s_w = _saddle_solve(
            H, B, BT, mass, sdt, wf, smask, fmask, rhs, rtol, inner, verbose,
            gmres=o.outer == "gmres", factorization=factorization, weight=weight,
            Ct_inv=Ct_inv, inner_solve=inner_solve, bare=bare, pinv=pinv, pressure=pressure,
            pen=(k * c3) if o.exact_c11 else None)
    else:
        lanczos = [] if o.ritz else None
        lvec = [] if o.ritz else None
        _, n_w, s_w = cg(H, rhs, woodbury, rtol, 200, flexible=inner_kind == "mgcg",
                         coeffs=lanczos, vectors=lvec)
        if lanczos:
            lo, hi, x_lo, x_hi = ritz_extremes(lanczos, lvec)
            print(f"    Ritz values of P^-1 H after {len(lanczos)} iterations: {lo:.3e} to "
                  f"{hi:.3e}, ratio {hi / lo:.3g}", flush=True)
            d_face = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)
            wc = g.w_cell.to_numpy()
            for name, th, x in (("lowest", lo, x_lo), ("highest", hi, x_hi)):
                xHx = float((x * H(x)).sum())
                bt = BT(x)
                xbdb = float((bt * d_face * bt).sum())
                pen = float((k * c3 * (x[..., :3] @ E) ** 2 * cell).sum())
                xPx = xHx / th
                en = (x ** 2).sum(axis=-1)
                en_p = ((x[..., :3] @ E) ** 2)
                rigid_cell = cell & (coef[..., 1] == 0.0)
                surf = (wc > 0.0) & (wc < 1.0)
                print(f"    {name} mode ({th:.3f}): of x.Px, the pressure term {pen / xPx:.2f},"
                      f" B D B^T {xbdb / xPx:.2f}; of |x|^2, pressures "
                      f"{en_p.sum() / en.sum():.2f}, in cut cells {en[surf].sum() / en.sum():.2f}"
                      f", in cells without f'' {en[rigid_cell].sum() / en.sum():.2f}",
                      flush=True)
            if o.ritz_jacobi:
                jl = []
                cg(H, rhs, lambda r: pinv * r, rtol, 5000, coeffs=jl)
                lo, hi = ritz_extremes(jl)
                print(f"    Jacobi's Ritz values after {len(jl)} iterations: {lo:.3e} to "
                      f"{hi:.3e}, ratio {hi / lo:.3g}", flush=True)
    if exact_its:
        print(f"    exact stress block: CG with Ct, {np.mean(exact_its):.0f} iterations a "
              f"solve (at most {max(exact_its)})", flush=True)
    return dict(res=res, listed=int(so.n_act), rho=rho, jacobi=n_j, jacobi_state=s_j, woodbury=n_w,
                woodbury_state=s_w, inner=int(np.mean(inner)) if inner else 0, V=V)


def _pressure_schur(H, cell, c3, gamma, inner):
    """The pressure block of the three-field preconditioner (Cahouet and Chabard's): on a
    cell's mean normal stress ``p`` (its component along E), ``S^-1 p = gamma p / c3 +
    L^-1 p``, where L = B_p dt M^-1 B_p^T is the Newton matrix on pressures alone (the
    potential has no curvature there), solved by CG with its diagonal to 1e-10. The first
    term is the viscous limit of the Schur complement, the second the inertial one."""
    shape = cell.shape

    def L(pv):
        s = np.zeros(shape + (6,))
        s[..., :3] = (pv * cell)[..., None] * E
        return (H(s)[..., :3] @ E) * cell

    diag = np.zeros(shape)
    idx = np.indices(shape)
    for col in np.ndindex(3, 3, 3):
        e = ((idx[0] % 3 == col[0]) & (idx[1] % 3 == col[1]) & (idx[2] % 3 == col[2])) & cell
        diag += L(e.astype(float)) * e
    inv_d = np.where(cell & (diag > 0.0), 1.0 / np.where(diag > 0.0, diag, 1.0), 0.0)
    visc = np.where(cell, gamma / np.where(cell, c3, 1.0), 0.0)

    def apply(pv):
        x, its, _ = cg(L, pv * cell, lambda q: inv_d * q, 1e-10, 20000)
        inner.append(its)
        return visc * pv + x

    return apply


def _saddle_solve(H, B, BT, mass, sdt, wf, smask, fmask, rhs, rtol, inner, verbose, *,
                  gmres, factorization, weight, Ct_inv, inner_solve, bare, pinv, pressure,
                  pen):
    """A Krylov method on the saddle system the Newton step is the Schur complement of,
    ``K = [[C, B], [B^T, -M/dt]]``, ``K [s; u] = [r; 0]`` (u = dt M^-1 B^T s, so H s = r).

    * ``gmres``: flexible GMRES with the block ``factorization`` (P^-1, the velocity kept),
      its residual weighted by ``weight`` (stress rows, velocity rows) if given;
    * else MINRES with the block-diagonal ``diag(Ct^-1, A^-1)`` (A^-1 by ``inner_solve``);
      ``pen`` (a cell array): the stress block solved exactly instead, ``C + pen E E^T``
      by CG with Ct; ``pressure``: the three-field pressure block added.

    Stops on the stress residual ``|r - H s| <= rtol |r|``; returns (iterations, state)."""
    ns = int(smask.sum())
    d_face = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)

    def split(y):
        s = np.zeros(smask.shape)
        s[smask] = y[:ns]
        u = np.zeros(fmask.shape)
        u[fmask] = y[ns:]
        return s, u

    def join(s, u):
        return np.concatenate([s[smask], u[fmask]])

    def C(s):                                          # C s = H s - B D B^T s
        return H(s) - B(d_face * BT(s))

    def K(y):
        s, u = split(y)
        return join(C(s) + B(u), BT(s) - mass * u)

    def c11(s):                                        # C + pen E E^T, off the bare cells
        s = np.where(bare, 0.0, s)
        y = C(s)
        y[..., :3] += (pen * (s[..., :3] @ E))[..., None] * E
        return np.where(bare, 0.0, y)

    def Minv(y):
        s, u = split(y)
        if pen is not None:
            top = cg(c11, np.where(bare, 0.0, s), Ct_inv, 1e-8, 2000)[0]
        else:
            top = Ct_inv(s)
        top = top + np.where(bare, pinv * s, 0.0)
        if pressure is not None:                       # the three-field preconditioner
            top[..., :3] += pressure(s[..., :3] @ E)[..., None] * E
        return join(top, inner_solve(u))

    nb = float(np.linalg.norm(rhs[smask]))
    its = []

    def done(y):
        s, _ = split(y)
        res = float(np.linalg.norm((rhs - H(s))[smask])) / nb
        its.append(res)
        if verbose:
            last = inner[-1] if inner else 0
            print(f"    outer {len(its)}: stress residual {res:.2e}, inner {last}",
                  flush=True)
        return res <= rtol

    b = join(rhs, np.zeros(fmask.shape))
    if gmres:
        w = None if weight is None else np.concatenate(weight)
        _, n, state = fgmres(K, b, lambda y: join(*factorization(*split(y))), 200, done, w)
    else:
        _, n, state = minres(K, b, Minv, 400, done)
    return n, state


def _dense_cg(Hd, pinv, rtol=1e-3):
    """CG iterations on the dense H from a random right-hand side, P^-1 a dense matrix."""
    b = np.random.default_rng(0).standard_normal(len(Hd))
    return cg(lambda v: Hd @ v, b, lambda r: pinv @ r, rtol, 5000)[1]


def _patch_inverse(Hd, where, b, shift):
    """Block Jacobi: H's inverse on each b^3 block of storage indices (shifted by shift)."""
    _, lab = np.unique((where[:, :3] + shift) // b, axis=0, return_inverse=True)
    lab = lab.ravel()
    pinv = np.zeros_like(Hd)
    for lv in range(lab.max() + 1):
        sel = np.nonzero(lab == lv)[0]
        pinv[np.ix_(sel, sel)] = np.linalg.inv(Hd[np.ix_(sel, sel)])
    return pinv


def _kappa(Hd, pinv):
    L = np.linalg.cholesky(pinv)
    lam = np.linalg.eigvalsh(L.T @ Hd @ L)
    return float(lam[-1] / lam[0])


def local_preconditioners(Hd, where):
    """Condition numbers and CG counts (random right-hand side, to 1e-3) of Jacobi, block
    Jacobi on 2^3 blocks of storage indices, and additive Schwarz over the 2^3 blocks at all
    eight shifts (each unknown in eight blocks; the sum of the blocks' inverses over 8)."""
    out = {}
    jac = np.diag(1.0 / np.diag(Hd))
    out["jacobi"] = (_kappa(Hd, jac), _dense_cg(Hd, jac))
    blk = _patch_inverse(Hd, where, 2, 0)
    out["block 2^3"] = (_kappa(Hd, blk), _dense_cg(Hd, blk))
    sch = sum(_patch_inverse(Hd, where, 2, np.array(sh)) for sh in np.ndindex(2, 2, 2)) / 8.0
    out["schwarz 2^3"] = (_kappa(Hd, sch), _dense_cg(Hd, sch))
    return out


def spectrum(res, t, local=False):
    """The eigenvalues of the Jacobi-scaled Newton matrix at ``res`` cells (dense); with
    ``local``, also what preconditioners local to a few cells do with it."""
    sim, dt = bingham_slump_at(res, t)
    so = sim.win.solver
    g = so.grid
    sdt = dt / so.density
    ws = g.w_stress.to_numpy()
    wf = g.w_face.to_numpy()
    smask = ws > 0.0
    fmask = wf > 0.0
    where = np.argwhere(smask)
    n = len(where)
    Hd = np.zeros((n, n))
    e = np.zeros(ws.shape)
    for c in range(n):
        e[tuple(where[c])] = 1.0
        so.cg.p.from_numpy(e)
        so.hessian_product(so.cg.p, so.cg.hp, sdt, eps=0.0)
        Hd[:, c] = so.cg.hp.to_numpy()[smask]
        e[tuple(where[c])] = 0.0
    d = np.diag(Hd).copy()
    dd = 1.0 / np.sqrt(d)
    lam, vec = np.linalg.eigh(Hd * dd[:, None] * dd[None, :])
    # the share of B dt M^-1 B^T in the curvature of the 10 smallest modes
    share = []
    for m in range(10):
        y = np.zeros(ws.shape)
        y[smask] = vec[:, m] * dd
        so.cg.p.from_numpy(y)
        so._divergence(so.cg.p, so.tv)
        bt = so.tv.to_numpy() * fmask
        bdb = float((bt * bt * np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)).sum())
        share.append(bdb / float(lam[m]))       # (y . H y = lam[m])
    row = dict(res=res, unknowns=n, lam_min=float(lam[0]), lam_max=float(lam[-1]),
               below_1e3=int((lam < 1e-3).sum()), below_1e2=int((lam < 1e-2).sum()),
               bdb_share_max=max(share))
    if local:
        del vec
        row["local"] = local_preconditioners(0.5 * (Hd + Hd.T), where)
        print(res, row["local"], flush=True)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs="+", default=[26, 36, 50])
    ap.add_argument("--scene", choices=("slump", "sphere"), default="slump",
                    help="the Bingham slump, or the Newtonian falling sphere (with --t 0.3)")
    ap.add_argument("--t", type=float, default=0.1)
    ap.add_argument("--k", type=float, default=0.1)
    ap.add_argument("--rtol", type=float, default=1e-2)
    ap.add_argument("--verbose", action="store_true", help="print each outer iteration")
    ap.add_argument("--rhs", choices=("gradient", "random"), default="gradient",
                    help="the right-hand side: -grad Phi at the solve's end, or random")
    ap.add_argument("--inner", choices=("cg", "mg", "mgcg"), default="cg",
                    help="the velocity solve: CG to 1e-10 (Jacobi), V-cycles of a Galerkin "
                         "multigrid, or CG with that V-cycle to --inner-rtol")
    ap.add_argument("--inner-rtol", type=float, default=1e-6)
    ap.add_argument("--diagnose", action="store_true",
                    help="multigrid: where its slowest error mode lives")
    ap.add_argument("--spectrum", action="store_true",
                    help="the Jacobi-scaled spectrum of H instead of the CG runs")
    ap.add_argument("--local", action="store_true",
                    help="with --spectrum: block Jacobi and additive Schwarz on 2^3 blocks")
    ap.add_argument("--no-rigid", action="store_true",
                    help="multigrid: without the exact correction in the rigid motions")
    ap.add_argument("--interp", choices=("linear", "constant"), default="linear",
                    help="multigrid: the interpolation across a face's axis")
    ap.add_argument("--smoother", choices=("jacobi", "patches", "patches-gs", "vertex-gs"),
                    default="jacobi",
                    help="multigrid: damped Jacobi, or additive Schwarz over each edge's "
                         "four faces, or Gauss-Seidel sweeps over them (vertex-gs: over "
                         "each vertex's twelve faces), forward before and backward after "
                         "the coarse correction")
    ap.add_argument("--coarsest", type=int, default=400,
                    help="multigrid: a dense solve on the first level with at most this "
                         "many faces")
    ap.add_argument("--surface-neumann", action="store_true",
                    help="multigrid: an odd face with one coarse plane beside it takes all of "
                         "its value (not half) unless that plane is the window's low wall")
    ap.add_argument("--mass-floor", type=float, default=0.0,
                    help="the preconditioner's face mass at least this share of a full "
                         "face's (the faces the free surface cuts)")
    ap.add_argument("--plug-modes", action="store_true",
                    help="multigrid: also correct exactly, on the finest level, in the rigid "
                         "motions of each connected region of stiff cells (at the curvature "
                         "floor), on its faces")
    ap.add_argument("--surface-block", type=float, default=1.0,
                    help="multigrid: solve exactly, on the finest level, on the faces whose "
                         "fluid fraction is below this (a diagnosis: is the surface what "
                         "limits the V-cycle?)")
    ap.add_argument("--nu", type=int, default=2, help="multigrid: Jacobi sweeps each way")
    ap.add_argument("--cycles", type=int, default=1, help="multigrid: V-cycles per solve")
    ap.add_argument("--outer", choices=("cg", "minres", "minres3", "gmres"), default="cg",
                    help="the outer solve: CG on H with the Woodbury preconditioner, or "
                         "MINRES on the saddle system with the block-diagonal one (minres3: "
                         "deviatoric stresses, velocities and pressures in three blocks)")
    ap.add_argument("--exact-c11", action="store_true",
                    help="minres: the stress block of the preconditioner solved exactly "
                         "(C plus the pressure curvature, by CG with Ct), not Ct alone")
    ap.add_argument("--ritz", action="store_true",
                    help="outer cg: print the extremes of P^-1 H's spectrum from the CG's "
                    "Lanczos coefficients (converge far: --rtol 1e-8)")
    ap.add_argument("--ritz-jacobi", action="store_true",
                    help="with --ritz: Jacobi's too")
    ap.add_argument("--ct", choices=("block", "index-blocks", "schwarz", "schwarz-weighted"),
                    default="block",
                    help="Ct^-1: each cell's normal block and each edge alone (the package's), "
                    "block Jacobi over each storage index's six stresses, or an additive "
                    "Schwarz over each cell's normals and twelve edges")
    ap.add_argument("--a-from-block", action="store_true",
                    help="with --ct schwarz...: the face operator still from the block Ct")
    ap.add_argument("--coarse-from-block", action="store_true",
                    help="with --ct schwarz... and --inner mg: the coarse levels from the block "
                    "Ct's face operator, the finest level the Schwarz one")
    ap.add_argument("--hierarchy-from-block", action="store_true",
                    help="with --ct schwarz... and --inner mg: the whole V-cycle from the "
                    "block Ct's face operator, each later cycle (--cycles) on the residual "
                    "of Ct's own (a defect correction)")
    ap.add_argument("--exact-stress", action="store_true",
                    help="gmres: the factorization's stress solves exact (C plus the "
                    "pressure curvature, by CG with Ct), the face operator still Ct's")
    ap.add_argument("--weighted", action="store_true",
                    help="gmres: minimize the residual weighted by the inverse diagonals of "
                         "H (stress rows) and of the face operator (velocity rows)")
    ap.add_argument("--stale", type=int, default=None,
                    help="multigrid: the hierarchy built from this Newton matrix of the step "
                         "(0 its first, -1 the one before the stresses' last update), not "
                         "the final one; Ct itself stays current")
    ap.add_argument("--velocity-weight", type=float, default=1.0,
                    help="gmres --weighted: a factor on the velocity rows' weight")
    ap.add_argument("--work", action="store_true",
                    help="multigrid: the multiply-adds of one V-cycle, against the nonzeros "
                         "of H and of the face operator (each assembled by probing)")
    ap.add_argument("--gamma", type=float, default=1.0,
                    help="minres3: the weight of the viscous term of the pressure block")
    ap.add_argument("--kernel-face-operator", action="store_true",
                    help="the face operator from the package's stencil kernel "
                         "(taichi_vp.face_operator), checked against probing and timed")
    ap.add_argument("--coarse-nu", type=int, default=None,
                    help="with --kernel-face-operator: the kernel V-cycle's sweeps each way on "
                         "the coarse levels (default --nu)")
    ap.add_argument("--radial", type=float, default=1.0,
                    help="the share of the potential's radial curvature kept in Ct")
    args = ap.parse_args(argv)
    misuse = [(args.ritz and args.outer != "cg", "--ritz needs --outer cg"),
              (args.ritz and args.inner == "mgcg",
               "--ritz needs a fixed preconditioner (flexible CG has no Lanczos matrix)"),
              (args.a_from_block and args.ct == "block",
               "--a-from-block needs --ct other than block"),
              (args.coarse_from_block and (args.ct == "block" or args.inner == "cg"),
               "--coarse-from-block needs --ct other than block and --inner mg or mgcg"),
              (args.hierarchy_from_block and (args.ct == "block" or args.inner != "mg"
                                              or args.coarse_from_block or args.a_from_block),
               "--hierarchy-from-block needs --ct other than block and --inner mg, and "
               "neither --coarse-from-block nor --a-from-block"),
              (args.exact_stress and args.outer != "gmres", "--exact-stress needs --outer gmres")]
    for bad, why in misuse:
        if bad:
            ap.error(why)
    if args.spectrum:
        rows = [spectrum(r, args.t, args.local) for r in args.res]
        print(f"\nD^-1/2 H D^-1/2 at {args.t} s (D: H's diagonal)\n")
        print("| cells | stress unknowns | smallest | largest | ratio | below 1e-3 | below 1e-2 |"
              " B dt M^-1 B^T share, 10 smallest |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['res']} | {r['unknowns']} | {r['lam_min']:.2e} | {r['lam_max']:.2f} | "
                  f"{r['lam_max'] / r['lam_min']:.3g} | {r['below_1e3']} | {r['below_1e2']} | "
                  f"at most {r['bdb_share_max']:.1e} |")
        if args.local:
            print("\nCondition number and CG iterations (random right-hand side, to 1e-3)\n")
            print("| cells | " + " | ".join(rows[0]["local"]) + " |")
            print("|---|" + "---|" * len(rows[0]["local"]))
            for r in rows:
                print(f"| {r['res']} | " + " | ".join(f"{k:.3g}, {c}" for k, c in r["local"].values())
                      + " |")
        return
    rows = []
    for r in args.res:
        rows.append(measure(r, args))
        print(rows[-1], flush=True)
    print(f"\nk = {args.k}, relative residual {args.rtol:g}, slump at {args.t} s\n")
    print(f"inner solve: {args.inner}" + (f", V-cycle nu = {args.nu}" if args.inner != "cg" else "")
          + (f", to {args.inner_rtol:g}" if args.inner == "mgcg" else "") + "\n")
    outer = {"cg": "Woodbury CG", "gmres": "saddle GMRES", "minres": "saddle MINRES",
             "minres3": "three-field MINRES"}[args.outer]
    print(f"| cells | listed indices | V | Jacobi CG | {outer} | inner iterations per outer |"
          " V-cycle contraction |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        rho = "" if r["rho"] is None else f"{r['rho']:.2f}"
        print(f"| {r['res']} | {r['listed']} | {r['V']:.2g} | {r['jacobi']} ({r['jacobi_state']})"
              f" | {r['woodbury']} ({r['woodbury_state']}) | {r['inner']} | {rho} |")


if __name__ == "__main__":
    main()
