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
from .face_operator import DIAG, ROW, FaceOperator
from .face_vcycle import FaceMultigrid
from .precond import Jacobi

COLUMNS = 9        # a listed index's compact entries: six stresses, three faces


class Saddle:
    """The saddle preconditioner and its GMRES (see the module's docstring), behind the
    preconditioners' interface (:mod:`taichi_vp.precond`) plus ``solve``, which the Newton
    driver calls instead of CG. ``apply`` (the solver's fallback direction) is Jacobi's.

    k, radial: Ct's pressure curvature and radial share (FaceOperator); nu, coarse_nu,
    coarsest: the V-cycle's (FaceMultigrid); restart: GMRES iterations between restarts;
    rebuild: Newton directions a hierarchy serves (1: rebuilt for every one; more reuse
    an older Newton matrix's face operator and levels, which flexible GMRES allows)."""

    name = "saddle"

    def __init__(self, grid, k: float = 0.1, radial: float = 1.0, nu: int = 2,
                 coarse_nu: "int | None" = None, coarsest: int = 400, restart: int = 40,
                 rebuild: int = 1):
        if any(grid.walls.periodic(d) for d in range(3)):
            raise NotImplementedError(
                "the saddle preconditioner needs walls on every axis (its face multigrid "
                "does not wrap around a periodic axis); use preconditioner='jacobi'")
        if int(restart) != restart or restart < 1:
            raise ValueError(f"restart must be a whole number >= 1, got {restart!r}")
        if int(rebuild) != rebuild or rebuild < 1:
            raise ValueError(f"rebuild must be a whole number >= 1, got {rebuild!r}")
        self.grid = grid
        self.restart = int(restart)
        self.rebuild = int(rebuild)
        self.diagonal = None
        self.jacobi = Jacobi(grid)
        self.face = FaceOperator(grid, k, radial)
        self.mg = FaceMultigrid(grid, nu, coarsest, coarse_nu=coarse_nu)
        R, S = grid.real, grid.storage
        v6 = lambda: ti.Vector.ndarray(6, R, S)  # noqa: E731
        v3 = lambda: ti.Vector.ndarray(3, R, S)  # noqa: E731
        self.r_s, self.t_s, self.z_s, self.k_s = v6(), v6(), v6(), v6()
        self.r_u, self.b_u, self.z_u, self.k_u = v3(), v3(), v3(), v3()
        for a in (self.r_s, self.t_s, self.z_s, self.k_s, self.r_u, self.b_u, self.z_u,
                  self.k_u):
            a.fill(0)
        self.capacity = 0
        self.packed = None       # (capacity, COLUMNS): a vector to scatter or gathered
        self.packed2 = None
        self.sdt = None
        self.built = 0           # Newton directions since the hierarchy was built
        self.setups = 0          # hierarchies built (for tests and benchmarks)

    # -- the preconditioners' interface -------------------------------------------------
    def prepare(self, solver, sdt: float) -> None:
        """Once per solve: dt/rho, and a new hierarchy at the first direction (the
        fluid moved since the last solve)."""
        self.sdt = float(sdt)
        self.built = 0

    def setup(self, solver) -> None:
        """The Jacobi diagonal always; Ct^-1, the face operator and its levels for the
        first direction of a solve and then every ``rebuild`` directions."""
        self.jacobi.setup(solver)
        if self.built % self.rebuild == 0:
            self.face.setup(solver, self.sdt)
            self.mg.setup(solver, self.face)
            self.setups += 1
        self.built += 1

    def apply(self, r, z) -> None:
        """z = D^-1 r, Jacobi's (the solver's fallback direction)."""
        self.jacobi.apply(r, z)

    # -- GMRES ----------------------------------------------------------------------------
    def solve(self, solver, sdt: float, atol: float, max_its: int):
        """solver.dirn = s with ``|-grad - H s| <= atol`` (H with the proximal term), by
        flexible GMRES on the saddle system from 0; returns (iterations, ok)."""
        n = int(solver.n_act)
        self._reserve(n)
        serial = bool(solver.serial_kernels())
        g = self.grid
        inv_h = 1.0 / g.h
        eps = solver.options.proximal
        # weights: the inverse diagonals of H (the Jacobi one) and of A, on the unknowns
        _gather(solver.act, n, self.jacobi.diagonal, self.z_u, self.packed)
        pinv = self.packed.to_numpy()[:n, :6]
        diag_a = self.face.stencil.to_numpy()[:n][:, [c * ROW + DIAG[c] for c in range(3)]]
        _mask(solver.act, n, g.w_stress, g.w_face, self.packed)
        mask = self.packed.to_numpy()[:n] > 0.0
        wt = np.zeros((n, COLUMNS))
        wt[:, :6] = pinv
        wt[:, 6:] = np.where(mask[:, 6:] & (diag_a > 0.0),
                             1.0 / np.where(diag_a > 0.0, diag_a, 1.0), 0.0)
        # a weight of 0 would hide an unknown's residual: those get the mean weight
        for cols in (slice(0, 6), slice(6, 9)):
            blk = wt[:, cols]
            m = mask[:, cols]
            good = m & (blk > 0.0)
            blk[m & ~good] = blk[good].mean() if good.any() else 1.0
            blk[~m] = 0.0
        wt = wt.ravel()
        unknown = mask.ravel().astype(float)
        _gather(solver.act, n, solver.grad, self.z_u, self.packed)
        rhs = np.zeros((n, COLUMNS))
        rhs[:, :6] = -self.packed.to_numpy()[:n, :6]
        rhs = rhs.ravel()

        def precondition_and_multiply(v):
            """(P^-1 v, K P^-1 v), compact."""
            self.packed.from_numpy(_padded(v, self.capacity))
            _scatter(solver.act, n, self.packed, self.r_s, self.r_u)
            self._precondition(solver, serial, inv_h)
            _k_product(solver.act, n, self.z_s, self.z_u, solver.sigma, solver.coef,
                       g.w_stress, g.w_face, solver.diag_b, self.b_u, self.k_s, self.k_u,
                       g.walls_vec, inv_h, sdt, eps, serial)
            _gather(solver.act, n, self.z_s, self.z_u, self.packed)
            _gather(solver.act, n, self.k_s, self.k_u, self.packed2)
            return (self.packed.to_numpy()[:n].ravel() * unknown,
                    self.packed2.to_numpy()[:n].ravel() * unknown)

        def stress_residual(x):
            """|-grad - H s| for the stress part s of x."""
            self._put_stress(solver, n, x)
            solver.hessian_product(self.t_s, self.k_s, sdt)
            _gather(solver.act, n, self.k_s, self.z_u, self.packed)
            hs = self.packed.to_numpy()[:n, :6].ravel()
            return float(np.linalg.norm(rhs.reshape(n, COLUMNS)[:, :6].ravel() - hs))

        x, its, ok = fgmres(precondition_and_multiply, rhs, wt, stress_residual, atol,
                            max_its, self.restart)
        self._put_stress(solver, n, x)
        _copy_listed(solver.act, n, self.t_s, solver.dirn)
        return its, ok

    def _precondition(self, solver, serial, inv_h):
        """(z_s, z_u) = P^-1 (r_s, r_u), the block factorization (module docstring)."""
        g = self.grid
        act, n = solver.act, int(solver.n_act)
        self.face.apply_ct_inverse(solver, self.r_s, self.t_s)
        _divergence_minus(act, n, self.t_s, g.w_stress, g.w_face, self.r_u, self.b_u,
                          g.walls_vec, inv_h, serial)
        self.mg.vcycle(self.b_u, self.z_u)
        _strain_minus(act, n, self.z_u, self.r_s, g.w_stress, self.k_s, g.walls_vec, inv_h,
                      serial)
        self.face.apply_ct_inverse(solver, self.k_s, self.z_s)
        _jacobi_where_bare(act, n, self.face.ct, self.jacobi.diagonal, solver.coef,
                           g.w_stress, self.r_s, self.z_s, serial)

    def _put_stress(self, solver, n, x):
        """t_s = the stress part of the compact x (0 off the list)."""
        full = np.zeros((self.capacity, COLUMNS))
        full[:n, :6] = x.reshape(n, COLUMNS)[:, :6]
        self.packed.from_numpy(full)
        _scatter(solver.act, n, self.packed, self.t_s, self.b_u)

    def _reserve(self, n):
        if n > self.capacity:
            self.capacity = max(64, int(1.25 * n))
            R = self.grid.real
            self.packed = ti.ndarray(R, (self.capacity, COLUMNS))
            self.packed2 = ti.ndarray(R, (self.capacity, COLUMNS))


