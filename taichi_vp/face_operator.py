"""The face (velocity) operator of the saddle preconditioner, assembled as a stencil.

A Newton step of the stress solve is the Schur complement of a saddle system on stresses
and face velocities, ``K = [[C, B], [B^T, -M/dt]]`` (C the potential's curvature, B the
weighted strain, M the faces' fluid fractions times rho). Its block preconditioner
(docs/performance.md, "Krylov on the saddle system") replaces C by ``Ct``, the part of the
curvature that each cell and each edge inverts alone, and then needs the face operator

    A = M/dt + B^T Ct^-1 B,

an implicit-viscosity operator on the faces. This module holds ``Ct^-1`` and ``A``:

* ``Ct``: at a cell, the normal stresses' 3x3 block
  ``c3 Qn + radial c1 qs qs^T + k c3 E E^T`` (``c3``, ``c1`` the Newton matrix's cell
  coefficients, ``qs = Qn sigma``, ``E = (1, 1, 1)/sqrt 3`` the pressure direction, ``k``
  a pressure curvature relative to the deviatoric one); at an edge, the diagonal
  ``sum over its four cells of c3/4 + radial c1 sigma_e^2/16``. The coupling of a cell's
  normal and shear stresses through ``f''`` is what it leaves out. A listed cell without
  curvature (``c3 = 0``) or an edge without any gets no inverse (0).
* ``A``: assembled element by element (a cell's three normal strains, each edge's shear
  strain), without probing: each element's faces are mapped through the ghost layers'
  rules (walls reflect a tangential velocity with the wall's factor, periodic axes wrap;
  the rule of :func:`taichi_vp.operators.fill_face_ghosts`), so the stencil is exactly
  the matrix of ``M/dt + B^T Ct^-1 B`` on the active faces (``W_f > 0``). A face's row
  holds 15 entries (``FACE_STENCIL``: itself, its six neighbours of its own component,
  four faces of each other component).

Both live on the solver's listed storage indices (``StressSolver.act``: every active face
and every stress unknown is on it), in arrays sized to the list, so their memory follows
the fluid, not the box. ``setup`` reads the solver's current coefficients and stresses and
keeps nothing else between calls.
"""

import math
import numbers
from typing import NamedTuple

import taichi as ti

from .boundaries import PERIODIC
from .layout import EDGE_CELLS, PAD, STRAIN_STENCIL
from . import operators as ops

CT_ENTRIES = 9          # a listed index's Ct^-1: the cell's symmetric 3x3 block, 3 edges
_SYM = ((0, 3, 4), (3, 1, 5), (4, 5, 2))   # the 3x3 block's entries in the 6 stored

# Ct's pressure curvature chosen from the viscous number (``k="auto"``): see auto_k
K_MAX = 0.1             # the best measured on the Bingham slump (viscous numbers 30-160)
V_REF = 10.0            # below this viscous number k falls in proportion
K_MIN = 1e-3            # a floor (not measured: keeps Ct^-1 finite as V -> 0)


def auto_k(viscous_number: float) -> float:
    """Ct's pressure curvature for a viscous number ``V = mubar dt / (rho h^2)``:
    ``K_MAX min(1, V / V_REF)``, at least ``K_MIN``.

    What limits the preconditioner at a low viscous number is the pressure curvature
    itself: its lowest mode is a pressure, whose true curvature (``B dt M^-1 B^T``) scales
    with V while Ct's is k (docs/performance.md). A k in proportion to V keeps that ratio,
    and the face operator's grad-div term (``1 / (k c3)``) at the same multiple of its
    mass term. Measured (docs/performance.md): 0.1 is the best at the slump's V = 30-160
    (against 0.03); on the Newtonian sphere (V = 0.4-1.9) this rule's 0.004-0.019 needs
    5.0-6.7 GMRES iterations a Newton step against 7.4-11.1 with 0.1."""
    v = float(viscous_number)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"the viscous number must be finite and > 0, got {viscous_number!r}")
    return min(K_MAX, max(K_MIN, K_MAX * v / V_REF))


