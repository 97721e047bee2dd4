"""numpy algebraic (Galerkin) multigrid on the face (velocity) system, for the probe."""
import numpy as np


class Sparse:
    """A square sparse matrix in COO form with a CSR-like spmv by bincount."""

    def __init__(self, rows, cols, vals, n):
        key = rows.astype(np.int64) * n + cols
        u, inv = np.unique(key, return_inverse=True)
        self.vals = np.bincount(inv, weights=vals, minlength=len(u))
        self.rows = (u // n).astype(np.int64)
        self.cols = (u % n).astype(np.int64)
        self.n = n
        keep = self.vals != 0.0
        self.rows, self.cols, self.vals = self.rows[keep], self.cols[keep], self.vals[keep]
        self.diag = np.bincount(self.rows[self.rows == self.cols],
                                weights=self.vals[self.rows == self.cols], minlength=n)

    def __matmul__(self, x):
        return np.bincount(self.rows, weights=self.vals * x[self.cols], minlength=self.n)

    def dense(self):
        a = np.zeros((self.n, self.n))
        a[self.rows, self.cols] = self.vals
        return a


def galerkin(A, P, nc):
    """P^T A P, P given as (parent (nf, m) int, weight (nf, m)) with weight 0 for none."""
    par, wt = P
    m = par.shape[1]
    r1 = np.repeat(A.rows, m)
    c1 = par[A.cols].ravel()
    v1 = (A.vals[:, None] * wt[A.cols]).ravel()
    keep = v1 != 0.0
    r1, c1, v1 = r1[keep], c1[keep], v1[keep]
    r2 = par[r1].ravel()
    c2 = np.repeat(c1, m)
    v2 = (v1[:, None] * wt[r1]).ravel()
    keep = v2 != 0.0
    return Sparse(r2[keep], c2[keep], v2[keep], nc)


def lam_max(A, smooth, its=30, seed=1):
    """The largest eigenvalue of S A (S the smoother's operator, a function), by powers."""
    x = np.random.default_rng(seed).standard_normal(A.n)
    lam = 1.0
    for _ in range(its):
        y = smooth(A @ x)
        lam = np.linalg.norm(y) / np.linalg.norm(x)
        x = y / np.linalg.norm(y)
    return lam


def lookup(A, rows, cols):
    """A's entries at (rows, cols) (0 where A has none)."""
    key = A.rows * A.n + A.cols          # sorted: Sparse keeps np.unique's order
    q = rows.astype(np.int64) * A.n + cols
    pos = np.clip(np.searchsorted(key, q), 0, len(key) - 1)
    return np.where(key[pos] == q, A.vals[pos], 0.0)


# each edge family's four faces: (component, offset) from the edge's index (layout.py's
# strain stencils of the shear stresses)
EDGE_FACES = (
    ((0, (0, 0, 0)), (0, (0, -1, 0)), (1, (0, 0, 0)), (1, (-1, 0, 0))),   # z-edges (sxy)
    ((0, (0, 0, 0)), (0, (0, 0, -1)), (2, (0, 0, 0)), (2, (-1, 0, 0))),   # y-edges (sxz)
    ((1, (0, 0, 0)), (1, (0, 0, -1)), (2, (0, 0, 0)), (2, (0, -1, 0))),   # x-edges (syz)
)


# each vertex's twelve faces: (component, offset) from the vertex's index
VERTEX_FACES = (tuple((0, (0, a, b)) for a in (-1, 0) for b in (-1, 0))
                + tuple((1, (a, 0, b)) for a in (-1, 0) for b in (-1, 0))
                + tuple((2, (a, b, 0)) for a in (-1, 0) for b in (-1, 0)),)


class EdgePatches:
    """Additive Schwarz over the four faces around each edge, solved exactly: the fields
    without divergence that a grad-div term leaves to a point smoother are, locally, the
    curls of edge functions, each on one such patch. ``families``: the patches' shapes,
    EDGE_FACES (default) or VERTEX_FACES (the twelve faces around each vertex)."""

    def __init__(self, A, coords, comp, families=EDGE_FACES):
        n = A.n
        lo = coords.min(0) - 2
        span = coords.max(0) + 3 - lo

        def key(c, k):
            c = c - lo
            return ((k * span[0] + c[:, 0]) * span[1] + c[:, 1]) * span[2] + c[:, 2]

        fkeys = key(coords, comp)
        order = np.argsort(fkeys)
        fsorted = fkeys[order]
        patches = []
        # the edges: every index next to an active face, for each family
        m = len(families[0])
        for faces in families:
            cand = []
            for c, o in faces:
                sel = comp == c
                cand.append(coords[sel] - np.array(o))
            edges = np.unique(np.concatenate(cand), axis=0)
            ids = np.full((len(edges), m), -1, np.int64)
            for a, (c, o) in enumerate(faces):
                kk = key(edges + np.array(o), np.full(len(edges), c))
                pos = np.clip(np.searchsorted(fsorted, kk), 0, n - 1)
                found = fsorted[pos] == kk
                ids[:, a] = np.where(found, order[pos], -1)
            keep = (ids >= 0).sum(1) >= 2
            patches.append(ids[keep])
        self.ids = np.concatenate(patches)              # (npatch, m), -1: no face
        valid = self.ids >= 0
        safe = np.where(valid, self.ids, 0)
        blocks = np.zeros((len(self.ids), m, m))
        for a in range(m):
            for b in range(m):
                v = lookup(A, safe[:, a], safe[:, b])
                blocks[:, a, b] = np.where(valid[:, a] & valid[:, b], v, 0.0)
        eye = np.eye(m)[None] * (~valid)[:, :, None]      # missing faces: identity rows
        self.inv = np.linalg.inv(blocks + eye) * (valid[:, :, None] & valid[:, None, :])
        self.valid = valid
        self.safe = safe
        self.n = n
        # A by rows, for the Gauss-Seidel sweeps (Sparse keeps its entries sorted by row)
        self.csr = (np.searchsorted(A.rows, np.arange(n + 1)), A.cols, A.vals)

    def sweep(self, b, x, reverse=False):
        """One multiplicative (Gauss-Seidel) sweep over the patches, in order or reversed:
        each patch's faces take the exact correction of the residual left by the ones
        before it (a probe: a Python loop)."""
        ptr, cols, vals = self.csr
        x = x.copy()
        seq = range(len(self.ids) - 1, -1, -1) if reverse else range(len(self.ids))
        for p in seq:
            f = self.safe[p][self.valid[p]]
            r = np.empty(len(f))
            for a, i in enumerate(f):
                lo, hi = ptr[i], ptr[i + 1]
                r[a] = b[i] - vals[lo:hi] @ x[cols[lo:hi]]
            inv = self.inv[p][np.ix_(self.valid[p], self.valid[p])]
            x[f] += inv @ r
        return x

    def apply(self, r):
        rp = np.where(self.valid, r[self.safe], 0.0)
        zp = np.einsum("pab,pb->pa", self.inv, rp)
        return np.bincount(self.safe.ravel(), weights=(zp * self.valid).ravel(),
                           minlength=self.n)


def label_regions(mask):
    """Connected regions (6-neighbour) of a boolean cell array: labels 1.., 0 outside."""
    lab = np.where(mask, np.arange(1, mask.size + 1).reshape(mask.shape), 0)
    while True:
        new = lab.copy()
        for ax in range(3):
            for sh in (1, -1):
                nb = np.roll(lab, sh, ax)
                edge = [slice(None)] * 3
                edge[ax] = 0 if sh == 1 else -1
                nb[tuple(edge)] = 0
                new = np.where(mask & (nb > 0), np.maximum(new, nb), new)
        if (new == lab).all():
            break
        lab = new
    _, out = np.unique(lab, return_inverse=True)
    return out.reshape(mask.shape)


def rigid_modes(coords, comp):
    """The six rigid motions (three translations, three rotations) on the faces, by their
    logical positions: along a face's own axis its plane, across the cell centre."""
    n = len(comp)
    x = coords.astype(float) + 0.5
    x[np.arange(n), comp] -= 0.5
    x -= x.mean(0)
    Z = np.zeros((n, 6))
    for c in range(3):
        Z[comp == c, c] = 1.0
    for a in range(3):          # rotation about axis a: (b, c) -> (-x_c, x_b)
        b, c = (a + 1) % 3, (a + 2) % 3
        Z[comp == b, 3 + a] = -x[comp == b, c]
        Z[comp == c, 3 + a] = x[comp == c, b]
    return Z


class Hierarchy:
    """levels of (A, D^-1, omega, P to the next); a dense Cholesky at the coarsest. With
    ``rigid``, each level also corrects exactly in the span of the rigid motions (which B
    maps to 0: only the small mass term holds them, and interpolation of a rotation is
    not exact), before and after its coarse correction."""

    def __init__(self, A, coords, comp, nu=2, coarsest=400, omega_frac=1.0, rigid=True,
                 block=None, linear=True, smoother="jacobi", modes=None,
                 surface_neumann=False, coarse_from=None):
        """coords: (n, 3) logical face indices (the face's own axis: the plane index; the
        others: the cell index), comp: (n,) the component of each face; linear: the
        interpolation across a face's axis (see :func:`prolongation`); modes: more fields
        (n, m) of the finest level to correct exactly with the rigid motions;
        coarse_from: another operator on the finest faces whose Galerkin product makes the
        first coarse level (A itself is smoothed on the finest: a non-Galerkin hierarchy)."""
        self.levels = []
        self.rigid = []
        self.nu = nu
        # an exact solve on a set of the finest level's faces (block: their indices), after
        # the pre-smoothing and before the post-smoothing
        self.block = block
        self.patches = []              # each level's, for Gauss-Seidel sweeps (or None)
        self.gs = smoother in ("patches-gs", "vertex-gs")
        if block is not None:
            dense = A.dense()[np.ix_(block, block)]
            self.block_L = np.linalg.cholesky(dense)
        while True:
            if rigid or (modes is not None and not self.levels):
                Z = rigid_modes(coords, comp) if rigid else np.zeros((A.n, 0))
                if modes is not None and not self.levels:
                    Z = np.concatenate([Z, modes], 1)
                AZ = np.stack([A @ Z[:, i] for i in range(Z.shape[1])], 1)
                G = Z.T @ AZ
                lam, U = np.linalg.eigh(G)
                keep = lam > 1e-12 * lam.max()
                Zk = Z @ U[:, keep] / np.sqrt(lam[keep])     # A-orthonormal
                self.rigid.append(Zk)
            else:
                self.rigid.append(None)
            d = np.where(A.diag > 0, 1.0 / np.where(A.diag > 0, A.diag, 1.0), 0.0)
            if A.n <= coarsest:
                self.L = np.linalg.cholesky(A.dense())
                self.levels.append((A, lambda r, d=d: d * r, 0.0, None))
                break
            if smoother in ("patches", "patches-gs", "vertex-gs"):
                fam = VERTEX_FACES if smoother == "vertex-gs" else EDGE_FACES
                self.patches.append(EdgePatches(A, coords, comp, fam))
                dinv = self.patches[-1].apply
            else:
                self.patches.append(None)
                dinv = (lambda r, d=d: d * r)
            om = omega_frac / lam_max(A, dinv)
            P, coords, comp, nc = prolongation(coords, comp, linear, surface_neumann)
            self.levels.append((A, dinv, om, P))
            if coarse_from is not None and len(self.levels) == 1:
                A = coarse_from
            A = galerkin(A, P, nc)
        self.sizes = [lv[0].n for lv in self.levels]

    def vcycle(self, b, lvl=0):
        A, dinv, om, P = self.levels[lvl]
        if P is None:
            y = np.linalg.solve(self.L, b)
            return np.linalg.solve(self.L.T, y)
        if self.gs:
            x = np.zeros_like(b)
            for _ in range(self.nu):
                x = self.patches[lvl].sweep(b, x)
        else:
            x = om * dinv(b)
            for _ in range(self.nu - 1):
                x += om * dinv(b - A @ x)
        if lvl == 0 and self.block is not None:
            x = self._block(A, b, x)
        Z = self.rigid[lvl]
        if Z is not None:
            x += Z @ (Z.T @ (b - A @ x))
        r = b - A @ x
        par, wt = P
        nc = self.levels[lvl + 1][0].n
        rc = np.bincount(par.ravel(), weights=(wt * r[:, None]).ravel(), minlength=nc)
        ec = self.vcycle(rc, lvl + 1)
        x += (wt * ec[par]).sum(1)
        if Z is not None:
            x += Z @ (Z.T @ (b - A @ x))
        if lvl == 0 and self.block is not None:
            x = self._block(A, b, x)
        if self.gs:
            for _ in range(self.nu):
                x = self.patches[lvl].sweep(b, x, reverse=True)
        else:
            for _ in range(self.nu):
                x += om * dinv(b - A @ x)
        return x

    def _block(self, A, b, x):
        r = (b - A @ x)[self.block]
        y = np.linalg.solve(self.block_L, r)
        x = x.copy()
        x[self.block] += np.linalg.solve(self.block_L.T, y)
        return x


def prolongation(coords, comp, linear=True, surface_neumann=False):
    """MAC prolongation: along a face's own axis the coarse planes are the even fine planes
    (an odd one takes half of each coarse plane beside it); across, a fine cell takes 3/4
    of its coarse cell and 1/4 of the next one toward it (``linear``; else all of its own),
    weights renormalised over the coarse faces that exist. The coarse faces are those with
    an even fine child, so P has full column rank."""
    n = len(comp)
    ar = np.arange(n)
    own = coords[ar, comp]
    odd = own % 2 == 1
    base = coords // 2
    even_keys = np.concatenate([base[~odd], comp[~odd, None]], 1)
    uniq = np.unique(even_keys, axis=0)
    lo = coords.min(0) // 2 - 2
    span = coords.max(0) // 2 + 3 - lo

    def key(c, k):
        c = c - lo
        return ((k * span[0] + c[:, 0]) * span[1] + c[:, 1]) * span[2] + c[:, 2]

    ukeys = key(uniq[:, :3], uniq[:, 3])
    order = np.argsort(ukeys)
    ukeys_sorted = ukeys[order]
    # the candidate parents: 2 along the own axis x 2 x 2 across
    pars, wts = [], []
    for side in (0, 1):
        for s1 in (0, 1):
            for s2 in (0, 1):
                c = base.copy()
                w = np.ones(n)
                c[ar, comp] = own // 2 + np.where(odd, side, 0)
                w *= np.where(odd, 0.5, 1.0 if side == 0 else 0.0)
                for ax_i, sx in ((1, s1), (2, s2)):
                    ax = (comp + ax_i) % 3
                    fine = coords[ar, ax]
                    toward = np.where(fine % 2 == 0, -1, 1)
                    if linear:
                        c[ar, ax] = fine // 2 + sx * toward
                        w *= 0.75 if sx == 0 else 0.25
                    else:
                        w *= 1.0 if sx == 0 else 0.0
                kk = key(c, comp)
                pos = np.clip(np.searchsorted(ukeys_sorted, kk), 0, len(uniq) - 1)
                found = (ukeys_sorted[pos] == kk) & (w > 0.0)
                pars.append(np.where(found, order[pos], 0))
                wts.append(np.where(found, w, 0.0))
    par = np.stack(pars, 1)
    wt = np.stack(wts, 1)
    # renormalise across (free surface, walls): each own-axis side keeps its total
    for side in (0, 1):
        blk = wt[:, 4 * side:4 * side + 4]
        want = np.where(odd, 0.5, 1.0 if side == 0 else 0.0)
        tot = blk.sum(1)
        scale = np.where(tot > 0.0, want / np.where(tot > 0.0, tot, 1.0), 0.0)
        wt[:, 4 * side:4 * side + 4] = blk * scale[:, None]
    if surface_neumann:
        # an odd face with one coarse plane beside it: at a free surface it takes all of
        # that plane's value (the velocity goes on smoothly); at the window's low planes
        # (logical 0: the slump's floor and symmetry walls, where the normal velocity is 0)
        # it keeps half
        tot0 = wt[:, :4].sum(1)
        tot1 = wt[:, 4:].sum(1)
        low_wall = odd & (own // 2 <= 0)
        only0 = odd & (tot0 > 0) & (tot1 == 0)
        only1 = odd & (tot1 > 0) & (tot0 == 0) & ~low_wall
        wt[only0, :4] *= 2.0
        wt[only1, 4:] *= 2.0
    return (par, wt), uniq[:, :3], uniq[:, 3], len(uniq)
