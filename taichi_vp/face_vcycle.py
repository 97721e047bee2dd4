"""A V-cycle on the face operator, from the kernels of its parts: the velocity solve of
the saddle preconditioner (docs/performance.md, "Krylov on the saddle system").

``FaceMultigrid.setup(solver, face_operator)`` builds, from the face operator's current
stencil (:mod:`taichi_vp.face_operator`), the coarse levels (:mod:`taichi_vp.face_multigrid`:
MAC prolongation, Galerkin products) until a level has at most ``coarsest`` faces, each
level's edge-patch Gauss-Seidel (:mod:`taichi_vp.face_smoother`), each level's rigid
motions (three translations, three rotations of its faces, made orthonormal in A's energy:
B maps them to 0, so only the small mass term holds them, and the interpolation does not
carry a rotation exactly) and the dense inverse of the coarsest level (from its Cholesky
factor; applied as one product with the listed faces gathered).
``vcycle(b, x)`` then sets ``x = V b`` on the finest level's unknown faces:

    x = 0; nu forward sweeps; rigid correction; coarse correction (restrict the
    residual, the next level's cycle, prolong); rigid correction; nu backward sweeps

(at the coarsest: the product with its inverse), the cycle the probe measured
(``tools/_face_multigrid.py``'s ``Hierarchy`` with ``smoother="patches-gs"``,
``surface_neumann=True``), whose map it equals to round-off (tests/test_face_operator.py).
The rigid corrections ``x += Z (Z^T (b - A x))`` and the coarsest solve run in numpy on
small arrays (six modes; at most ``coarsest`` faces). Walls only, like the coarse levels.
"""

import numpy as np
import taichi as ti

from .boundaries import PERIODIC
from .face_multigrid import PARENTS, SPAN, CoarseLevel
from .face_operator import FACE_STENCIL, ROW, list_capacity
from .face_smoother import EdgePatchGS, row_times
from .layout import PAD
from . import operators as ops

MODES = 6