def list_capacity(n: int) -> int:
    """Rows to allocate for arrays sized to n listed indices: a quarter more (the list
    grows as the fluid moves), at least 64. Every array sized to the list grows by this."""
    return max(64, int(1.25 * n))


def _face_stencil():
    """Each component's row: the (component, index offset) pairs two faces of one element
    (a cell's six, an edge's four) can have, sorted; 15 for every component (the face
    itself, its six neighbours of the same component, four of each other component)."""
    faces = [[f for s in range(3) for f in STRAIN_STENCIL[s]]] + \
        [list(STRAIN_STENCIL[s]) for s in range(3, 6)]
    pairs = set()
    for fs in faces:
        for ca, oa, _ in fs:
            for cb, ob, _ in fs:
                pairs.add((ca, cb, tuple(b - a for a, b in zip(oa, ob))))
    return tuple(tuple(sorted(p[1:] for p in pairs if p[0] == c)) for c in range(3))


FACE_STENCIL = _face_stencil()
ROW = len(FACE_STENCIL[0])      # entries of a face's row
assert all(len(r) == ROW for r in FACE_STENCIL)
ENTRIES = 3 * ROW               # a listed index's three rows
DIAG = tuple(FACE_STENCIL[c].index((c, (0, 0, 0))) for c in range(3))   # each row's diagonal


def _lookup_table():
    """[row component, column component, 27-neighbour position] -> the entry's place in
    the row, -1 where the stencil has none."""
    import numpy as np
    t = -np.ones((3, 3, 27), np.int32)
    for c, row in enumerate(FACE_STENCIL):
        for j, (c2, o) in enumerate(row):
            t[c, c2, (o[0] + 1) * 9 + (o[1] + 1) * 3 + o[2] + 1] = j
    return t


class Level(NamedTuple):
    """What the smoother and the Galerkin product read of a level: its listed storage
    indices (``act``, the first ``n_act``), their positions (``slot``, -1 off the list),
    the operator's stencil, an array > 0 on the level's unknown faces, whether the stencil
    is a coarse level's (3 x 125 entries a row) or the face operator's (15), and the walls
    (periodic axes wrap; coarse levels have none)."""
    act: object
    n_act: int
    slot: object
    stencil: object
    faces: object
    full: bool
    walls: object


def _positive_finite(x) -> bool:
    """x is a real number (not a bool), finite and > 0."""
    return (isinstance(x, numbers.Real) and not isinstance(x, bool)
            and math.isfinite(x) and x > 0.0)


