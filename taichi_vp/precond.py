"""Preconditioners of the stress solve's Newton systems, behind one small interface.

Each has ``prepare(solver, sdt)`` (once per solve: what depends on the geometry and dt
only), ``setup(solver)`` (once per Newton direction, after the cell coefficients are
current) and ``apply(r, z)`` (``z = P^-1 r`` on the listed indices, one launch). A diagonal
one also exposes ``diagonal`` (the array of P^-1), which the CG kernel applies itself
(:mod:`taichi_vp.pcg`); the others set it to None. ``make(name, solver)`` builds one by name.

* ``jacobi``: the diagonal of the Newton matrix.
* ``saddle``: the block factorization of the saddle system the Newton matrix is the Schur
  complement of, with a face multigrid on its velocity block; it brings its own Krylov
  method (flexible GMRES on stresses and velocities, ``solve``), which the Newton driver
  calls in place of CG (:mod:`taichi_vp.saddle`). Walls only.
* ``saddle-patches``: the same with the stress solves by cell patches (additive Schwarz,
  :mod:`taichi_vp.stress_patches`), which keep the normal-shear coupling of a yielded
  fluid, and three V-cycles a velocity solve where they couple (one where they do not: a
  Newtonian fluid's patches are the block Ct); its count grows least with the grid.
* ``multigrid``: a block preconditioner. The mean normal stress of each cell (the pressure
  direction, ``E q = q (1, 1, 1)/sqrt 3``) gets one geometric multigrid V-cycle on the
  pressure block ``A_p = E^T Hess Phi E = E^T dt B M^-1 B^T E``: the potential has no
  curvature along the pressure, so ``A_p`` is the fraction-weighted cell Laplacian of a
  free-surface projection, ``q^T A_p q = dt/(3 rho h^2) sum_f (W_a q_a - W_b q_b)^2 / W_f``
  over the active faces (air enters as Dirichlet, walls as Neumann, through the same
  weights the operator uses). Its condition number grows like 1/h^2, which is what makes
  Jacobi CG need iterations growing like 1/h. The rest (deviatoric normal stresses and
  shear stresses) keeps Jacobi: ``P^-1 = E V E^T + Pi D^-1 Pi``, Pi the projection off the
  pressure direction, V the V-cycle (symmetric, so P is SPD and CG applies). Along a
  periodic axis the hierarchy does not wrap (the coupling across the box's seam is left
  out): P is still SPD there, only a poorer approximation.
"""

import math

import taichi as ti

from .layout import EDGE_CELLS, PAD
from . import operators as ops
from . import reductions as red


class Jacobi:
    """P = diag(Hess Phi + eps diag(dt B M^-1 B^T)): the exact diagonal of the normal
    stresses' block and of the shear stresses, from the cell coefficients."""

    name = "jacobi"

    def __init__(self, grid):
        self.diagonal = ti.Vector.ndarray(6, grid.real, grid.storage)   # 1 / diagonal, 0 off

    def prepare(self, solver, sdt: float) -> None:
        """Once per solve, after the list: the diagonal = 0 (off the list it stays 0; an
        earlier solve's list may have reached further)."""
        red.zero(self.diagonal)

    def setup(self, solver) -> None:
        """The diagonal at the listed indices (every one with a stress weight)."""
        g = solver.grid
        jacobi_inverse(solver.act, solver.n_act, solver.sigma, solver.coef, g.w_stress,
                       solver.diag_b, self.diagonal, solver.options.proximal)

    def apply(self, r, z) -> None:
        """z = P^-1 r (over the whole grid; the diagonal is 0 off the list). The CG kernel
        applies it fused; this serves the solver's fallback direction and checks."""
        _times(self.diagonal, r, z)


