"""Gauss-Seidel over edge patches: the smoother of a multigrid on the face operator.

The face operator ``A = M/dt + B^T Ct^-1 B`` (:mod:`taichi_vp.face_operator`) has a
grad-div part of weight ``1/k`` (the pressure curvature in Ct is small), so a point
smoother leaves the fields without divergence unsmoothed. Those are, locally, the curls
of edge functions, each on the four faces around one edge (docs/performance.md). So each
sweep visits every edge's patch (an edge family after another, the edges of a family in
the listed order) and gives its unknown faces (at least two) the exact correction of the
residual left by the patches before it: ``x_p += A_pp^-1 (b - A x)_p``.

``EdgePatchGS().setup(level, serial)`` inverts each patch's block of a level's operator
(a :class:`taichi_vp.face_operator.Level`: the face operator's 15-entry stencil, or a
coarse level's, :mod:`taichi_vp.face_multigrid`); ``sweep(b, x, reverse)`` runs one sweep
in place on x, forward or backward (the families and the edges in reverse order). A
forward sweep followed by a backward one is a symmetric smoother. It is multiplicative,
so it runs on one thread, in a fixed order (bit-reproducible); a coloured, parallel sweep
for a GPU is not built yet.
"""

import taichi as ti

from .face_operator import FACE_STENCIL, ROW, _neighbour, list_capacity
from .face_multigrid import CROW, SPAN
from .layout import STRAIN_STENCIL
from . import operators as ops

FAMILIES = (3, 4, 5)          # the edge families: stress components sxy, sxz, syz
PATCH = 16                    # a patch's inverse block: 4 x 4


def _block_entry(a, b, s, full):
    """Where the entry (face a, face b) of family s's patch sits in face a's row."""
    ca, oa, _ = STRAIN_STENCIL[s][a]
    cb, ob, _ = STRAIN_STENCIL[s][b]
    d = tuple(y - x for x, y in zip(oa, ob))
    if full:
        return ca * CROW + cb * SPAN ** 3 + ((d[0] + 2) * SPAN + d[1] + 2) * SPAN + d[2] + 2
    return ca * ROW + FACE_STENCIL[ca].index((cb, d))


_BLOCK = tuple(tuple(tuple(tuple(_block_entry(a, b, s, full) for b in range(4))
                           for a in range(4)) for s in FAMILIES) for full in (False, True))


class EdgePatchGS:
    """Multiplicative Schwarz (Gauss-Seidel) over each edge's four faces, on a level's
    stencil."""

    def __init__(self):
        self.capacity = 0
        self.inv = None        # (capacity, 3 families * PATCH)
        self.lv = None

    def setup(self, level, serial: bool) -> None:
        """Invert each patch's block at the level's current stencil (kept: ``sweep``
        reads this level until the next setup)."""
        n = level.n_act
        if n > self.capacity:
            cap = list_capacity(n)
            self.inv = ti.ndarray(level.stencil.dtype, (cap, len(FAMILIES) * PATCH))
            self.capacity = cap
        self.lv = level
        _patch_inverses(level.act, n, level.slot, level.stencil, level.faces, self.inv,
                        level.full, serial)

    def sweep(self, b, x, reverse: bool = False) -> None:
        """One Gauss-Seidel sweep over the patches for A x = b, in place on x (face arrays
        of the level; x is read on its unknown faces and changed only there)."""
        lv = self.lv
        _sweep(lv.act, lv.n_act, lv.slot, lv.stencil, self.inv, lv.faces, lv.walls, b, x,
               lv.full, reverse)


@ti.kernel
def _patch_inverses(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
                    st: ti.types.ndarray(), faces: ti.types.ndarray(),
                    inv: ti.types.ndarray(), full: ti.template(), serial: ti.template()):
    """inv[q, family] = the inverse of the patch's block on its unknown faces (0 in the
    rows and columns of the others; all 0 for a patch of fewer than two unknown faces)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for f in ti.static(range(len(FAMILIES))):
            s = ti.static(FAMILIES[f])
            ok = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for a in ti.static(range(4)):
                c, o, _ = ti.static(STRAIN_STENCIL[s][a])
                if faces[I + ti.Vector(o)][c] > 0.0:
                    ok[a] = 1.0
            m = ti.Matrix([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
            for a in ti.static(range(4)):
                ca, oa, _ = ti.static(STRAIN_STENCIL[s][a])
                if ok[a] > 0.0:
                    row = slot[I + ti.Vector(oa)]
                    for b in ti.static(range(4)):
                        if ok[b] > 0.0:
                            m[a, b] = st[row, _BLOCK[int(full)][f][a][b]]
                else:
                    m[a, a] = 1.0
            r = m.inverse()
            keep = ok.sum() >= 2.0
            for a in ti.static(range(4)):
                for b in ti.static(range(4)):
                    inv[q, f * PATCH + 4 * a + b] = ti.select(
                        keep and ok[a] > 0.0 and ok[b] > 0.0, r[a, b], 0.0)


@ti.func
def row_times(st: ti.template(), row, c: ti.template(), x: ti.template(), P, walls, nn,
              full: ti.template()):
    """(A x) at face P of component c, whose row is listed at ``row`` (a coarse level's
    stencil if ``full``, else the face operator's)."""
    acc = 0.0
    if ti.static(full):
        for c2 in ti.static(range(3)):
            for pos in range(SPAN ** 3):
                v = st[row, c * CROW + c2 * SPAN ** 3 + pos]
                if v != 0.0:
                    J = P + ti.Vector([pos // 25 - 2, (pos // 5) % 5 - 2, pos % 5 - 2])
                    acc += v * x[J][c2]
    else:
        for j in ti.static(range(ROW)):
            c2, o = ti.static(FACE_STENCIL[c][j])
            acc += st[row, c * ROW + j] * x[_neighbour(P, o, walls, nn)][c2]
    return acc


@ti.kernel
def _sweep(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
           st: ti.types.ndarray(), inv: ti.types.ndarray(), faces: ti.types.ndarray(),
           walls: ops.walls_t, b: ti.types.ndarray(), x: ti.types.ndarray(),
           full: ti.template(), reverse: ti.template()):
    nn = ops._sizes(faces)
    for k in ti.static(range(len(FAMILIES))):
        f = ti.static(len(FAMILIES) - 1 - k if reverse else k)
        s = ti.static(FAMILIES[f])
        ti.loop_config(serialize=True)
        for qq in range(n):
            q = n - 1 - qq if ti.static(reverse) else qq
            I = act[q]
            if inv[q, f * PATCH] != 0.0 or inv[q, f * PATCH + 5] != 0.0 or \
                    inv[q, f * PATCH + 10] != 0.0:
                r = ti.Vector([0.0, 0.0, 0.0, 0.0])
                for a in ti.static(range(4)):
                    c, o, _ = ti.static(STRAIN_STENCIL[s][a])
                    P = I + ti.Vector(o)
                    if faces[P][c] > 0.0:
                        r[a] = b[P][c] - row_times(st, slot[P], c, x, P, walls, nn, full)
                for a in ti.static(range(4)):
                    c, o, _ = ti.static(STRAIN_STENCIL[s][a])
                    P = I + ti.Vector(o)
                    dx = 0.0
                    for e in ti.static(range(4)):
                        dx += inv[q, f * PATCH + 4 * a + e] * r[e]
                    if faces[P][c] > 0.0:
                        x[P][c] = x[P][c] + dx