class FaceMultigrid:
    """The V-cycle's levels; see the module's docstring. nu: Gauss-Seidel sweeps each way
    on the finest level (at least 1), coarse_nu on the coarse levels (default nu: the
    probe's cycle); coarsest: the most faces of the level solved directly."""

    def __init__(self, grid, nu: int = 2, coarsest: int = 400, rigid: bool = True,
                 coarse_nu: "int | None" = None):
        if int(nu) != nu or nu < 1:
            raise ValueError(f"nu must be a whole number >= 1, got {nu!r}")
        coarse_nu = nu if coarse_nu is None else coarse_nu
        if int(coarse_nu) != coarse_nu or coarse_nu < 1:
            raise ValueError(f"coarse_nu must be a whole number >= 1, got {coarse_nu!r}")
        if int(coarsest) != coarsest or coarsest < 1:
            raise ValueError(f"coarsest must be a whole number >= 1, got {coarsest!r}")
        if any(grid.walls.periodic(d) for d in range(3)):
            raise NotImplementedError("the face multigrid along a periodic axis")
        self.grid = grid
        self.nu = int(nu)
        self.coarse_nu = int(coarse_nu)
        self.coarsest = int(coarsest)
        self.rigid = bool(rigid)
        self.coarse = []          # CoarseLevel, finest first (built as needed, then reused)
        self.work = []            # per coarse level: (b, x, r) face arrays of its storage
        self.r0 = ti.Vector.ndarray(3, grid.real, grid.storage)
        self.levels = []          # the Level views of this setup, finest first
        self.smoothers = []
        self.modes = []           # per level: (Z as (listed, 18) ndarray) or None
        self.coarse_inverse = None
        self.serial = True
        self._coef = ti.ndarray(grid.real, MODES)     # Z^T r
        self._modes_nd = []                           # per level: (Z, A Z) listed arrays
        self._out0 = ti.Vector.ndarray(3, grid.real, grid.storage)

    def setup(self, solver, face_operator) -> None:
        """The levels from the face operator's current stencil (after its setup)."""
        self.serial = bool(solver.serial_kernels())
        self.levels = [face_operator.level(solver)]
        faces = int((self.grid.w_face.to_numpy() > 0).sum())
        k = 0
        n = self.grid.n
        while faces > self.coarsest:
            if k == len(self.coarse):
                lv = CoarseLevel(n, self.grid.real)
                self.coarse.append(lv)
                self.work.append(tuple(ti.Vector.ndarray(3, self.grid.real, lv.storage)
                                       for _ in range(3)))
            lv = self.coarse[k]
            lv.build(self.levels[-1], True, self.serial)
            n = lv.n
            new = lv.faces()
            if new >= faces:           # nothing to coarsen any more
                break
            faces = new
            self.levels.append(lv.level())
            k += 1
        while len(self.smoothers) < len(self.levels) - 1:
            self.smoothers.append(EdgePatchGS())
        for lv, gs in zip(self.levels[:-1], self.smoothers):
            gs.setup(lv, self.serial)
        self.modes = [self._rigid_modes(lvl) if self.rigid else None
                      for lvl in range(len(self.levels) - 1)]
        self._factor_coarsest()

    # -- the cycle --------------------------------------------------------------------
    def vcycle(self, b, x) -> None:
        """x = V b on the finest level's unknown faces (face arrays of the grid; x is
        overwritten there)."""
        self._cycle(0, b, x)

    def _arrays(self, lvl):
        return self.work[lvl - 1] if lvl > 0 else (None, None, self.r0)

    def _cycle(self, lvl, b, x):
        lv = self.levels[lvl]
        if lvl == len(self.levels) - 1:
            self._solve_coarsest(lv, b, x)
            return
        _zero_listed(lv.act, lv.n_act, x)
        gs = self.smoothers[lvl]
        nu = self.nu if lvl == 0 else self.coarse_nu
        for _ in range(nu):
            gs.sweep(b, x)
        r = self._arrays(lvl)[2]
        if not self._rigid_correct(lvl, b, x, r, keep_residual=True):
            self._residual(lvl, b, x, r)
        cb, cx, _ = self._arrays(lvl + 1)
        nxt = self.levels[lvl + 1]
        coarse = self.coarse[lvl]
        _zero_listed(nxt.act, nxt.n_act, cb)
        _restrict(lv.act, lv.n_act, lv.faces, coarse.weights, coarse.parents, coarse.act, r,
                  cb, self.serial)
        self._cycle(lvl + 1, cb, cx)
        _prolong_add(lv.act, lv.n_act, lv.faces, coarse.weights, coarse.parents, coarse.act,
                     cx, x)
        self._rigid_correct(lvl, b, x, r)
        for _ in range(nu):
            gs.sweep(b, x, reverse=True)

    def _residual(self, lvl, b, x, r):
        lv = self.levels[lvl]
        level_product(lv, x, r, self.serial, b)

    def _rigid_correct(self, lvl, b, x, r, keep_residual=False):
        """x += Z (Z^T (b - A x)): the exact correction in the level's rigid motions (r
        holds b - A x before it). keep_residual: also r -= (A Z) (Z^T r), so r is the
        residual after it (without another product). Returns whether it corrected."""
        Z = self.modes[lvl]
        if Z is None:
            return False
        lv = self.levels[lvl]
        self._residual(lvl, b, x, r)
        _dots(lv.act, lv.n_act, lv.faces, Z, r, self._coef)
        _add_modes(lv.act, lv.n_act, lv.faces, Z, self._coef, x, self.serial, 1.0)
        if keep_residual:
            _add_modes(lv.act, lv.n_act, lv.faces, self._modes_nd[lvl][1], self._coef, r,
                       self.serial, -1.0)
        return True

    # -- rigid motions ----------------------------------------------------------------
    def _rigid_modes(self, lvl):
        """The level's six rigid motions, A-orthonormal, as a (listed, 18) ndarray (column
        m of component c at 3 m + c); None if none is left. (The listed arrays go to and
        from numpy through kernels that read and write numpy in place.)"""
        lv = self.levels[lvl]
        n = max(lv.n_act, 1)
        zt, _ = self._mode_arrays(lvl, n)     # the modes, listed
        where = np.zeros((lv.n_act, 6))
        _positions(lv.act, lv.n_act, lv.faces, where)
        act, on = where[:, :3], where[:, 3:] > 0.0                # (listed, 3) each
        x = np.repeat((act - PAD)[:, None, :] + 0.5, 3, 1)
        for c in range(3):
            x[:, c, c] -= 0.5
        x -= x[on].mean(0)
        Z = np.zeros((lv.n_act, MODES, 3))                         # [q, mode, component]
        for c in range(3):
            Z[:, c, c] = 1.0
        for a in range(3):                      # rotation about axis a
            b, c = (a + 1) % 3, (a + 2) % 3
            Z[:, 3 + a, b] = -x[:, b, c]
            Z[:, 3 + a, c] = x[:, c, b]
        Z *= on[:, None, :]
        real = self.grid.np_real
        _copy_rows(Z.reshape(lv.n_act, 3 * MODES).astype(real), zt, lv.n_act)
        tmp, out = self._arrays(lvl)[2], self._scratch(lvl)
        AZ = np.zeros((lv.n_act, 3 * MODES))
        for m in range(MODES):
            _scatter(lv.act, lv.n_act, zt, m, tmp)
            level_product(lv, tmp, out, self.serial)
            _gather(lv.act, lv.n_act, out, AZ, m)
        G = np.tensordot(Z, AZ.reshape(lv.n_act, MODES, 3), axes=([0, 2], [0, 2]))
        lam, U = np.linalg.eigh(G)
        keep = lam > 1e-12 * lam.max()
        if not keep.any():
            return None
        Zk = np.zeros((lv.n_act, MODES, 3))
        Zk[:, :keep.sum()] = np.einsum("qmc,mk->qkc", Z, U[:, keep] / np.sqrt(lam[keep]))
        _copy_rows(Zk.reshape(lv.n_act, 3 * MODES).astype(real), zt, lv.n_act)
        AZk = np.einsum("qmc,mk->qkc", AZ.reshape(lv.n_act, MODES, 3),
                        U[:, keep] / np.sqrt(lam[keep]))
        AZk = np.concatenate([AZk, np.zeros((lv.n_act, MODES - AZk.shape[1], 3))], axis=1)
        _copy_rows(AZk.reshape(lv.n_act, 3 * MODES).astype(real), self._modes_nd[lvl][1],
                   lv.n_act)
        return zt

    def _mode_arrays(self, lvl, n):
        """Level lvl's two (listed, 18) arrays, kept between setups (grown as needed)."""
        while len(self._modes_nd) <= lvl:
            self._modes_nd.append(None)
        pair = self._modes_nd[lvl]
        if pair is None or pair[0].shape[0] < n:
            cap = list_capacity(n)
            pair = tuple(ti.ndarray(self.grid.real, (cap, 3 * MODES)) for _ in range(2))
            self._modes_nd[lvl] = pair
        return pair

    def _scratch(self, lvl):
        return self._out0 if lvl == 0 else self.work[lvl - 1][1]

    # -- the coarsest level -------------------------------------------------------------
    def _factor_coarsest(self):
        """The coarsest level's inverse (dense, from its Cholesky factor: at most
        ``coarsest`` faces), and where its unknown faces sit among the level's listed
        faces (flat positions 3 q + c, in the dense matrix's order)."""
        lv = self.levels[-1]
        dense, ex = level_matrix(lv)
        li = np.linalg.inv(np.linalg.cholesky(dense))
        self.coarse_inverse = li.T @ li
        ids = -np.ones(ex.shape, np.int64)
        ids[ex] = np.arange(int(ex.sum()))
        act = lv.act.to_numpy()[:lv.n_act]
        did = ids[act[:, 0], act[:, 1], act[:, 2]].ravel()      # (listed, 3) -> flat
        pos = np.nonzero(did >= 0)[0]
        if len(pos) != len(dense):
            raise RuntimeError("the coarsest level lists fewer faces than it has")
        self._coarsest_pos = pos[np.argsort(did[pos])]

    def _solve_coarsest(self, lv, b, x):
        """x = A^-1 b on the coarsest level's listed faces (0 on the others)."""
        n = lv.n_act
        gathered = np.empty((n, 3))
        _gather_faces(lv.act, n, b, gathered)
        out = np.zeros(3 * n)
        out[self._coarsest_pos] = self.coarse_inverse @ gathered.ravel()[self._coarsest_pos]
        _scatter_faces(lv.act, n, out.reshape(n, 3).astype(self.grid.np_real), x)


