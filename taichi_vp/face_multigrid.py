"""Coarse levels of a multigrid on the face operator: MAC prolongation and the Galerkin
product ``A_c = P^T A P``, as kernels on fixed stencils.

A coarse face sits on the even fine planes: coarse face ``(J, c)`` (logical J) exists when
one of its fine children ``(I, c)`` with ``I_c = 2 J_c``, ``I_a in {2 J_a, 2 J_a + 1}``
(the other two axes) is an unknown. The prolongation P (the probe's, ``tools/
_face_multigrid.py``, which measured it):

* along a face's own axis an even fine plane is its coarse plane; an odd one takes half
  of each coarse plane beside it;
* across, a fine cell takes 3/4 of its coarse cell and 1/4 of the next one toward it;
* the weights of the coarse faces that exist are rescaled so that each own-axis side keeps
  its total (1 for an even face, 1/2 for each side of an odd one);
* ``surface_neumann``: an odd face with a coarse plane on one side only takes all of that
  plane's value (the velocity goes on smoothly through a free surface), except at the
  low wall (coarse plane 0: the slump's floor and symmetry planes, where the normal
  velocity is 0), where it keeps half.

A coarse level lists the indices of its faces and the next index along each axis (where
an edge holding the face sits). Its operator is a stencil of 3 x 125 entries per face row (every offset up
to two indices along each axis: what P^T A P reaches from the fine 15-entry stencil and,
on the next level, from itself), on the level's own listed indices. The levels keep what
they build between the setup and the cycles of one Newton step, nothing across steps.
Walls only: along a periodic axis the coarse planes would not wrap (not built yet).
"""

import numpy as np
import taichi as ti

from .boundaries import FREE_SLIP, PERIODIC
from .face_operator import FACE_STENCIL, ROW, Level, _slots, list_capacity
from .layout import PAD
from . import operators as ops

SPAN = 5                        # a coarse stencil's offsets: -2 .. 2 along each axis
CROW = 3 * SPAN ** 3            # entries of a coarse face's row
PARENTS = 8                     # a fine face's candidate coarse faces: 2 x 2 x 2


