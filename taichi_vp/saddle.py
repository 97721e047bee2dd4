"""The saddle preconditioner: flexible GMRES on stresses and face velocities.

A Newton step of the stress solve, ``H d = -grad`` with ``H = C + B D B^T`` (C the
potential's curvature plus the proximal term, B the weighted strain, ``D = dt M^-1`` the
faces' ``(dt/rho) / W_f``), is the Schur complement of the saddle system

    K [s; u] = [[C, B], [B^T, -M/dt]] [s; u] = [-grad; 0]

(its second row gives ``u = D B^T s``, so its first is ``H s = -grad``). CG on ``H`` cannot
use a preconditioner built on the velocities without amplifying its error
(docs/performance.md, "Krylov on the saddle system"); GMRES on ``K`` can. Its
preconditioner is the block factorization of

    P = [[Ct, B], [B^T, -M/dt]],   P^-1 [r_s; r_u]:  u = A^-1 (B^T Ct^-1 r_s - r_u),
                                                    s = Ct^-1 (r_s - B u),

with ``Ct`` the curvature each cell and each edge inverts alone and
``A = M/dt + B^T Ct^-1 B`` (:mod:`taichi_vp.face_operator`), ``A^-1`` one V-cycle of the
face multigrid (:mod:`taichi_vp.face_vcycle`). A stress unknown where ``Ct`` has no
inverse (a listed cell or edge without curvature) gets the Jacobi diagonal instead. The
V-cycle varies from one application to the next only by round-off, but it is not a fixed
linear map in exact terms either, hence the flexible variant, which keeps the
preconditioned directions.

GMRES minimises the residual weighted by the inverse diagonals of H (stress rows) and of A
(velocity rows) and stops on the residual the Newton driver asks of CG,
``|-grad - H s| <= atol``, checked with one product with H per iteration. The Krylov
vectors are kept in numpy, compact over the listed indices (six stress and three face
columns each); the products and the preconditioner are Taichi kernels on the solver's
arrays. Restarted every ``restart`` iterations.

Walls only: the face multigrid's coarse planes do not wrap around a periodic axis.
"""

import numpy as np
import taichi as ti

from . import operators as ops
from .face_operator import DIAG, ROW, FaceOperator, ct_times
from .face_vcycle import FaceMultigrid, level_product
from .precond import Jacobi
from .reductions import sum_listed
from . import stress_patches as sp

COLUMNS = 9        # a listed index's compact entries: six stresses, three faces
# the stress solves' Ct^-1 (Saddle's ct) and the V-cycles a velocity solve gets by default
# (with the patches: where they couple; one where they do not)
CT_KINDS = {"block": 1, "patches": 3}