def level_product(lv, x, out, serial: bool, b=None) -> None:
    """out = A x, or b - A x if b is given, on a level's unknown faces (0 on its other
    listed faces; face arrays of the level)."""
    _apply(lv.act, lv.n_act, lv.stencil, lv.faces, lv.walls, x if b is None else b, x, out,
           lv.full, b is not None, serial)


def level_matrix(lv):
    """A level's operator as a dense numpy matrix on its unknown faces (in the C order of
    (i, j, k, c)), and the mask of those faces; for small levels and checks."""
    act = lv.act.to_numpy()[:lv.n_act]
    ex = lv.faces.to_numpy() > 0
    ids = -np.ones(ex.shape, np.int64)
    ids[ex] = np.arange(ex.sum())
    st = lv.stencil.to_numpy()[:lv.n_act]
    if lv.full:
        st = st.reshape(lv.n_act, 3, 3, SPAN, SPAN, SPAN)
        q, c, c2, a, b, e = np.nonzero(st)
        J = act[q] + np.stack([a, b, e], 1) - 2
        v = st[q, c, c2, a, b, e]
    else:
        parts = []
        for cc, row in enumerate(FACE_STENCIL):
            for j, (cc2, o) in enumerate(row):
                qq = np.nonzero(st[:, cc * ROW + j])[0]
                parts.append((qq, np.full(len(qq), cc), np.full(len(qq), cc2),
                              act[qq] + np.array(o), st[qq, cc * ROW + j]))
        q, c, c2, J, v = (np.concatenate(z) for z in zip(*parts))
        n = np.array(ex.shape[:3]) - 2 * PAD - 1
        for d in range(3):
            if lv.walls[2 * d] == PERIODIC:
                J[:, d] = (J[:, d] - PAD) % n[d] + PAD
    I = act[q]
    dense = np.zeros((int(ex.sum()),) * 2)
    np.add.at(dense, (ids[I[:, 0], I[:, 1], I[:, 2], c], ids[J[:, 0], J[:, 1], J[:, 2], c2]), v)
    return dense, ex