@ti.kernel
def jacobi_inverse(act: ti.types.ndarray(), n: ti.i32, sig: ti.types.ndarray(),
                   coef: ti.types.ndarray(), ws: ti.types.ndarray(), diag_b: ti.types.ndarray(),
                   pinv: ti.types.ndarray(), eps: float):
    """pinv = 1 / diag(Hess Phi + eps diag_b) where W_s > 0, else 0, at the listed indices
    act[0 .. n) (every index with a stress weight is listed; pinv off the list is not
    written)."""
    for q in range(n):
        I = act[q]
        r = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        qs = ops.q_normal(sig[I][0], sig[I][1], sig[I][2])
        for s in ti.static(range(6)):
            if ws[I][s] > 0.0:
                dg = (1.0 + eps) * diag_b[I][s]
                if ti.static(s < 3):
                    dg += coef[I][3] / 3.0 + coef[I][1] * qs[s] * qs[s]
                else:
                    for o in ti.static(EDGE_CELLS[s]):
                        J = I + ti.Vector(o)
                        dg += 0.25 * coef[J][3] + coef[J][1] * sig[I][s] * sig[I][s] / 16.0
                if dg > 0.0:
                    r[s] = 1.0 / dg
        pinv[I] = r


@ti.kernel
def _times(a: ti.types.ndarray(), x: ti.types.ndarray(), out: ti.types.ndarray()):
    for I in ti.grouped(out):
        out[I] = a[I] * x[I]


# ---------------------------------------------------------------------------------------
# multigrid on the pressure block
# ---------------------------------------------------------------------------------------
MAX_LEVELS = 7        # levels of the hierarchy at most (the window's cells halve each level)
COARSEST = 3          # stop coarsening once no axis has more cells than this
SMOOTH = 2            # damped-Jacobi sweeps before and after the coarse correction
COARSE_SWEEPS = 8     # damped-Jacobi sweeps on the coarsest level
OMEGA = 0.8           # Jacobi damping (the 7-point matrix has lambda_max(D^-1 A) <= 2)
ALPHA = 1.6           # coarse-correction scaling: piecewise-constant prolongation under-
                      # corrects smooth errors; any value in (0, 2) keeps the V-cycle SPD
INV_SQRT3 = 1.0 / math.sqrt(3.0)