class Saddle:
    """The saddle preconditioner and its GMRES (see the module's docstring), behind the
    preconditioners' interface (:mod:`taichi_vp.precond`) plus ``solve``, which the Newton
    driver calls instead of CG. ``apply`` (the solver's fallback direction) is Jacobi's.

    k, radial: Ct's pressure curvature (a number, or "auto": from the viscous number at
    each setup, :func:`taichi_vp.face_operator.auto_k`) and radial share (FaceOperator;
    1 with the patches, which keep C's whole radial curvature);
    ct: the stress solves' ``Ct^-1``, ``"block"`` (each cell's normal block and each edge
    alone, the face operator's own) or ``"patches"`` (additive Schwarz over each cell's
    fifteen stresses, :mod:`taichi_vp.stress_patches`: it keeps the normal-shear coupling
    the block one leaves out, and the later V-cycles of a velocity solve then work on the
    residual of its own face operator, matrix-free; the V-cycle itself stays the block
    one's); nu, coarse_nu, coarsest: the V-cycle's (FaceMultigrid); cycles: V-cycles per
    velocity solve (each on the last one's residual). By default 1 with the block Ct; with
    the patches 3 for a Newton system where some patch couples (c1 != 0 in a patch cell: a
    yield-stress or power-law fluid; the later cycles correct the V-cycle's block face
    operator towards the patches' own), 1 for one where none does (a Newtonian fluid,
    whose C has no coupling: there the patches are the block Ct), the counts measured in
    docs/performance.md; restart: GMRES iterations between
    restarts;
    cg_first: Jacobi CG iterations tried first (0: none). A Newton system that CG solves
    within them costs no hierarchy; one it does not goes on by GMRES from CG's residual
    (the hierarchy is built only then), so an easy direction costs what Jacobi's does and a
    hard one at most ``cg_first`` CG iterations more than the saddle's. The default, 100,
    was the fastest measured on the 100^3 slump (docs/performance.md)."""

    name = "saddle"

    def __init__(self, grid, k: "float | str" = "auto", radial: float = 1.0, nu: int = 2,
                 coarse_nu: "int | None" = 1, coarsest: int = 400, restart: int = 40,
                 cg_first: int = 100, cycles: "int | None" = None, ct: str = "block"):
        if any(grid.walls.periodic(d) for d in range(3)):
            raise ValueError(
                "the saddle preconditioner needs walls on every axis (its face multigrid "
                "does not wrap around a periodic axis); use preconditioner='jacobi'")
        if ct not in CT_KINDS:
            raise ValueError(f"ct must be one of {', '.join(CT_KINDS)}, got {ct!r}")
        if ct == "patches" and radial != 1.0:
            raise ValueError("the stress patches keep C's whole radial curvature: radial "
                             f"must be 1 with ct='patches', got {radial!r}")
        self.cycles_asked = cycles            # (None: the default, see cycles_now)
        if cycles is None:
            cycles = CT_KINDS[ct]
        if int(restart) != restart or restart < 1:
            raise ValueError(f"restart must be a whole number >= 1, got {restart!r}")
        if int(cycles) != cycles or cycles < 1:
            raise ValueError(f"cycles must be a whole number >= 1, got {cycles!r}")
        if int(cg_first) != cg_first or cg_first < 0:
            raise ValueError(f"cg_first must be a whole number >= 0, got {cg_first!r}")
        self.grid = grid
        self.restart = int(restart)
        self.cg_first = int(cg_first)
        self.cycles = int(cycles)
        self.cycles_now = self.cycles       # at the last build (see build)
        self.ct = ct
        self.diagonal = None
        self.jacobi = Jacobi(grid)
        self.face = FaceOperator(grid, k, radial)
        self.mg = FaceMultigrid(grid, nu, coarsest, coarse_nu=coarse_nu)
        self.patches = sp.StressPatches(grid) if ct == "patches" else None
        self._no_i32 = ti.ndarray(ti.i32, 1)     # (the kernels' patch arrays, unused)
        R, S = grid.real, grid.storage
        v6 = lambda: ti.Vector.ndarray(6, R, S)  # noqa: E731
        v3 = lambda: ti.Vector.ndarray(3, R, S)  # noqa: E731
        self.r_s, self.t_s, self.z_s, self.k_s = v6(), v6(), v6(), v6()
        self.r_u, self.b_u, self.z_u, self.k_u = v3(), v3(), v3(), v3()
        # the later V-cycles' residual and correction (only with more than one)
        self.e_r, self.e_x = (v3(), v3()) if self.cycles > 1 else (None, None)
        for a in (self.r_s, self.t_s, self.z_s, self.k_s, self.r_u, self.b_u, self.z_u,
                  self.k_u, self.e_r, self.e_x):
            if a is None:
                continue
            a.fill(0)
        self.sdt = None
        self.setups = 0          # hierarchies built (for tests and benchmarks)
        self.gmres_iterations = 0

    # -- the preconditioners' interface -------------------------------------------------
    def prepare(self, solver, sdt: float) -> None:
        """Once per solve: dt/rho, the Jacobi diagonal cleared."""
        self.jacobi.prepare(solver, sdt)
        self.sdt = float(sdt)

    def setup(self, solver) -> None:
        """The Jacobi diagonal (the hierarchy is built in :meth:`solve`, when GMRES runs)."""
        self.jacobi.setup(solver)

    def _patch_args(self):
        """The patch arrays the two halves take (placeholders with the block Ct)."""
        if self.patches is None:
            return self.face.ct, self._no_i32, self.face.ct, self.face.ct
        return self.patches.args()

    def _velocity_solve(self, solver, serial) -> None:
        """z_u = approximately A^-1 b_u: ``cycles`` V-cycles (each on the last one's
        residual: of the face operator, or with the patches of
        ``M/dt + B^T Ct^-1 B`` with their Ct^-1)."""
        self.mg.vcycle(self.b_u, self.z_u)
        g = self.grid
        for _ in range(self.cycles_now - 1):
            if self.patches is None:
                level_product(self.mg.levels[0], self.z_u, self.e_r, serial, self.b_u)
            else:
                sp.patch_face_residual(solver.act, int(solver.n_act), self.face.slot,
                                       self.z_u, self.b_u, g.w_stress, g.w_face,
                                       *self.patches.args(), self.t_s, self.z_s, self.e_r,
                                       g.walls_vec, 1.0 / g.h, 1.0 / self.sdt, serial)
            self.mg.vcycle(self.e_r, self.e_x)
            _add_faces(solver.act, int(solver.n_act), self.e_x, self.z_u)

    def build(self, solver) -> None:
        """Ct^-1, the face operator and the V-cycle's levels at the solver's current
        coefficients (after :meth:`prepare`)."""
        self.face.setup(solver, self.sdt)
        self.mg.setup(solver, self.face)
        self.cycles_now = self.cycles
        if self.patches is not None:
            self.patches.setup(solver, self.face.slot, self.face.k_used)
            if self.cycles_asked is None and self.patches.coupled == 0:
                self.cycles_now = 1
        self.setups += 1

    def apply(self, r, z) -> None:
        """z = D^-1 r, Jacobi's (the solver's fallback direction)."""
        self.jacobi.apply(r, z)

    # -- GMRES ----------------------------------------------------------------------------
    def solve(self, solver, sdt: float, atol: float, max_its: int):
        """solver.dirn = s with ``|-grad - H s| <= atol`` (H with the proximal term):
        ``cg_first`` Jacobi CG iterations, then (if they did not reach atol) flexible GMRES
        on the saddle system for the rest; returns (iterations of both, ok)."""
        n = int(solver.n_act)
        its, source, sign = 0, solver.grad, -1.0
        if self.cg_first:
            its, ok = solver.cg.solve(solver.act, n, solver.hessian_args(sdt), self.jacobi,
                                      solver.grad, solver.dirn, atol,
                                      min(self.cg_first, max_its))
            if ok or its >= max_its:
                return its, ok          # converged or broke down; or out of iterations
            source, sign = solver.cg.r, 1.0       # capped: CG's residual -grad - H d
        self.build(solver)
        serial = bool(solver.serial_kernels())
        g = self.grid
        inv_h = 1.0 / g.h
        eps = solver.options.proximal
        act, ws, wf, walls = solver.act, g.w_stress, g.w_face, g.walls_vec
        # per unknown: the weight (the inverse diagonals of H and of A), 1, the right-hand
        # side (-grad, or CG's residual); 0 elsewhere
        setup = np.zeros((n, 3, COLUMNS), g.np_real)
        _weights(act, n, self.jacobi.diagonal, self.face.stencil, source, sign, ws, wf, setup)
        rhs = setup[:, 2].ravel()
        # a weight of 0 (an unknown without a diagonal) would hide its residual: the mean
        for cols in (slice(0, 6), slice(6, 9)):
            blk, m = setup[:, 0, cols], setup[:, 1, cols] > 0.0
            good = m & (blk > 0.0)
            blk[m & ~good] = blk[good].mean() if good.any() else 1.0
        wt = setup[:, 0].ravel()
        part, part2 = solver.cg.part, solver.cg.part2

        def precondition_and_multiply(v):
            return self.precondition_and_multiply(solver, sdt, v)

        def stress_residual(x):
            """|rhs - H s| for the stress part s of x."""
            xs = x.astype(g.np_real, copy=False).reshape(n, COLUMNS)
            return _stress_residual(act, n, xs, self.t_s, source, sign,
                                    solver.sigma, solver.coef, ws, wf, solver.diag_b,
                                    solver.tv, solver.tv2, self.k_s, part, part2, walls,
                                    inv_h, sdt, eps, serial) ** 0.5

        x, its_g, ok = fgmres(precondition_and_multiply, rhs, wt, stress_residual, atol,
                              max_its - its, self.restart)
        self.gmres_iterations += its_g
        _put_stress(act, n, x.astype(g.np_real, copy=False).reshape(n, COLUMNS), solver.dirn,
                    its > 0)
        return its + its_g, ok

    def precondition_and_multiply(self, solver, sdt: float, v):
        """(z, K z) with z = P^-1 v, for a compact v (the listed indices' six stresses and
        three faces, flat), compact: two kernels around the V-cycle."""
        g = self.grid
        n = int(solver.n_act)
        serial = bool(solver.serial_kernels())
        inv_h = 1.0 / g.h
        ws, wf, walls = g.w_stress, g.w_face, g.walls_vec
        v = np.ascontiguousarray(v, g.np_real).reshape(n, COLUMNS)
        fac, pat, wt, y = self._patch_args()
        patches = self.patches is not None
        slot = self.face.slot
        _first_half(solver.act, n, v, self.r_s,
                    self.r_u, self.face.ct, self.t_s, ws, wf, self.b_u, walls, inv_h, slot,
                    fac, pat, wt, y, serial, patches)
        self._velocity_solve(solver, serial)
        z, kz = (np.empty((n, COLUMNS), g.np_real) for _ in range(2))
        _second_half(solver.act, n, self.z_u, self.r_s, self.face.ct, self.jacobi.diagonal,
                     solver.coef, ws, wf, solver.sigma, solver.diag_b, self.z_s, self.k_s,
                     self.k_u, self.b_u, z, kz, walls, inv_h, sdt, solver.options.proximal,
                     slot, fac, pat, wt, y, serial, patches)
        return z.ravel(), kz.ravel()