# ---------------------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------------------
@ti.kernel
def _zero_listed(act: ti.types.ndarray(), n: ti.i32, x: ti.types.ndarray()):
    for q in range(n):
        x[act[q]] = ti.Vector([0.0, 0.0, 0.0])


@ti.kernel
def _apply(act: ti.types.ndarray(), n: ti.i32, st: ti.types.ndarray(),
           faces: ti.types.ndarray(), walls: ops.walls_t, b: ti.types.ndarray(),
           x: ti.types.ndarray(), out: ti.types.ndarray(), full: ti.template(),
           residual: ti.template(), serial: ti.template()):
    """out = b - A x (``residual``) or A x (b not read) on the level's unknown faces, 0 on
    its other listed faces."""
    nn = ops._sizes(faces)
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        y = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0:
                y[c] = row_times(st, q, c, x, I, walls, nn, full)
                if ti.static(residual):
                    y[c] = b[I][c] - y[c]
        out[I] = y


@ti.kernel
def _restrict(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
              wts: ti.types.ndarray(), parents: ti.types.ndarray(),
              cact: ti.types.ndarray(), r: ti.types.ndarray(), rc: ti.types.ndarray(),
              serial: ti.template()):
    """rc += P^T r (rc cleared on the coarse list before; atomic adds, in order where
    ``serial``). parents: each fine face's parents' coarse listed slots (CoarseLevel)."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0:
                for k in range(PARENTS):
                    p = parents[q, c * PARENTS + k]
                    if p >= 0:
                        rc[cact[p]][c] += wts[q, c * PARENTS + k] * r[I][c]


@ti.kernel
def _prolong_add(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
                 wts: ti.types.ndarray(), parents: ti.types.ndarray(),
                 cact: ti.types.ndarray(), ec: ti.types.ndarray(), x: ti.types.ndarray()):
    """x += P ec on the fine level's unknown faces."""
    for q in range(n):
        I = act[q]
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0:
                acc = 0.0
                for k in range(PARENTS):
                    p = parents[q, c * PARENTS + k]
                    if p >= 0:
                        acc += wts[q, c * PARENTS + k] * ec[cact[p]][c]
                x[I][c] = x[I][c] + acc


