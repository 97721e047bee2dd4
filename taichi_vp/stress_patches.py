"""The stress solves of the saddle preconditioner by cell patches (additive Schwarz).

The block factorization of :mod:`taichi_vp.saddle` needs ``Ct^-1``, an approximate inverse
of C, the potential's curvature in stress space. Per cell, C is

    C = sum over cells c of  c3_c Q_c + c1_c (Q_c sigma)(Q_c sigma)^T

(``J2 = sigma^T Q_c sigma`` at cell c: its three normal stresses through ``Qn`` and a
quarter of the squares of its twelve edges' shear stresses; ``c3``, ``c1`` the Newton
coefficients, :func:`taichi_vp.operators.cell_j2`). The block Ct of
:mod:`taichi_vp.face_operator` keeps a cell's normal block and each edge's diagonal; what
it leaves out, the coupling of a cell's normal and shear stresses and of its edges with one
another through ``c1``, is what makes the saddle preconditioner's count grow with the grid
on a Bingham fluid near its yield stress (docs/performance.md). This module keeps it:

    Ct^-1 = sum over the patch cells c of  R_c^T D M_c^-1 D R_c,

a patch being a listed cell with curvature (``c3 > 0``) and its 15 stress unknowns (its
three normal stresses, its twelve edges), ``M_c`` C restricted to them (every cell's terms
that reach two of them, so also its neighbours' on shared edges) plus the pressure
curvature ``k c3 E E^T`` on the normal block (as in the block Ct), ``D`` 1 on the normals
and ``1/sqrt(m)`` on an edge that ``m`` patches hold (1/2 inside the fluid, where all four
of its cells are patches; so that where C has no coupling, a Newtonian fluid's, this Ct^-1
is the block one). ``M_c`` is factored once per setup (Cholesky, 15 x 15) and each
application solves every patch, then gathers each unknown's share from the patches that
hold it, so the result does not depend on the order of the loops. An unknown that no patch
holds is left to the caller (``covered``).

Measured (docs/performance.md): with the later V-cycles on this Ct's own face operator
(:func:`patch_face_residual`), the slump's GMRES iterations per Newton step grow with
exponent 0.079 against the fluid cells from 25 to 100 cells, against 0.18 with the block Ct.
"""

import taichi as ti

from .face_operator import list_capacity
from .layout import CELL_EDGES, EDGE_CELLS
from . import operators as ops

# a patch's unknowns: (stress component, index offset from its cell)
SLOTS = tuple([(s, (0, 0, 0)) for s in range(3)]
              + [(s, o) for s in range(3, 6) for o in CELL_EDGES[s]])
NS = len(SLOTS)                  # 15
NT = NS * (NS + 1) // 2          # a patch's stored entries: the lower triangle, by rows


def _cells_of(a):
    """The offsets (from a patch's cell) of the cells whose J2 holds slot a (an edge)."""
    s, o = SLOTS[a]
    return frozenset(tuple(oi + ei for oi, ei in zip(o, eo)) for eo in EDGE_CELLS[s])


# slot pairs (a <= b, both edges) and the cells whose J2 holds both
_COMMON = {(a, b): tuple(sorted(_cells_of(a) & _cells_of(b)))
           for a in range(3, NS) for b in range(a, NS)}
# an edge at an index, seen from each of its four cells: (cell offset, slot in that patch)
_EDGE_SLOTS = {s: tuple((eo, SLOTS.index((s, tuple(-v for v in eo)))) for eo in EDGE_CELLS[s])
               for s in range(3, 6)}