def fgmres(op, b, wt, residual, atol, max_its, restart):
    """Flexible GMRES for ``K x = b`` from 0, right-preconditioned: ``op(v)`` returns
    ``(z, K z)`` with ``z = P^-1 v``. Minimises ``|b - K x|`` in the norm
    ``sqrt(r . wt r)`` and stops once ``residual(x) <= atol`` (the caller's measure), after
    ``max_its`` iterations, or at a breakdown; restarts every ``restart`` iterations from
    the iterate. Returns (x, iterations, ok): ok if ``residual(x) <= atol``."""
    x = np.zeros_like(b)
    kx = np.zeros_like(b)                # K x, accumulated from the products
    its = 0
    res = residual(x)
    while res > atol and its < max_its:
        r = b - kx
        beta = float(np.sqrt(r @ (wt * r)))
        if not (beta > 0.0):
            break
        V = [r / beta]
        Z, KZ = [], []
        Hh = np.zeros((restart + 1, restart))
        broke = False
        for j in range(min(restart, max_its - its)):
            z, w = op(V[j])
            Z.append(z)
            KZ.append(w)
            for _ in range(2):                         # modified Gram-Schmidt, twice
                for i in range(j + 1):
                    h = float(w @ (wt * V[i]))
                    Hh[i, j] += h
                    w = w - h * V[i]
            Hh[j + 1, j] = float(np.sqrt(w @ (wt * w)))
            e1 = np.zeros(j + 2)
            e1[0] = beta
            y = np.linalg.lstsq(Hh[:j + 2, :j + 1], e1, rcond=None)[0]
            its += 1
            res = residual(x + _combine(Z, y))
            broke = not (Hh[j + 1, j] > 0.0)
            if res <= atol or broke:
                break
            V.append(w / Hh[j + 1, j])
        x = x + _combine(Z, y)
        kx = kx + _combine(KZ, y)
        if broke:
            break
    return x, its, res <= atol