class FaceOperator:
    """``Ct^-1`` and the stencil of ``A = M/dt + B^T Ct^-1 B`` on a grid's listed indices.

    k: the pressure curvature over the deviatoric one in Ct (> 0), or ``"auto"``: chosen at
    each setup from the viscous number (:func:`auto_k`); ``k_used`` holds the last one.
    radial: the share of the potential's radial curvature kept."""

    def __init__(self, grid, k: "float | str" = "auto", radial: float = 1.0):
        if not (k == "auto" if isinstance(k, str) else _positive_finite(k)):
            raise ValueError(f"the pressure curvature k must be a finite number > 0 or "
                             f"'auto', got {k!r}")
        if not (0.0 <= radial <= 1.0):
            raise ValueError(f"radial must lie in [0, 1], got {radial!r}")
        self.grid = grid
        self.k = None if k == "auto" else float(k)     # None: auto
        self.k_used = None
        self.radial = float(radial)
        self.slot = ti.ndarray(ti.i32, grid.storage)   # listed position of an index, -1 off
        self.lookup = ti.ndarray(ti.i32, (3, 3, 27))
        self.lookup.from_numpy(_lookup_table())
        self.capacity = 0
        self.ct = None          # (capacity, CT_ENTRIES)
        self.stencil = None     # (capacity, ENTRIES): component c's row at c * ROW
        self.n = 0

    def _reserve(self, n: int) -> None:
        if n > self.capacity:
            cap = list_capacity(n)
            R = self.grid.real
            self.ct = ti.ndarray(R, (cap, CT_ENTRIES))
            self.stencil = ti.ndarray(R, (cap, ENTRIES))
            self.capacity = cap

    def setup(self, solver, sdt: float) -> None:
        """Ct^-1 and A at the solver's current stresses and Newton coefficients (its
        indices listed, ``coef`` current with ghosts filled); sdt = dt / rho."""
        g = self.grid
        n = int(solver.n_act)
        self._reserve(n)
        self.n = n
        serial = bool(solver.serial_kernels())
        k = self.k
        if k is None:
            k = auto_k(solver.rheology.mubar * sdt / g.h ** 2)
        self.k_used = k
        _slots(solver.act, n, self.slot)
        _ct_inverse(solver.act, n, solver.sigma, solver.coef, g.w_stress, self.ct, k,
                    self.radial, serial)
        _assemble(solver.act, n, self.slot, self.lookup, self.ct, g.w_stress, g.w_face,
                  g.walls_vec, self.stencil, 1.0 / g.h, 1.0 / sdt, serial)

    def apply_ct_inverse(self, solver, x, out) -> None:
        """out = Ct^-1 x on the listed indices (stress arrays; out is left as it was off
        the list, where Ct^-1 has no entries)."""
        _ct_apply(solver.act, self.n, self.ct, x, self.grid.w_stress, out,
                  bool(solver.serial_kernels()))

    def apply(self, solver, x, out) -> None:
        """out = A x on the listed indices (face arrays; x is read on active faces only,
        out is 0 on the listed inactive faces)."""
        from .face_vcycle import level_product    # (the product every level shares)
        level_product(self.level(solver), x, out, bool(solver.serial_kernels()))

    def level(self, solver) -> Level:
        """This operator as the finest level of a multigrid."""
        g = self.grid
        return Level(solver.act, self.n, self.slot, self.stencil, g.w_face, False,
                     g.walls_vec)

    def stencil_numpy(self):
        """The stencil as a numpy array (n listed, 3 components, 3 components, 3, 3, 3):
        entry ``[q, c, c2, a, b, e]`` couples face c of listed index q to face c2 at index
        offset ``(a - 1, b - 1, e - 1)`` (wrapped along periodic axes)."""
        import numpy as np
        st = self.stencil.to_numpy()[:self.n]
        out = np.zeros((self.n, 3, 3, 3, 3, 3), st.dtype)
        for c, row in enumerate(FACE_STENCIL):
            for j, (c2, o) in enumerate(row):
                out[:, c, c2, o[0] + 1, o[1] + 1, o[2] + 1] = st[:, c * ROW + j]
        return out


# ---------------------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------------------
@ti.kernel
def _slots(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray()):
    for I in ti.grouped(slot):
        slot[I] = -1
    for q in range(n):
        slot[act[q]] = q