class StressPatches:
    """The patches' factors on a grid's listed indices (arrays sized to the list, grown
    as it grows); ``setup`` reads the solver's current stresses and coefficients and keeps
    nothing else between calls."""

    def __init__(self, grid):
        self.grid = grid
        self.capacity = 0
        self.fac = None        # (capacity, NT): M_c's lower triangle, then its Cholesky factor
        self.y = None          # (capacity, NS): each patch's solution (scratch)
        self.pat = None        # (capacity,) i32: 1 where the listed index is a patch cell
        self.wt = None         # (capacity, 3): each edge's weight D, 1/sqrt(its patches)
        self.n = 0
        self.patches = 0       # patch cells at the last setup
        self.coupled = 0       # of them, those whose C couples normals and edges (c1 != 0)

    def _reserve(self, n: int) -> None:
        if n > self.capacity:
            cap = list_capacity(n)
            R = self.grid.real
            self.fac = ti.ndarray(R, (cap, NT))
            self.y = ti.ndarray(R, (cap, NS))
            self.pat = ti.ndarray(ti.i32, cap)
            self.wt = ti.ndarray(R, (cap, 3))
            self.capacity = cap

    def setup(self, solver, slot, k: float) -> None:
        """Every patch's M_c factored, and each edge's weight, at the solver's current
        stresses and Newton coefficients (indices listed, coefficients' ghosts filled);
        slot: the listed position of each storage index (FaceOperator.slot, current); k:
        the pressure curvature relative to the deviatoric one (as in the block Ct). A
        patch whose M_c is not positive definite (round-off: C is a convex potential's
        curvature) is dropped."""
        if not (k > 0.0):
            raise ValueError(f"the pressure curvature k must be > 0, got {k!r}")
        n = int(solver.n_act)
        self._reserve(n)
        self.n = n
        counts = _factor(solver.act, n, slot, solver.sigma, solver.coef, self.grid.w_stress,
                         self.fac, self.pat, self.wt, float(k), bool(solver.serial_kernels()))
        self.patches, self.coupled = int(counts[0]), int(counts[1])

    def apply(self, solver, slot, x, out, cov) -> None:
        """out = Ct^-1 x on the listed indices (0 on the unknowns no patch holds) and cov =
        1 on the unknowns some patch holds, else 0 (stress arrays); slot: the listed
        position of each storage index (FaceOperator.slot, current)."""
        _apply(solver.act, self.n, slot, x, self.grid.w_stress, self.fac, self.pat,
               self.wt, self.y, out, cov, bool(solver.serial_kernels()))

    def args(self):
        """The arrays the kernels' stages take, in their order (fac, pat, wt, y)."""
        return self.fac, self.pat, self.wt, self.y


# ---------------------------------------------------------------------------------------
# kernels and stages
# ---------------------------------------------------------------------------------------
@ti.func
def _tri(i, j):
    """Where entry (i, j), j <= i, of a patch's lower triangle is stored."""
    return i * (i + 1) // 2 + j