def _combine(vectors, y):
    """sum_i y_i vectors_i."""
    out = np.zeros_like(vectors[0])
    for yi, v in zip(y, vectors):
        out += yi * v
    return out


# ---------------------------------------------------------------------------------------
# kernels (compact vectors are numpy arrays (n, COLUMNS), read and written in place)
# ---------------------------------------------------------------------------------------
@ti.kernel
def _weights(act: ti.types.ndarray(), n: ti.i32, pinv: ti.types.ndarray(),
             stencil: ti.types.ndarray(), b: ti.types.ndarray(), sign: float,
             ws: ti.types.ndarray(), wf: ti.types.ndarray(), out: ti.types.ndarray()):
    """out[q] = (the weights: H's inverse diagonal, A's; 1 on the unknowns; the right-hand
    side sign b), each on the six stresses and three faces of listed index q, 0 off the
    unknowns."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            on = ws[I][c] > 0.0
            out[q, 0, c] = ti.select(on, pinv[I][c], 0.0)
            out[q, 1, c] = ti.select(on, 1.0, 0.0)
            out[q, 2, c] = ti.select(on, sign * b[I][c], 0.0)
        for c in ti.static(range(3)):
            d = stencil[q, c * ROW + DIAG[c]]
            on = wf[I][c] > 0.0
            out[q, 0, 6 + c] = ti.select(on and d > 0.0, 1.0 / d, 0.0)
            out[q, 1, 6 + c] = ti.select(on, 1.0, 0.0)
            out[q, 2, 6 + c] = 0.0


@ti.kernel
def _first_half(act: ti.types.ndarray(), n: ti.i32, v: ti.types.ndarray(),
                r_s: ti.types.ndarray(), r_u: ti.types.ndarray(), ct: ti.types.ndarray(),
                t_s: ti.types.ndarray(), ws: ti.types.ndarray(), wf: ti.types.ndarray(),
                b_u: ti.types.ndarray(), walls: ops.walls_t, inv_h: float,
                slot: ti.types.ndarray(), fac: ti.types.ndarray(), pat: ti.types.ndarray(),
                wt: ti.types.ndarray(), y: ti.types.ndarray(), serial: ti.template(),
                patches: ti.template()):
    """(r_s, r_u) = v; b_u = B^T Ct^-1 r_s - r_u on the active faces (the V-cycle's
    right-hand side); Ct^-1 the block one, or with ``patches`` the patches' (slot, fac,
    pat, y: :mod:`taichi_vp.stress_patches`)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            r_s[I][c] = v[q, c]
        for c in ti.static(range(3)):
            r_u[I][c] = v[q, 6 + c]
    if ti.static(patches):
        sp.patch_apply_stages(act, n, slot, r_s, ws, fac, pat, wt, y, t_s, t_s, False,
                              serial)
    else:
        ti.loop_config(serialize=serial)
        for q in range(n):
            t_s[act[q]] = ct_times(ct, r_s, ws, q, act[q])
    ops.divergence_listed_stages(act, n, t_s, ws, b_u, walls, inv_h, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        r = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            if wf[I][c] > 0.0:
                r[c] = b_u[I][c] - r_u[I][c]
        b_u[I] = r


@ti.kernel
def _second_half(act: ti.types.ndarray(), n: ti.i32, z_u: ti.types.ndarray(),
                 r_s: ti.types.ndarray(), ct: ti.types.ndarray(), pinv: ti.types.ndarray(),
                 coef: ti.types.ndarray(), ws: ti.types.ndarray(), wf: ti.types.ndarray(),
                 sig: ti.types.ndarray(), diag_b: ti.types.ndarray(),
                 z_s: ti.types.ndarray(), k_s: ti.types.ndarray(), k_u: ti.types.ndarray(),
                 q_u: ti.types.ndarray(), z: ti.types.ndarray(), kz: ti.types.ndarray(),
                 walls: ops.walls_t, inv_h: float, sdt: float, eps: float,
                 slot: ti.types.ndarray(), fac: ti.types.ndarray(), pat: ti.types.ndarray(),
                 wt: ti.types.ndarray(), y: ti.types.ndarray(), serial: ti.template(),
                 patches: ti.template()):
    """z_s = Ct^-1 (r_s - B z_u) (Jacobi where Ct has no inverse; Ct^-1 as in
    _first_half), then
    (k_s, k_u) = K (z_s, z_u), and both gathered into the compact z and kz."""
    ops.fill_face_ghosts_f(z_u, walls, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        k_s[I] = r_s[I] - ops._strain_potential_at(z_u, r_s, r_s, r_s, ws, r_s, I, inv_h,
                                                   0.0, ops.MODE_STRAIN)
    if ti.static(patches):
        sp.patch_solve_stage(act, n, slot, k_s, ws, fac, pat, wt, y, serial)
        ti.loop_config(serialize=serial)
        for q in range(n):
            I = act[q]
            t, cov = sp.patch_gather_at(slot, ws, pat, y, q, I)
            for c in ti.static(range(6)):               # an unknown no patch holds
                if ws[I][c] > 0.0 and cov[c] == 0:
                    t[c] = pinv[I][c] * r_s[I][c]
            z_s[I] = t
    else:
        ti.loop_config(serialize=serial)
        for q in range(n):
            I = act[q]
            t = ct_times(ct, k_s, ws, q, I)
            if ws[I][0] > 0.0 and coef[I][3] <= 0.0:      # a listed cell without curvature
                for c in ti.static(range(3)):
                    t[c] = pinv[I][c] * r_s[I][c]
            for c in ti.static(range(3, 6)):               # an edge without curvature
                if ws[I][c] > 0.0 and ct[q, 6 + c - 3] == 0.0:
                    t[c] = pinv[I][c] * r_s[I][c]
            z_s[I] = t
    _k_stages(act, n, z_s, z_u, sig, coef, ws, wf, diag_b, q_u, k_s, k_u, walls, inv_h, sdt,
              eps, serial, False)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            z[q, c] = z_s[I][c]
            kz[q, c] = k_s[I][c]
        for c in ti.static(range(3)):
            z[q, 6 + c] = ti.select(wf[I][c] > 0.0, z_u[I][c], 0.0)
            kz[q, 6 + c] = k_u[I][c]


@ti.func
def _k_stages(act: ti.template(), n, ys: ti.template(), yu: ti.template(), sig: ti.template(),
              coef: ti.template(), ws: ti.template(), wf: ti.template(),
              diag_b: ti.template(), q: ti.template(), out_s: ti.template(),
              out_u: ti.template(), walls, inv_h, sdt, eps, serial: ti.template(),
              fill: ti.template()):
    """(out_s, out_u) = K (ys, yu): ``C ys + B yu`` (C with the proximal term) and
    ``B^T ys - (W_f / sdt) yu``, on the listed indices, as stages of a kernel (those of
    :func:`taichi_vp.operators.hessian_stages`, with yu in place of ``D B^T ys``).
    fill: fill yu's ghosts first (else they must be filled)."""
    ops.divergence_listed_stages(act, n, ys, ws, q, walls, inv_h, serial)
    if ti.static(fill):
        ops.fill_face_ghosts_f(yu, walls, serial)
    ops.gamma_stage(act, n, sig, ys, coef, serial)
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        out_s[I] = ops._strain_potential_at(yu, sig, ys, coef, ws, diag_b, I, inv_h, eps,
                                            ops.MODE_HESS)
        r = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            w = wf[I][c]
            if w > 0.0:
                r[c] = q[I][c] - (w / sdt) * yu[I][c]
        out_u[I] = r


@ti.kernel
def _k_product(act: ti.types.ndarray(), n: ti.i32, ys: ti.types.ndarray(),
               yu: ti.types.ndarray(), sig: ti.types.ndarray(), coef: ti.types.ndarray(),
               ws: ti.types.ndarray(), wf: ti.types.ndarray(), diag_b: ti.types.ndarray(),
               q: ti.types.ndarray(), out_s: ti.types.ndarray(), out_u: ti.types.ndarray(),
               walls: ops.walls_t, inv_h: float, sdt: float, eps: float,
               serial: ti.template()):
    """:func:`_k_stages` as one kernel (for checks)."""
    _k_stages(act, n, ys, yu, sig, coef, ws, wf, diag_b, q, out_s, out_u, walls, inv_h, sdt,
              eps, serial, True)


@ti.kernel
def _stress_residual(act: ti.types.ndarray(), n: ti.i32, x: ti.types.ndarray(),
                     s: ti.types.ndarray(), b: ti.types.ndarray(), sign: float,
                     sig: ti.types.ndarray(),
                     coef: ti.types.ndarray(), ws: ti.types.ndarray(), wf: ti.types.ndarray(),
                     diag_b: ti.types.ndarray(), tv: ti.types.ndarray(),
                     tv2: ti.types.ndarray(), out: ti.types.ndarray(),
                     part: ti.types.ndarray(), part2: ti.types.ndarray(), walls: ops.walls_t,
                     inv_h: float, sdt: float, eps: float, serial: ti.template()) -> float:
    """|sign b - H s|^2 for s the stress part of the compact x (summed in a fixed order)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            s[I][c] = x[q, c]
    ops.hessian_stages(act, n, s, sig, coef, ws, wf, diag_b, tv, tv2, out, part, part2,
                       walls, inv_h, sdt, eps, False, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        r = sign * b[I] - out[I]
        acc = 0.0
        for c in ti.static(range(6)):
            if ws[I][c] > 0.0:
                acc += r[c] * r[c]
        part[q] = acc
    return sum_listed(part, part2, n, serial)


@ti.kernel
def _put_stress(act: ti.types.ndarray(), n: ti.i32, x: ti.types.ndarray(),
                out: ti.types.ndarray(), add: ti.template()):
    """out = (or, if ``add``, +=) the stress part of the compact x on the listed indices."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            if ti.static(add):
                out[I][c] += x[q, c]
            else:
                out[I][c] = x[q, c]


@ti.kernel
def _add_faces(act: ti.types.ndarray(), n: ti.i32, x: ti.types.ndarray(),
               y: ti.types.ndarray()):
    """y += x on the listed indices (face arrays)."""
    for q in range(n):
        y[act[q]] += x[act[q]]