class CoarseLevel:
    """One coarse level: its faces, listed indices, prolongation from the finer level and
    Galerkin operator. ``n``: its cells per axis; built by :meth:`build`."""

    def __init__(self, n_fine, real):
        self.n = tuple((m + 1) // 2 for m in n_fine)
        self.storage = tuple(m + 2 * PAD + 1 for m in self.n)
        S = self.storage
        self.real = real
        self.exists = ti.Vector.ndarray(3, real, S)      # 1 where a coarse face exists
        self.mark = ti.ndarray(ti.i32, S)
        self.act = ti.Vector.ndarray(3, ti.i32, S[0] * S[1] * S[2])
        self.rows = ti.ndarray(ti.i32, S[0] * S[1])
        self.slot = ti.ndarray(ti.i32, S)
        self.n_act = 0
        self.walls = ti.Vector([FREE_SLIP] * 6, dt=ti.i32)   # (nothing wraps)
        self.capacity = 0
        self.stencil = None     # (capacity, 3 * CROW)
        self.fine_capacity = 0
        self.weights = None     # (fine listed, 3 * PARENTS): P's weights of each fine face
        self.parents = None     # (fine listed, 3 * PARENTS): their coarse listed slots (-1)
        self.table = ti.ndarray(ti.i32, (3, ROW, 4))     # FACE_STENCIL: (c2, offset)
        self.table.from_numpy(np.array([[(c2,) + o for c2, o in row] for row in FACE_STENCIL],
                                       np.int32))

    def build(self, fine, surface_neumann: bool, serial: bool) -> None:
        """The coarse faces, P and A_c = P^T A P from a finer level (a
        :class:`taichi_vp.face_operator.Level`: the face operator's or a coarse level's)."""
        if any(fine.walls[2 * d] == PERIODIC for d in range(3)):
            raise NotImplementedError("coarse face levels along a periodic axis")
        _mark_coarse(fine.act, fine.n_act, fine.faces, self.exists, self.mark)
        self.n_act = int(ops.list_marked(self.mark, self.act, self.rows))
        _slots(self.act, self.n_act, self.slot)
        if self.n_act > self.capacity:
            self.capacity = list_capacity(self.n_act)
            self.stencil = ti.ndarray(self.real, (self.capacity, 3 * CROW))
        if fine.n_act > self.fine_capacity:
            self.fine_capacity = list_capacity(fine.n_act)
            self.weights = ti.ndarray(self.real, (self.fine_capacity, 3 * PARENTS))
            self.parents = ti.ndarray(ti.i32, (self.fine_capacity, 3 * PARENTS))
        _prolongation(fine.act, fine.n_act, fine.faces, self.exists, self.weights,
                      surface_neumann, self.slot, self.parents)
        _galerkin(fine.act, fine.n_act, fine.slot, fine.stencil, fine.full, self.table,
                  self.weights, self.parents, self.act, self.n_act, self.stencil, serial)

    def level(self) -> Level:
        """This level, for its smoother and the next level's build."""
        return Level(self.act, self.n_act, self.slot, self.stencil, self.exists, True,
                     self.walls)

    def faces(self) -> int:
        """How many coarse faces exist."""
        return int(self.exists.to_numpy().sum())

    def stencil_numpy(self):
        """(listed, 3, 3, 5, 5, 5): entry [q, c, c2, a, b, e] couples face c of listed
        index q to face c2 at offset (a - 2, b - 2, e - 2)."""
        return self.stencil.to_numpy()[:self.n_act].reshape(
            self.n_act, 3, 3, SPAN, SPAN, SPAN)


# ---------------------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------------------
@ti.kernel
def _mark_coarse(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
                 exists: ti.types.ndarray(), mark: ti.types.ndarray()):
    for J in ti.grouped(mark):
        mark[J] = 0
        exists[J] = ti.Vector([0.0, 0.0, 0.0])
    for q in range(n):
        I = act[q]
        L = I - PAD
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0 and L[c] % 2 == 0:
                J = L // 2 + PAD
                exists[J][c] = 1.0
                # listed: the face's index, and those whose edges hold it at offset -1
                # (an edge's patch is visited at the edge's own index)
                for o in ti.static(((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1))):
                    mark[J + ti.Vector(o)] = 1


@ti.func
def _parent(I, c: ti.template(), k: ti.template()):
    """Coarse storage index of candidate parent k (side, s1, s2 in binary) of fine face
    (storage I, component c), and its unnormalised weight."""
    side = ti.static(k // 4)
    s1 = ti.static((k // 2) % 2)
    s2 = ti.static(k % 2)
    L = I - PAD
    J = L // 2
    w = 1.0
    odd = L[c] % 2 == 1
    if odd:
        J[c] = L[c] // 2 + side
        w = 0.5
    else:
        if ti.static(side == 1):
            w = 0.0
    for ax_i, s in ti.static(((1, s1), (2, s2))):
        a = ti.static((c + ax_i) % 3)
        toward = ti.select(L[a] % 2 == 0, -1, 1)
        J[a] = L[a] // 2 + s * toward
        w *= ti.static(0.75 if s == 0 else 0.25)
    return J + PAD, w


@ti.kernel
def _prolongation(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
                  exists: ti.types.ndarray(), wts: ti.types.ndarray(),
                  surface_neumann: ti.template(), cslot: ti.types.ndarray(),
                  parents: ti.types.ndarray()):
    """wts[q, 8 c + k]: P's weight of candidate parent k of fine face (listed q, component
    c) (see the module's docstring), 0 where it is none; parents[q, 8 c + k]: that parent's
    coarse listed slot, -1 where the weight is 0."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(3)):
            w = ti.Vector.zero(float, PARENTS)
            if faces[I][c] > 0.0:
                for k in ti.static(range(PARENTS)):
                    J, wk = _parent(I, c, k)
                    if exists[J][c] > 0.0:
                        w[k] = wk
                odd = (I[c] - PAD) % 2 == 1
                tot = ti.Vector([0.0, 0.0])
                for side in ti.static(range(2)):
                    want = ti.select(odd, 0.5, 1.0 if side == 0 else 0.0)
                    t = 0.0
                    for k in ti.static(range(4 * side, 4 * side + 4)):
                        t += w[k]
                    scale = ti.select(t > 0.0, want / ti.select(t > 0.0, t, 1.0), 0.0)
                    for k in ti.static(range(4 * side, 4 * side + 4)):
                        w[k] *= scale
                    tot[side] = t
                if ti.static(surface_neumann):
                    low_wall = (I[c] - PAD) // 2 <= 0
                    if odd and tot[0] > 0.0 and tot[1] == 0.0:
                        for k in ti.static(range(4)):
                            w[k] *= 2.0
                    if odd and tot[1] > 0.0 and tot[0] == 0.0 and not low_wall:
                        for k in ti.static(range(4, 8)):
                            w[k] *= 2.0
            for k in ti.static(range(PARENTS)):
                wts[q, c * PARENTS + k] = w[k]
                slot = -1
                if w[k] != 0.0:
                    J, _ = _parent(I, c, k)
                    slot = cslot[J]
                parents[q, c * PARENTS + k] = slot


@ti.func
def _coarse_pos(d):
    """A coarse stencil's position of offset d (each component in -2..2), -1 beyond."""
    pos = 0
    for a in ti.static(range(3)):
        if d[a] < -2 or d[a] > 2:
            pos = -100000
        pos = pos * SPAN + d[a] + 2
    return ti.select(pos < 0, -1, pos)


@ti.func
def _add_entry(q, c, rows, wi, cact: ti.template(), c2, v, q2, wts: ti.template(),
               parents: ti.template(), cst: ti.template()):
    """Add fine entry v (row: face c of listed q, whose parents are the coarse listed
    ``rows`` with weights wi; column: face c2 of listed q2) into the coarse rows of the
    row's parents, at the offsets of the column's parents."""
    for kj in range(PARENTS):
        cj = parents[q2, c2 * PARENTS + kj]
        if cj >= 0:
            b = wts[q2, c2 * PARENTS + kj] * v
            Pj = cact[cj]
            for ki in range(PARENTS):
                if rows[ki] >= 0:
                    pos = _coarse_pos(Pj - cact[rows[ki]])
                    if pos >= 0:
                        cst[rows[ki], c * CROW + c2 * SPAN ** 3 + pos] += wi[ki] * b


@ti.kernel
def _galerkin(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
              st: ti.types.ndarray(), fine_full: ti.template(), table: ti.types.ndarray(),
              wts: ti.types.ndarray(), parents: ti.types.ndarray(),
              cact: ti.types.ndarray(), cn: ti.i32, cst: ti.types.ndarray(),
              serial: ti.template()):
    """cst = P^T A P, scattered from each fine entry (atomic adds; on one thread where
    ``serial``, so the sums keep their order)."""
    for q in range(cn):
        for e in range(3 * CROW):
            cst[q, e] = 0.0
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in range(3):
            rows = ti.Vector.zero(ti.i32, PARENTS)
            wi = ti.Vector.zero(float, PARENTS)
            anyp = 0
            for k in range(PARENTS):
                rows[k] = parents[q, c * PARENTS + k]
                wi[k] = wts[q, c * PARENTS + k]
                if rows[k] >= 0:
                    anyp = 1
            if anyp == 1:
                if ti.static(fine_full):
                    for e in range(CROW):
                        v = st[q, c * CROW + e]
                        if v != 0.0:
                            c2 = e // SPAN ** 3
                            pos = e % SPAN ** 3
                            J = I + ti.Vector([pos // 25 - 2, (pos // 5) % 5 - 2, pos % 5 - 2])
                            _add_entry(q, c, rows, wi, cact, c2, v, slot[J], wts, parents,
                                       cst)
                else:
                    for j in range(ROW):
                        v = st[q, c * ROW + j]
                        if v != 0.0:
                            c2 = table[c, j, 0]
                            J = I + ti.Vector([table[c, j, 1], table[c, j, 2], table[c, j, 3]])
                            _add_entry(q, c, rows, wi, cact, c2, v, slot[J], wts, parents,
                                       cst)