@ti.kernel
def _factor(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
            sig: ti.types.ndarray(), coef: ti.types.ndarray(), ws: ti.types.ndarray(),
            fac: ti.types.ndarray(), pat: ti.types.ndarray(), wt: ti.types.ndarray(),
            k: float, serial: ti.template()) -> ti.types.vector(2, ti.i32):
    """fac[q] = the Cholesky factor of M_c at each patch cell (pat[q] = 1), then wt[q] =
    each edge's D; returns (the patches, those of them with c1 != 0)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        pat[q] = 0
        if ws[I][0] > 0.0 and coef[I][3] > 0.0:
            c1 = coef[I][1]
            c3 = coef[I][3]
            qs = ops.q_normal(sig[I][0], sig[I][1], sig[I][2])
            sv = ti.Vector([0.0] * NS)
            on = ti.Vector([0] * NS)
            for a in ti.static(range(NS)):
                J = I + ti.Vector(SLOTS[a][1])
                sv[a] = sig[J][SLOTS[a][0]]
                on[a] = ti.select(ws[J][SLOTS[a][0]] > 0.0, 1, 0)
            for a in ti.static(range(NS)):
                for b in ti.static(range(a, NS)):
                    v = 0.0 * c1
                    if ti.static(b < 3):               # the normal block
                        qn = ti.static((2.0 if a == b else -1.0) / 6.0)
                        v = c3 * qn + c1 * qs[a] * qs[b] + k * c3 / 3.0
                    elif ti.static(a < 3):             # a normal and an edge
                        v = 0.25 * c1 * qs[a] * sv[b]
                    else:                              # two edges
                        for o in ti.static(_COMMON[(a, b)]):
                            v += coef[I + ti.Vector(o)][1]
                        v *= sv[a] * sv[b] / 16.0
                        if ti.static(a == b):
                            for o in ti.static(sorted(_cells_of(a))):
                                v += 0.25 * coef[I + ti.Vector(o)][3]
                    # an unknown the patch lacks: its row and column of the identity
                    if ti.static(a == b):
                        fac[q, _tri(b, a)] = ti.select(on[a] == 1, v, 1.0)
                    else:
                        fac[q, _tri(b, a)] = ti.select(on[a] * on[b] == 1, v, 0.0)
            ok = 1
            for j in range(NS):                  # Cholesky in place (loops, not unrolled)
                d = fac[q, _tri(j, j)]
                for m in range(j):
                    d -= fac[q, _tri(j, m)] ** 2
                if d <= 0.0:
                    ok = 0
                d = ti.select(d > 0.0, ti.sqrt(d), 1.0)    # (a dropped patch stays finite)
                fac[q, _tri(j, j)] = d
                for i in range(j + 1, NS):
                    v = fac[q, _tri(i, j)]
                    for m in range(j):
                        v -= fac[q, _tri(i, m)] * fac[q, _tri(j, m)]
                    fac[q, _tri(i, j)] = v / d
            pat[q] = ok
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for s in ti.static(range(3, 6)):
            m = 0
            for e in ti.static(_EDGE_SLOTS[s]):
                p = slot[I + ti.Vector(e[0])]
                if p >= 0:
                    m += pat[p]
            wt[q, s - 3] = ti.select(m > 0, 1.0 / ti.sqrt(ti.max(m, 1) * 1.0), 0.0)
    total = ti.Vector([0, 0])
    for q in range(n):        # (integer sums: the same in any order, parallel on a GPU)
        if pat[q] == 1:
            total += ti.Vector([1, ti.select(coef[act[q]][1] != 0.0, 1, 0)])
    return total


@ti.func
def _weight(slot: ti.template(), wt: ti.template(), J, a: ti.template()):
    """D at slot a of a patch (J the slot's storage index, a listed one)."""
    w = 1.0
    if ti.static(a >= 3):
        p = slot[J]
        w = 0.0
        if p >= 0:
            w = wt[p, SLOTS[a][0] - 3]
    return w


@ti.func
def patch_solve_stage(act: ti.template(), n, slot: ti.template(), x: ti.template(),
                      ws: ti.template(), fac: ti.template(), pat: ti.template(),
                      wt: ti.template(), y: ti.template(), serial: ti.template()):
    """y[q] = D M_c^-1 D R_c x at every patch cell q (a stage of a kernel)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        if pat[q] == 1:
            I = act[q]
            for a in ti.static(range(NS)):
                J = I + ti.Vector(SLOTS[a][1])
                y[q, a] = ti.select(ws[J][SLOTS[a][0]] > 0.0,
                                    _weight(slot, wt, J, a) * x[J][SLOTS[a][0]], 0.0)
            for i in range(NS):                  # L L^T y = y
                v = y[q, i]
                for m in range(i):
                    v -= fac[q, _tri(i, m)] * y[q, m]
                y[q, i] = v / fac[q, _tri(i, i)]
            for i_ in range(NS):
                i = NS - 1 - i_
                v = y[q, i]
                for m in range(i + 1, NS):
                    v -= fac[q, _tri(m, i)] * y[q, m]
                y[q, i] = v / fac[q, _tri(i, i)]
            for a in ti.static(range(NS)):
                J = I + ti.Vector(SLOTS[a][1])
                y[q, a] = ti.select(ws[J][SLOTS[a][0]] > 0.0,
                                    _weight(slot, wt, J, a) * y[q, a], 0.0)


@ti.func
def patch_gather_at(slot: ti.template(), ws: ti.template(), pat: ti.template(),
                    y: ti.template(), q, I):
    """(Ct^-1 x at listed index q, storage index I: its six stresses, 0 where no patch
    holds one; and which of them a patch holds, 1 or 0), after patch_solve_stage."""
    r = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    cov = ti.Vector([0, 0, 0, 0, 0, 0])
    if pat[q] == 1 and ws[I][0] > 0.0:
        for a in ti.static(range(3)):
            if ws[I][a] > 0.0:
                r[a] = y[q, a]
                cov[a] = 1
    for s in ti.static(range(3, 6)):
        if ws[I][s] > 0.0:
            for e in ti.static(_EDGE_SLOTS[s]):
                p = slot[I + ti.Vector(e[0])]
                if p >= 0:
                    if pat[p] == 1:
                        r[s] += y[p, e[1]]
                        cov[s] = 1
    return r, cov


@ti.func
def patch_apply_stages(act: ti.template(), n, slot: ti.template(), x: ti.template(),
                       ws: ti.template(), fac: ti.template(), pat: ti.template(),
                       wt: ti.template(), y: ti.template(), out: ti.template(),
                       cov: ti.template(), with_cov: ti.template(), serial: ti.template()):
    """out = Ct^-1 x on the listed indices (0 on the unknowns no patch holds); if
    ``with_cov``, cov = 1 on the unknowns some patch holds, else 0 (stages of a kernel)."""
    patch_solve_stage(act, n, slot, x, ws, fac, pat, wt, y, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        r, c = patch_gather_at(slot, ws, pat, y, q, I)
        out[I] = r
        if ti.static(with_cov):
            cov[I] = c


@ti.kernel
def _apply(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
           x: ti.types.ndarray(), ws: ti.types.ndarray(), fac: ti.types.ndarray(),
           pat: ti.types.ndarray(), wt: ti.types.ndarray(), y: ti.types.ndarray(),
           out: ti.types.ndarray(), cov: ti.types.ndarray(), serial: ti.template()):
    patch_apply_stages(act, n, slot, x, ws, fac, pat, wt, y, out, cov, True, serial)


@ti.func
def patch_face_residual_stages(act: ti.template(), n, slot: ti.template(), z: ti.template(),
                               b: ti.template(), ws: ti.template(), wf: ti.template(),
                               fac: ti.template(), pat: ti.template(), wt: ti.template(),
                               y: ti.template(), t1: ti.template(), t2: ti.template(),
                               out: ti.template(), walls, inv_h, inv_sdt,
                               serial: ti.template()):
    """out = b - (M/dt + B^T Ct^-1 B) z on the active faces, 0 on the other listed ones
    (Ct^-1 this module's; t1, t2 stress scratch; z's ghosts are filled)."""
    ops.fill_face_ghosts_f(z, walls, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        t1[I] = ops._strain_potential_at(z, t1, t1, t1, ws, t1, I, inv_h, 0.0,
                                         ops.MODE_STRAIN)
    patch_apply_stages(act, n, slot, t1, ws, fac, pat, wt, y, t2, t2, False, serial)
    ops.divergence_listed_stages(act, n, t2, ws, out, walls, inv_h, serial)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        r = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            w = wf[I][c]
            if w > 0.0:
                r[c] = b[I][c] - (w * inv_sdt * z[I][c] + out[I][c])
        out[I] = r


@ti.kernel
def patch_face_residual(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
                        z: ti.types.ndarray(), b: ti.types.ndarray(), ws: ti.types.ndarray(),
                        wf: ti.types.ndarray(), fac: ti.types.ndarray(),
                        pat: ti.types.ndarray(), wt: ti.types.ndarray(),
                        y: ti.types.ndarray(), t1: ti.types.ndarray(),
                        t2: ti.types.ndarray(), out: ti.types.ndarray(), walls: ops.walls_t,
                        inv_h: float, inv_sdt: float, serial: ti.template()):
    """:func:`patch_face_residual_stages` as one kernel: the residual a later V-cycle of
    the velocity solve works on, when the stress solves are this module's."""
    patch_face_residual_stages(act, n, slot, z, b, ws, wf, fac, pat, wt, y, t1, t2, out,
                               walls, inv_h, inv_sdt, serial)