@ti.kernel
def _gather(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(),
            dst: ti.types.ndarray(), m: ti.i32):
    """dst[q, 3 m + c] = src (a face array) at listed index q, component c."""
    for q in range(n):
        for c in ti.static(range(3)):
            dst[q, 3 * m + c] = src[act[q]][c]


@ti.kernel
def _scatter(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(), m: ti.i32,
             dst: ti.types.ndarray()):
    """The face array dst = column m of src (listed, 18) on the listed indices."""
    for q in range(n):
        dst[act[q]] = ti.Vector([src[q, 3 * m], src[q, 3 * m + 1], src[q, 3 * m + 2]])


@ti.kernel
def _dots(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
          z: ti.types.ndarray(), r: ti.types.ndarray(), out: ti.types.ndarray()):
    """out[m] = Z_m . r over the level's unknown faces (one thread: a fixed order)."""
    for m in range(MODES):
        out[m] = 0.0
    ti.loop_config(serialize=True)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0:
                for m in range(MODES):
                    out[m] += z[q, 3 * m + c] * r[I][c]


@ti.kernel
def _add_modes(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
               z: ti.types.ndarray(), y: ti.types.ndarray(), x: ti.types.ndarray(),
               serial: ti.template(), sign: float):
    """x += sign Z y on the level's unknown faces."""
    ti.loop_config(serialize=serial)
    for q in range(n):
        I = act[q]
        for c in ti.static(range(3)):
            if faces[I][c] > 0.0:
                acc = 0.0
                for m in range(MODES):
                    acc += z[q, 3 * m + c] * y[m]
                x[I][c] = x[I][c] + sign * acc


@ti.kernel
def _gather_faces(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(),
                  out: ti.types.ndarray()):
    """out[q] = the face array src at listed index q."""
    for q in range(n):
        for c in ti.static(range(3)):
            out[q, c] = src[act[q]][c]


@ti.kernel
def _scatter_faces(act: ti.types.ndarray(), n: ti.i32, src: ti.types.ndarray(),
                   dst: ti.types.ndarray()):
    """The face array dst at listed index q = src[q]."""
    for q in range(n):
        dst[act[q]] = ti.Vector([src[q, 0], src[q, 1], src[q, 2]])


@ti.kernel
def _positions(act: ti.types.ndarray(), n: ti.i32, faces: ti.types.ndarray(),
               out: ti.types.ndarray()):
    """out[q] = (listed index q's storage index, 1 on its unknown faces)."""
    for q in range(n):
        for d in ti.static(range(3)):
            out[q, d] = ti.cast(act[q][d], ti.f64)
            out[q, 3 + d] = ti.select(faces[act[q]][d] > 0.0, 1.0, 0.0)


@ti.kernel
def _copy_rows(src: ti.types.ndarray(), dst: ti.types.ndarray(), n: ti.i32):
    """dst[:n] = src (2-D arrays of one width)."""
    for q, j in ti.ndrange(n, src.shape[1]):
        dst[q, j] = src[q, j]