@ti.func
def _normal_block(sig: ti.template(), coef: ti.template(), I, k, radial):
    """Ct's 3x3 block of the normal stresses at cell I."""
    qs = ops.q_normal(sig[I][0], sig[I][1], sig[I][2])
    c1 = radial * coef[I][1]
    c3 = coef[I][3]
    m = ti.Matrix([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    for a in ti.static(range(3)):
        for b in ti.static(range(3)):
            qn = ti.static((2.0 if a == b else -1.0) / 6.0)
            m[a, b] = c3 * qn + c1 * qs[a] * qs[b] + k * c3 / 3.0
    return m


@ti.kernel
def _ct_inverse(act: ti.types.ndarray(), n: ti.i32, sig: ti.types.ndarray(),
                coef: ti.types.ndarray(), ws: ti.types.ndarray(), ct: ti.types.ndarray(),
                k: float, radial: float, serial: ti.template()):
    """ct[q] = (the cell's inverse 3x3 block as 6 entries, each edge's inverse diagonal)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for e in ti.static(range(CT_ENTRIES)):
            ct[q, e] = 0.0
        if ws[I][0] > 0.0 and coef[I][3] > 0.0:
            inv = _normal_block(sig, coef, I, k, radial).inverse()
            for a in ti.static(range(3)):
                for b in ti.static(range(a, 3)):
                    ct[q, _SYM[a][b]] = inv[a, b]
        for s in ti.static(range(3, 6)):
            if ws[I][s] > 0.0:
                d = 0.0
                for o in ti.static(EDGE_CELLS[s]):
                    J = I + ti.Vector(o)
                    d += 0.25 * coef[J][3] + radial * coef[J][1] * sig[I][s] ** 2 / 16.0
                if d > 0.0:
                    ct[q, 6 + s - 3] = 1.0 / d


@ti.kernel
def _ct_apply(act: ti.types.ndarray(), n: ti.i32, ct: ti.types.ndarray(),
              x: ti.types.ndarray(), ws: ti.types.ndarray(), out: ti.types.ndarray(),
              serial: ti.template()):
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        out[I] = ct_times(ct, x, ws, q, I)


@ti.func
def ct_times(ct: ti.template(), x: ti.template(), ws: ti.template(), q, I):
    """(Ct^-1 x) at listed index q (storage index I): six stress values, 0 where no
    stress unknown lives."""
    r = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for a in ti.static(range(3)):
        acc = 0.0
        for b in ti.static(range(3)):
            acc += ct[q, _SYM[a][b]] * x[I][b]
        r[a] = acc
    for s in ti.static(range(3, 6)):
        r[s] = ct[q, 6 + s - 3] * x[I][s]
    for s in ti.static(range(6)):
        if ws[I][s] <= 0.0:
            r[s] = 0.0
    return r


@ti.func
def _real_face(J, c: ti.template(), walls, n):
    """The unknown face that padded face (J, component c) holds, and the factor: the
    ghost layers' rules (fill_face_ghosts, axis by axis, so a corner's factors multiply);
    factor 0 where no rule reaches (a normal face outside the box)."""
    R = J
    f = 1.0
    for d in ti.static(range(3)):
        lo = J[d] - PAD
        per = walls[2 * d] == PERIODIC
        if ti.static(c == d):
            if per and lo == n[d]:
                lo = 0
            elif lo < 0 or lo > n[d]:
                f = 0.0
        else:
            if lo == -1:
                if per:
                    lo = n[d] - 1
                else:
                    f *= ops._factor(walls[2 * d])
                    lo = 0
            elif lo == n[d]:
                if per:
                    lo = 0
                else:
                    f *= ops._factor(walls[2 * d + 1])
                    lo = n[d] - 1
            elif lo < -1 or lo > n[d]:
                f = 0.0
        R[d] = lo + PAD
    return R, f


@ti.func
def _offset_slot(Ra, Rb, walls, n):
    """The stencil position (0..26) of face index Rb seen from Ra, the offset wrapped
    along periodic axes; -1 if it is more than one index away."""
    pos = 0
    for d in ti.static(range(3)):
        o = Rb[d] - Ra[d]
        if walls[2 * d] == PERIODIC:
            o = (o + 1 + n[d]) % n[d] - 1
        if o < -1 or o > 1:
            pos = -1000
        pos = pos * 3 + o + 1
    return ti.select(pos < 0, -1, pos)


@ti.func
def _sym(a, b):
    """The position of the 3x3 block's entry (a, b) among the 6 stored (_SYM)."""
    return ti.select(a == b, a, 2 + a + b)


@ti.func
def _element(st: ti.template(), slot: ti.template(), lut: ti.template(), ct: ti.template(),
             wf: ti.template(), walls, nn, q, R, f, g, comp, m: ti.template(),
             cell: ti.template(), cinv):
    """Add an element's B_e^T Ct_e^-1 B_e into the rows of its m faces: face a is the
    unknown R[a] of component comp[a] with the ghost factor f[a] and strain coefficient
    g[a]; a cell's faces come in pairs (one per normal strain, coupled by its block), an
    edge's share one strain (cinv: its Ct^-1)."""
    for a in range(m):
        Ra = ti.Vector([R[a, 0], R[a, 1], R[a, 2]])
        ca = comp[a]
        if f[a] != 0.0 and wf[Ra][ca] > 0.0:
            row = slot[Ra]
            for b in range(m):
                Rb = ti.Vector([R[b, 0], R[b, 1], R[b, 2]])
                cb = comp[b]
                if f[b] != 0.0 and wf[Rb][cb] > 0.0:
                    pos = _offset_slot(Ra, Rb, walls, nn)
                    j = -1
                    if pos >= 0:
                        j = lut[ca, cb, pos]
                    if j >= 0:
                        c = cinv
                        if ti.static(cell):
                            c = ct[q, _sym(a // 2, b // 2)]
                        st[row, ca * ROW + j] += f[a] * f[b] * g[a] * g[b] * c


@ti.kernel
def _assemble(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
              lut: ti.types.ndarray(), ct: ti.types.ndarray(), ws: ti.types.ndarray(), wf: ti.types.ndarray(),
              walls: ops.walls_t, st: ti.types.ndarray(), inv_h: float, inv_sdt: float,
              serial: ti.template()):
    """st = the stencil of M/dt + B^T Ct^-1 B: the mass on the diagonal, then each
    element's ``B_e^T Ct_e^-1 B_e`` added into the rows of its (mapped) faces."""
    nn = ops._sizes(ws)
    for q in range(n):
        I = act[q]
        for e in range(ENTRIES):
            st[q, e] = 0.0
        for c in ti.static(range(3)):
            if wf[I][c] > 0.0:
                st[q, c * ROW + DIAG[c]] = wf[I][c] * inv_sdt
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        # the cell: three normal strains, each of two faces, coupled by the block
        if ct[q, 0] != 0.0 or ct[q, 1] != 0.0 or ct[q, 2] != 0.0:
            R = ti.Matrix.zero(ti.i32, 6, 3)
            f = ti.Vector.zero(float, 6)
            g = ti.Vector.zero(float, 6)
            comp = ti.Vector.zero(ti.i32, 6)
            for s in ti.static(range(3)):
                for j in ti.static(range(2)):
                    e = ti.static(STRAIN_STENCIL[s][j])
                    Rf, ff = _real_face(I + ti.Vector(e[1]), e[0], walls, nn)
                    for d in ti.static(range(3)):
                        R[2 * s + j, d] = Rf[d]
                    f[2 * s + j] = ff
                    g[2 * s + j] = e[2] * ws[I][s] * inv_h
                    comp[2 * s + j] = e[0]
            _element(st, slot, lut, ct, wf, walls, nn, q, R, f, g, comp, 6, True, 0.0)
        # each edge: one shear strain of four faces
        for s in ti.static(range(3, 6)):
            cinv = ct[q, 6 + s - 3]
            if cinv != 0.0:
                R = ti.Matrix.zero(ti.i32, 4, 3)
                f = ti.Vector.zero(float, 4)
                g = ti.Vector.zero(float, 4)
                comp = ti.Vector.zero(ti.i32, 4)
                for j in ti.static(range(4)):
                    e = ti.static(STRAIN_STENCIL[s][j])
                    Rf, ff = _real_face(I + ti.Vector(e[1]), e[0], walls, nn)
                    for d in ti.static(range(3)):
                        R[j, d] = Rf[d]
                    f[j] = ff
                    g[j] = e[2] * ws[I][s] * inv_h
                    comp[j] = e[0]
                _element(st, slot, lut, ct, wf, walls, nn, q, R, f, g, comp, 4, False, cinv)


@ti.func
def _neighbour(I, o: ti.template(), walls, n):
    """Index I moved by the offset o, wrapped along periodic axes."""
    J = I + ti.Vector(o)
    for d in ti.static(range(3)):
        if ti.static(o[d] != 0):
            if walls[2 * d] == PERIODIC:
                J[d] = (J[d] - PAD + n[d]) % n[d] + PAD
    return J