def level_sizes(n):
    """Cells per axis of each level: the window's cells, then halved (rounded up) until no
    axis has more than COARSEST cells or MAX_LEVELS levels are made."""
    sizes = [tuple(int(v) for v in n)]
    while max(sizes[-1]) > COARSEST and len(sizes) < MAX_LEVELS:
        sizes.append(tuple((v + 1) // 2 for v in sizes[-1]))
    return sizes


class Multigrid:
    """Block preconditioner: one V-cycle on the pressure block, Jacobi on the rest (see the
    module's docstring). Level 0 is the solver's own (padded) cell storage, the coarse
    levels are packed one after another in flat arrays; a cell's matrix row is
    (diagonal, coupling to +x, to +y, to +z). Coarse matrices are Galerkin products with
    piecewise-constant prolongation (a coarse cell is the sum of its up to 8 children).
    Runs on one thread where the solver's listed kernels do (StressSolver.serial_kernels)."""

    name = "multigrid"

    def __init__(self, grid):
        self.grid = grid
        R, S = grid.real, grid.storage
        self.jacobi = Jacobi(grid)
        self.diagonal = None
        self.sizes = level_sizes(grid.n)
        self.levels = len(self.sizes)
        offs, total = [], 0
        for sz in self.sizes[1:]:
            offs.append(total)
            total += sz[0] * sz[1] * sz[2]
        table = [0] * (4 * MAX_LEVELS)
        for lvl, (off, sz) in enumerate(zip(offs, self.sizes[1:]), start=1):
            table[4 * lvl:4 * lvl + 4] = [off, *sz]
        self.table = ti.Vector(table, dt=ti.i32)   # per level: offset, nx, ny, nz
        self.a0 = ti.Vector.ndarray(4, R, S)       # level-0 rows of A_p
        self.x0, self.t0, self.b0 = (ti.ndarray(R, S) for _ in range(3))   # iterate, temp, rhs
        m = max(total, 1)
        self.ac = ti.Vector.ndarray(4, R, m)       # coarse rows
        self.xc, self.tc, self.bc = (ti.ndarray(R, m) for _ in range(3))
        self.act = None
        self.n_act = 0

    def prepare(self, solver, sdt: float) -> None:
        """A_p on every level from the weights and dt/rho (once per solve)."""
        self.jacobi.prepare(solver, sdt)
        g = self.grid
        _pressure_rows(g.w_stress, g.w_face, self.a0, sdt / (3.0 * g.h * g.h))
        _galerkin(self.a0, self.ac, self.table, self.levels)
        self.act, self.n_act = solver.act, solver.n_act
        self._serial = solver.serial_kernels()

    def setup(self, solver) -> None:
        self.jacobi.setup(solver)

    def apply(self, r, z) -> None:
        _block_apply(self.act, self.n_act, r, z, self.jacobi.diagonal, self.a0, self.x0,
                     self.t0, self.b0, self.ac, self.xc, self.tc, self.bc, self.table,
                     OMEGA, ALPHA, self.levels, self._serial)


@ti.kernel
def _pressure_rows(ws: ti.types.ndarray(), wf: ti.types.ndarray(), a: ti.types.ndarray(),
                   c: float):
    """Rows of A_p at the cells: c = dt/(3 rho h^2); face f between cells a and b adds
    c/W_f (W_a q_a - W_b q_b)^2 to q^T A_p q."""
    n = ops._sizes(ws)
    for I in ti.grouped(a):
        row = ti.Vector([0.0, 0.0, 0.0, 0.0])
        L = I - PAD
        if 0 <= L[0] < n[0] and 0 <= L[1] < n[1] and 0 <= L[2] < n[2]:
            w = ws[I][0]
            if w > 0.0:
                for d in ti.static(range(3)):
                    e = ti.Vector.unit(3, d, ti.i32)
                    lo = wf[I][d]          # the face on the low side of the cell
                    hi = wf[I + e][d]      # on the high side
                    if lo > 0.0:
                        row[0] += c * w * w / lo
                    if hi > 0.0:
                        row[0] += c * w * w / hi
                        if L[d] + 1 < n[d]:
                            row[1 + d] = -c * w * ws[I + e][0] / hi
        a[I] = row


@ti.func
def _flat(table, lvl: ti.template(), i, j, k):
    return table[4 * lvl] + (i * table[4 * lvl + 2] + j) * table[4 * lvl + 3] + k


@ti.func
def _child_row(a0: ti.template(), ac: ti.template(), table, lvl: ti.template(), C, n0):
    """Row of the level-(lvl-1) cell C (logical index) and whether it exists."""
    row = ti.Vector([0.0, 0.0, 0.0, 0.0])
    ok = False
    if ti.static(lvl == 1):
        if C[0] < n0[0] and C[1] < n0[1] and C[2] < n0[2]:
            row = a0[C + PAD]
            ok = True
    else:
        if C[0] < table[4 * (lvl - 1) + 1] and C[1] < table[4 * (lvl - 1) + 2] and \
                C[2] < table[4 * (lvl - 1) + 3]:
            row = ac[_flat(table, lvl - 1, C[0], C[1], C[2])]
            ok = True
    return row, ok


@ti.kernel
def _galerkin(a0: ti.types.ndarray(), ac: ti.types.ndarray(), table: ti.types.vector(4 * MAX_LEVELS, ti.i32),
              levels: ti.template()):
    """Coarse rows P^T A P, level by level: the diagonal sums the children's diagonals and
    twice the couplings inside the coarse cell; a coupling sums the children's couplings
    across the coarse face."""
    n0 = ops._sizes(a0)
    for lvl in ti.static(range(1, levels)):
        for i, j, k in ti.ndrange(table[4 * lvl + 1], table[4 * lvl + 2], table[4 * lvl + 3]):
            J = ti.Vector([i, j, k])
            row = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for c in ti.static(ti.ndrange(2, 2, 2)):
                C = 2 * J + ti.Vector([c[0], c[1], c[2]])
                ch, ok = _child_row(a0, ac, table, lvl, C, n0)
                if ok:
                    row[0] += ch[0]
                    for d in ti.static(range(3)):
                        if ti.static(c[d] == 0):
                            row[0] += 2.0 * ch[1 + d]     # coupling to the sibling at c + e_d
                        else:
                            row[1 + d] += ch[1 + d]       # coupling across the coarse face
            ac[_flat(table, lvl, i, j, k)] = row


@ti.func
def _apply_row0(a0: ti.template(), x: ti.template(), I):
    row = a0[I]
    s = row[0] * x[I]
    for d in ti.static(range(3)):
        e = ti.Vector.unit(3, d, ti.i32)
        s += row[1 + d] * x[I + e] + a0[I - e][1 + d] * x[I - e]
    return s


@ti.func
def _apply_rowc(ac: ti.template(), x: ti.template(), table, lvl: ti.template(), i, j, k):
    c = _flat(table, lvl, i, j, k)
    row = ac[c]
    s = row[0] * x[c]
    ijk = ti.Vector([i, j, k])
    for d in ti.static(range(3)):
        e = ti.Vector.unit(3, d, ti.i32)
        up = ijk + e
        dn = ijk - e
        if up[d] < table[4 * lvl + 1 + d]:
            s += row[1 + d] * x[_flat(table, lvl, up[0], up[1], up[2])]
        if dn[d] >= 0:
            cd = _flat(table, lvl, dn[0], dn[1], dn[2])
            s += ac[cd][1 + d] * x[cd]
    return s


@ti.func
def _jacobi_update(x, b, ax, dg, omega, first: ti.template()):
    """One damped-Jacobi value of a cell: x + omega (b - A x) / A_cc (from x = 0 on the
    first sweep: omega b / A_cc); 0 where the cell is not an unknown (A_cc = 0)."""
    v = 0.0 * dg
    if dg > 0.0:
        if ti.static(first):
            v = omega * b / dg
        else:
            v = x + omega * (b - ax) / dg
    return v


@ti.func
def _smooth0(act: ti.template(), n, a0: ti.template(), x: ti.template(), t: ti.template(),
             b: ti.template(), omega, sweeps: ti.template(), from_zero: ti.template(),
             serial: ti.template()):
    """Damped Jacobi on level 0 (the listed cells), x from 0 if from_zero."""
    for it in ti.static(range(sweeps)):
        ti.loop_config(serialize=serial)
        for k in range(n):
            I = act[k]
            dg = a0[I][0]
            ax = 0.0 * dg
            if ti.static(not (from_zero and it == 0)):
                if dg > 0.0:
                    ax = _apply_row0(a0, x, I)
            t[I] = _jacobi_update(x[I], b[I], ax, dg, omega, from_zero and it == 0)
        ti.loop_config(serialize=serial)
        for k in range(n):
            I = act[k]
            x[I] = t[I]


@ti.func
def _smoothc(ac: ti.template(), x: ti.template(), t: ti.template(), b: ti.template(), table,
             lvl: ti.template(), omega, sweeps: ti.template(), from_zero: ti.template(),
             serial: ti.template()):
    for it in ti.static(range(sweeps)):
        ti.loop_config(serialize=serial)
        for i, j, k in ti.ndrange(table[4 * lvl + 1], table[4 * lvl + 2], table[4 * lvl + 3]):
            c = _flat(table, lvl, i, j, k)
            dg = ac[c][0]
            ax = 0.0 * dg
            if ti.static(not (from_zero and it == 0)):
                if dg > 0.0:
                    ax = _apply_rowc(ac, x, table, lvl, i, j, k)
            t[c] = _jacobi_update(x[c], b[c], ax, dg, omega, from_zero and it == 0)
        ti.loop_config(serialize=serial)
        for i, j, k in ti.ndrange(table[4 * lvl + 1], table[4 * lvl + 2], table[4 * lvl + 3]):
            c = _flat(table, lvl, i, j, k)
            x[c] = t[c]


@ti.kernel
def _block_apply(act: ti.types.ndarray(), n: ti.i32, r: ti.types.ndarray(),
                 z: ti.types.ndarray(), pinv: ti.types.ndarray(), a0: ti.types.ndarray(),
                 x0: ti.types.ndarray(), t0: ti.types.ndarray(), b0: ti.types.ndarray(),
                 ac: ti.types.ndarray(), xc: ti.types.ndarray(), tc: ti.types.ndarray(),
                 bc: ti.types.ndarray(), table: ti.types.vector(4 * MAX_LEVELS, ti.i32),
                 omega: float, alpha: float, levels: ti.template(), serial: ti.template()):
    """z = E V(E^T r) + Pi D^-1 Pi r on the listed indices (see Multigrid)."""
    n0 = ops._sizes(a0)
    # right-hand side of the pressure block: b0 = E^T r
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        b0[I] = (r[I][0] + r[I][1] + r[I][2]) * INV_SQRT3
    # down: smooth, residual, restrict
    _smooth0(act, n, a0, x0, t0, b0, omega, SMOOTH, True, serial)
    if ti.static(levels > 1):
        ti.loop_config(serialize=serial)
        for k in range(n):
            I = act[k]
            t0[I] = ti.select(a0[I][0] > 0.0, b0[I] - _apply_row0(a0, x0, I), 0.0)
        ti.loop_config(serialize=serial)
        for i, j, kk in ti.ndrange(table[5], table[6], table[7]):
            acc = 0.0
            for c in ti.static(ti.ndrange(2, 2, 2)):
                C = ti.Vector([2 * i + c[0], 2 * j + c[1], 2 * kk + c[2]])
                if C[0] < n0[0] and C[1] < n0[1] and C[2] < n0[2]:
                    acc += t0[C + PAD]
            bc[_flat(table, 1, i, j, kk)] = acc
    for lvl in ti.static(range(1, levels)):
        if ti.static(lvl == levels - 1):
            _smoothc(ac, xc, tc, bc, table, lvl, omega, COARSE_SWEEPS, True, serial)
        else:
            _smoothc(ac, xc, tc, bc, table, lvl, omega, SMOOTH, True, serial)
            ti.loop_config(serialize=serial)
            for i, j, k in ti.ndrange(table[4 * lvl + 1], table[4 * lvl + 2], table[4 * lvl + 3]):
                c = _flat(table, lvl, i, j, k)
                tc[c] = ti.select(ac[c][0] > 0.0,
                                  bc[c] - _apply_rowc(ac, xc, table, lvl, i, j, k), 0.0)
            ti.loop_config(serialize=serial)
            for i, j, k in ti.ndrange(table[4 * lvl + 5], table[4 * lvl + 6], table[4 * lvl + 7]):
                acc = 0.0
                for c in ti.static(ti.ndrange(2, 2, 2)):
                    C = ti.Vector([2 * i + c[0], 2 * j + c[1], 2 * k + c[2]])
                    if C[0] < table[4 * lvl + 1] and C[1] < table[4 * lvl + 2] and \
                            C[2] < table[4 * lvl + 3]:
                        acc += tc[_flat(table, lvl, C[0], C[1], C[2])]
                bc[_flat(table, lvl + 1, i, j, k)] = acc
    # up: prolong (scaled), smooth
    for lv in ti.static(range(levels - 2)):
        lvl = ti.static(levels - 2 - lv)     # levels-2 .. 1
        ti.loop_config(serialize=serial)
        for i, j, k in ti.ndrange(table[4 * lvl + 1], table[4 * lvl + 2], table[4 * lvl + 3]):
            c = _flat(table, lvl, i, j, k)
            if ac[c][0] > 0.0:
                xc[c] += alpha * xc[_flat(table, lvl + 1, i // 2, j // 2, k // 2)]
        _smoothc(ac, xc, tc, bc, table, lvl, omega, SMOOTH, False, serial)
    if ti.static(levels > 1):
        ti.loop_config(serialize=serial)
        for k in range(n):
            I = act[k]
            if a0[I][0] > 0.0:
                L = (I - PAD) // 2
                x0[I] += alpha * xc[_flat(table, 1, L[0], L[1], L[2])]
        _smooth0(act, n, a0, x0, t0, b0, omega, SMOOTH, False, serial)
    # z = E x0 + Pi D^-1 Pi r
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        ri = r[I]
        m = (ri[0] + ri[1] + ri[2]) / 3.0
        for s in ti.static(range(3)):
            ri[s] -= m
        zi = pinv[I] * ri
        m = (zi[0] + zi[1] + zi[2]) / 3.0
        q = x0[I] * INV_SQRT3
        for s in ti.static(range(3)):
            zi[s] += q - m
        z[I] = zi


def _saddle(grid):
    from .saddle import Saddle        # (it builds on Jacobi: imported when asked for)
    return Saddle(grid)


def _saddle_patches(grid):
    from .saddle import Saddle
    return Saddle(grid, ct="patches")


PRECONDITIONERS = {"jacobi": Jacobi, "multigrid": Multigrid, "saddle": _saddle,
                   "saddle-patches": _saddle_patches}


def make(name: str, solver):
    """The preconditioner called ``name`` for ``solver``'s grid."""
    if name not in PRECONDITIONERS:
        raise ValueError(f"unknown preconditioner {name!r}; choose from "
                         f"{sorted(PRECONDITIONERS)}")
    return PRECONDITIONERS[name](solver.grid)