def _padded(v, capacity):
    out = np.zeros((capacity, COLUMNS))
    out[:len(v) // COLUMNS] = v.reshape(-1, COLUMNS)
    return out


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
# kernels
# ---------------------------------------------------------------------------------------
@ti.kernel
def _gather(act: ti.types.ndarray(), n: ti.i32, s: ti.types.ndarray(), u: ti.types.ndarray(),
            out: ti.types.ndarray()):
    """out[q] = (the stress array s, the face array u) at listed index q."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            out[q, c] = s[I][c]
        for c in ti.static(range(3)):
            out[q, 6 + c] = u[I][c]


@ti.kernel
def _mask(act: ti.types.ndarray(), n: ti.i32, ws: ti.types.ndarray(), wf: ti.types.ndarray(),
          out: ti.types.ndarray()):
    """out[q] = 1 on the unknowns of listed index q (W_s > 0, W_f > 0), else 0."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            out[q, c] = ti.select(ws[I][c] > 0.0, 1.0, 0.0)
        for c in ti.static(range(3)):
            out[q, 6 + c] = ti.select(wf[I][c] > 0.0, 1.0, 0.0)


@ti.kernel
def _scatter(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(),
             s: ti.types.ndarray(), u: ti.types.ndarray()):
    """(s, u) at listed index q = src[q] (off the list they keep what they held)."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(6)):
            s[I][c] = src[q, c]
        for c in ti.static(range(3)):
            u[I][c] = src[q, 6 + c]


@ti.kernel
def _copy_listed(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(),
                 dst: ti.types.ndarray()):
    for q in range(n):
        dst[act[q]] = src[act[q]]


@ti.kernel
def _k_product(act: ti.types.ndarray(), n: ti.i32, ys: ti.types.ndarray(),
               yu: ti.types.ndarray(), sig: ti.types.ndarray(), coef: ti.types.ndarray(),
               ws: ti.types.ndarray(), wf: ti.types.ndarray(), diag_b: ti.types.ndarray(),
               q: ti.types.ndarray(), out_s: ti.types.ndarray(), out_u: ti.types.ndarray(),
               walls: ops.walls_t, inv_h: float, sdt: float, eps: float,
               serial: ti.template()):
    """(out_s, out_u) = K (ys, yu): ``C ys + B yu`` (C with the proximal term) and
    ``B^T ys - (W_f / sdt) yu``, on the listed indices (the stages of
    :func:`taichi_vp.operators.hessian_stages`, with yu in place of ``D B^T ys``)."""
    ops.divergence_listed_stages(act, n, ys, ws, q, walls, inv_h, serial)
    for d in ti.static(range(3)):
        ops._fill_face_ghosts_axis(yu, walls, d, serial)
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        b = coef[I][1]
        gm = 0.0 * b
        if b != 0.0:
            gm = b * ops.cell_bilinear(sig, ys, I)
        coef[I][2] = gm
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
def _divergence_minus(act: ti.types.ndarray(), n: ti.i32, t: ti.types.ndarray(),
                      ws: ti.types.ndarray(), wf: ti.types.ndarray(),
                      r_u: ti.types.ndarray(), out: ti.types.ndarray(), walls: ops.walls_t,
                      inv_h: float, serial: ti.template()):
    """out = B^T t - r_u on the active faces of the listed indices (0 on the others)."""
    ops.divergence_listed_stages(act, n, t, ws, out, walls, inv_h, serial)
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        r = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            if wf[I][c] > 0.0:
                r[c] = out[I][c] - r_u[I][c]
        out[I] = r


@ti.kernel
def _strain_minus(act: ti.types.ndarray(), n: ti.i32, u: ti.types.ndarray(),
                  r_s: ti.types.ndarray(), ws: ti.types.ndarray(), out: ti.types.ndarray(),
                  walls: ops.walls_t, inv_h: float, serial: ti.template()):
    """out = r_s - B u on the listed indices (u's ghosts filled first)."""
    for d in ti.static(range(3)):
        ops._fill_face_ghosts_axis(u, walls, d, serial)
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        out[I] = r_s[I] - ops._strain_potential_at(u, r_s, r_s, r_s, ws, r_s, I, inv_h, 0.0,
                                                   ops.MODE_STRAIN)


@ti.kernel
def _jacobi_where_bare(act: ti.types.ndarray(), n: ti.i32, ct: ti.types.ndarray(),
                       pinv: ti.types.ndarray(), coef: ti.types.ndarray(),
                       ws: ti.types.ndarray(), r: ti.types.ndarray(), z: ti.types.ndarray(),
                       serial: ti.template()):
    """z = pinv r at the stress unknowns where Ct has no inverse: the normal stresses of a
    listed cell without curvature, a shear stress whose edge has none."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        if ws[I][0] > 0.0 and coef[I][3] <= 0.0:
            for s in ti.static(range(3)):
                if ws[I][s] > 0.0:
                    z[I][s] = pinv[I][s] * r[I][s]
        for s in ti.static(range(3, 6)):
            if ws[I][s] > 0.0 and ct[q, 6 + s - 3] == 0.0:
                z[I][s] = pinv[I][s] * r[I][s]
