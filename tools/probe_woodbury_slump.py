"""The velocity-space (Woodbury) preconditioner on the solver's own Newton matrix: a probe.

    python tools/probe_woodbury_slump.py --res 26 36 50 --rtol 1e-2

For each resolution the paper's Bingham slump is stepped to ``--t`` (default 0.1 s), and the
matrix of its last Newton step (``H``, the solver's own Hessian product: fraction weights,
free surface, walls, the rigid cells' curvature floor) is solved for ``-grad Phi`` at the
end of that solve (``--rhs random``: a random right-hand side on the stress unknowns) by
CG to a relative residual of ``--rtol`` from 0, with

* ``jacobi``: the solver's diagonal preconditioner;
* ``woodbury``: ``P^-1 = Ct^-1 - Ct^-1 B (M/dt + B^T Ct^-1 B)^-1 B^T Ct^-1``, where ``Ct``
  is the part of the potential's curvature that a cell inverts alone (its normal stresses'
  3x3 block, each edge's diagonal: the coupling of a cell's normal and shear stresses
  through ``f''`` is left out) plus a pressure curvature ``k`` times the cell's own
  deviatoric curvature (the few listed cells without curvature take the Jacobi
  diagonal instead), and the middle (velocity) solve is done by CG to 1e-10, with its
  diagonal (found by probing) as preconditioner (its mean count is reported). ``P`` is the
  exact inverse of ``B (dt M^-1) B^T + Ct``.

This measures whether the preconditioner, applied exactly, keeps the CG count flat on the
real problem; it is numpy around the solver's kernels, not a solver option (the velocity
solve would be a multigrid V-cycle there).
"""

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from _common import bingham_slump_at  # noqa: E402


def cg(A, b, M, rtol, maxit):
    x = np.zeros_like(b)
    r = b.copy()
    z = M(r)
    p = z.copy()
    rz = float((r * z).sum())
    nb = np.sqrt(float((b * b).sum()))
    for it in range(1, maxit + 1):
        Ap = A(p)
        pap = float((p * Ap).sum())
        if pap <= 0.0:
            return x, it, "breakdown"
        a = rz / pap
        x += a * p
        r -= a * Ap
        if np.sqrt(float((r * r).sum())) <= rtol * nb:
            return x, it, "converged"
        z = M(r)
        rz2 = float((r * z).sum())
        p = z + (rz2 / rz) * p
        rz = rz2
    return x, maxit, "capped"


def measure(res, t, k, rtol, verbose=False, rhs_kind="gradient"):
    from taichi_vp import operators as ops
    from taichi_vp.layout import EDGE_CELLS

    sim = bingham_slump_at(res, t)
    so = sim.win.solver
    g = so.grid
    sdt = sim.last.dt / so.density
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

    # Ct: a cell's normal block coef3 Qn + coef1 qs qs^T + eps E E^T; an edge's diagonal
    Qn = (np.array([[2, -1, -1], [-1, 2, -1], [-1, -1, 2]]) / 6.0)
    qs = sig[..., :3] @ Qn
    c1 = coef[..., 1]
    c3 = coef[..., 3]
    E = np.ones(3) / np.sqrt(3.0)
    blk = (c3[..., None, None] * Qn + c1[..., None, None] * qs[..., :, None] * qs[..., None, :]
           + (k * c3)[..., None, None] * np.outer(E, E))
    cell = smask[..., 0] & (c3 > 0.0)   # (a listed cell without curvature: none inverted)
    blk_inv = np.zeros_like(blk)
    blk_inv[cell] = np.linalg.inv(blk[cell])
    edge_inv = np.zeros(ws.shape[:3] + (3,))
    for s in range(3, 6):
        d = np.zeros(ws.shape[:3])
        for o in EDGE_CELLS[s]:
            sh = tuple(-v for v in o)
            d += 0.25 * np.roll(c3, sh, (0, 1, 2)) \
                + np.roll(c1, sh, (0, 1, 2)) * sig[..., s] ** 2 / 16.0
        ok = smask[..., s] & (d > 0.0)
        edge_inv[..., s - 3][ok] = 1.0 / d[ok]

    def Ct_inv(x):
        y = np.zeros_like(x)
        y[..., :3] = np.einsum("...ij,...j->...i", blk_inv, x[..., :3])
        y[..., 3:] = edge_inv * x[..., 3:]
        return y * smask

    mass = np.where(fmask, wf / sdt, 0.0)
    inner = []

    def A(v):
        return (mass * v + BT(Ct_inv(B(v)))) * fmask

    # the diagonal of A by probing: faces three apart in every axis share no stress
    diag_a = mass.copy()
    idx = np.indices(wf.shape[:3])
    for c in range(3):
        for col in np.ndindex(3, 3, 3):
            e = np.zeros(wf.shape)
            sel = (idx[0] % 3 == col[0]) & (idx[1] % 3 == col[1]) & (idx[2] % 3 == col[2])
            e[..., c][sel] = 1.0
            e *= fmask
            y = BT(Ct_inv(B(e)))
            diag_a[..., c][sel] += y[..., c][sel]
    inv_diag_a = np.where(fmask & (diag_a > 0.0), 1.0 / np.where(diag_a > 0.0, diag_a, 1.0), 0.0)

    # listed cells without curvature (no fluid cell of the grid's interior): Jacobi there
    bare = np.zeros(ws.shape, bool)
    bare[..., :3] = (smask[..., 0] & ~cell)[..., None]

    def woodbury(r):
        cr = Ct_inv(r)
        v, its, _ = cg(A, BT(cr), lambda q: inv_diag_a * q, 1e-10, 20000)
        inner.append(its)
        if verbose:
            print(f"    outer {len(inner)}: inner CG {its}", flush=True)
        return cr - Ct_inv(B(v)) + np.where(bare, pinv * r, 0.0)

    _, n_j, s_j = cg(H, rhs, lambda r: pinv * r, rtol, 5000)
    print(f"  {res} cells: Jacobi {n_j} ({s_j})", flush=True)
    _, n_w, s_w = cg(H, rhs, woodbury, rtol, 200)
    V = so.rheology.mubar * sim.last.dt / (so.density * g.h ** 2)
    return dict(res=res, listed=int(so.n_act), jacobi=n_j, jacobi_state=s_j, woodbury=n_w,
                woodbury_state=s_w, inner=int(np.mean(inner)) if inner else 0, V=V)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs="+", default=[26, 36, 50])
    ap.add_argument("--t", type=float, default=0.1)
    ap.add_argument("--k", type=float, default=0.1)
    ap.add_argument("--rtol", type=float, default=1e-2)
    ap.add_argument("--verbose", action="store_true", help="print each outer iteration")
    ap.add_argument("--rhs", choices=("gradient", "random"), default="gradient",
                    help="the right-hand side: -grad Phi at the solve's end, or random")
    args = ap.parse_args(argv)
    rows = []
    for r in args.res:
        rows.append(measure(r, args.t, args.k, args.rtol, args.verbose, args.rhs))
        print(rows[-1], flush=True)
    print(f"\nk = {args.k}, relative residual {args.rtol:g}, slump at {args.t} s\n")
    print("| cells | listed indices | V | Jacobi CG | Woodbury CG | its inner CG |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['res']} | {r['listed']} | {r['V']:.0f} | {r['jacobi']} ({r['jacobi_state']})"
              f" | {r['woodbury']} ({r['woodbury_state']}) | {r['inner']} |")


if __name__ == "__main__":
    main()
