"""Gauss-Seidel over edge patches: the smoother of a multigrid on the face operator.

The face operator ``A = M/dt + B^T Ct^-1 B`` (:mod:`taichi_vp.face_operator`) has a
grad-div part of weight ``1/k`` (the pressure curvature in Ct is small), so a point
smoother leaves the fields without divergence unsmoothed. Those are, locally, the curls
of edge functions, each on the four faces around one edge (docs/performance.md). So each
sweep visits every edge's patch (an edge family after another, the edges of a family in
the listed order) and gives its active faces (at least two) the exact correction of the
residual left by the patches before it: ``x_p += A_pp^-1 (b - A x)_p``.

``EdgePatchGS(face_operator).setup(solver)`` inverts each patch's block of A (after the
operator's ``setup``); ``sweep(solver, b, x, reverse)`` runs one sweep in place on x,
forward or backward (the families and the edges in reverse order). A forward sweep
followed by a backward one is a symmetric smoother. It is multiplicative, so on a CPU the
sweep runs on one thread, in a fixed order (bit-reproducible); a coloured, parallel sweep
for a GPU is not built yet.
"""

import taichi as ti

from .face_operator import FACE_STENCIL, ROW, _neighbour
from .layout import STRAIN_STENCIL
from . import operators as ops

FAMILIES = (3, 4, 5)          # the edge families: stress components sxy, sxz, syz
PATCH = 16                    # a patch's inverse block: 4 x 4


def _block_entry(a, b, s):
    """Where the entry (face a, face b) of family s's patch sits in face a's row."""
    ca, oa, _ = STRAIN_STENCIL[s][a]
    cb, ob, _ = STRAIN_STENCIL[s][b]
    return ca * ROW + FACE_STENCIL[ca].index((cb, tuple(y - x for x, y in zip(oa, ob))))


_BLOCK = tuple(tuple(tuple(_block_entry(a, b, s) for b in range(4)) for a in range(4))
               for s in FAMILIES)


class EdgePatchGS:
    """Multiplicative Schwarz (Gauss-Seidel) over each edge's four faces, on the stencil
    of a :class:`taichi_vp.face_operator.FaceOperator`."""

    def __init__(self, face_operator):
        self.op = face_operator
        self.capacity = 0
        self.inv = None        # (capacity, 3 families * PATCH)

    def setup(self, solver) -> None:
        """Invert each patch's block at the operator's current stencil."""
        n = self.op.n
        if n > self.capacity:
            cap = max(64, int(1.25 * n))
            self.inv = ti.ndarray(self.op.grid.real, (cap, len(FAMILIES) * PATCH))
            self.capacity = cap
        _patch_inverses(solver.act, n, self.op.slot, self.op.stencil, self.op.grid.w_face,
                        self.inv, bool(solver.serial_kernels()))

    def sweep(self, solver, b, x, reverse: bool = False) -> None:
        """One Gauss-Seidel sweep over the patches for A x = b, in place on x (face arrays;
        x is read on the active faces and changed only there)."""
        g = self.op.grid
        _sweep(solver.act, self.op.n, self.op.slot, self.op.stencil, self.inv, g.w_face,
               g.walls_vec, b, x, reverse)


@ti.kernel
def _patch_inverses(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
                    st: ti.types.ndarray(), wf: ti.types.ndarray(), inv: ti.types.ndarray(),
                    serial: ti.template()):
    """inv[q, family] = the inverse of the patch's block on its active faces (0 in the
    rows and columns of the others; all 0 for a patch of fewer than two active faces)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for f in ti.static(range(len(FAMILIES))):
            s = ti.static(FAMILIES[f])
            ok = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for a in ti.static(range(4)):
                c, o, _ = ti.static(STRAIN_STENCIL[s][a])
                if wf[I + ti.Vector(o)][c] > 0.0:
                    ok[a] = 1.0
            m = ti.Matrix([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
            for a in ti.static(range(4)):
                ca, oa, _ = ti.static(STRAIN_STENCIL[s][a])
                if ok[a] > 0.0:
                    row = slot[I + ti.Vector(oa)]
                    for b in ti.static(range(4)):
                        if ok[b] > 0.0:
                            m[a, b] = st[row, _BLOCK[f][a][b]]
                else:
                    m[a, a] = 1.0
            r = m.inverse()
            keep = ok.sum() >= 2.0
            for a in ti.static(range(4)):
                for b in ti.static(range(4)):
                    inv[q, f * PATCH + 4 * a + b] = ti.select(
                        keep and ok[a] > 0.0 and ok[b] > 0.0, r[a, b], 0.0)


@ti.func
def _row_times(st: ti.template(), row, c: ti.template(), x: ti.template(), P, walls, nn):
    """(A x) at face P of component c, whose row is listed at ``row``."""
    acc = 0.0
    for j in ti.static(range(ROW)):
        c2, o = ti.static(FACE_STENCIL[c][j])
        acc += st[row, c * ROW + j] * x[_neighbour(P, o, walls, nn)][c2]
    return acc


@ti.kernel
def _sweep(act: ti.types.ndarray(), n: ti.i32, slot: ti.types.ndarray(),
           st: ti.types.ndarray(), inv: ti.types.ndarray(), wf: ti.types.ndarray(),
           walls: ops.walls_t, b: ti.types.ndarray(), x: ti.types.ndarray(),
           reverse: ti.template()):
    nn = ops._sizes(wf)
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
                    if wf[P][c] > 0.0:
                        r[a] = b[P][c] - _row_times(st, slot[P], c, x, P, walls, nn)
                for a in ti.static(range(4)):
                    c, o, _ = ti.static(STRAIN_STENCIL[s][a])
                    P = I + ti.Vector(o)
                    dx = 0.0
                    for e in ti.static(range(4)):
                        dx += inv[q, f * PATCH + 4 * a + e] * r[e]
                    if wf[P][c] > 0.0:
                        x[P][c] = x[P][c] + dx
