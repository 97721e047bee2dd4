"""The face operator of the saddle preconditioner, A = M/dt + B^T Ct^-1 B, assembled as a
stencil element by element: it must be the matrix of the matrix-free product (the solver's
own B and B^T kernels around Ct^-1) on the active faces, whatever the walls (periodic,
no-slip, free-slip) and the fractions; and Ct^-1 must invert each cell's and edge's block."""

import numpy as np
import pytest

import taichi_vp as vp
from taichi_vp import operators as ops
from taichi_vp.face_operator import FaceOperator
from taichi_vp.face_smoother import EdgePatchGS
from taichi_vp.face_vcycle import FaceMultigrid
from taichi_vp.layout import EDGE_CELLS, PAD, STRAIN_STENCIL

from helpers import random_state, random_stress

DT = 0.05
RHO = 1000.0
QN = np.array([[2, -1, -1], [-1, 2, -1], [-1, -1, 2]]) / 6.0


def _walls(kind):
    if kind == "periodic":
        return vp.Walls.make("free_slip", x="periodic", z_minus="no_slip")
    return vp.Walls.make("free_slip")


@pytest.fixture(scope="module", params=["periodic", "walls"])
def state(request):
    """A solver at a random Bingham stress with its Newton coefficients current (the
    rigid cells' curvature floor in force), and the face operator set up there."""
    rng = np.random.default_rng(3)
    if request.param == "periodic":
        grid = vp.MacGrid((5, 4, 6), 0.1, _walls("periodic"))
        random_state(grid, rng)
    else:
        # a block with a ragged top: coarse levels then have edges whose index holds no
        # face of their own, only faces one index below
        grid = vp.MacGrid((8, 7, 9), 0.1, _walls("walls"))
        x = grid.cell_centres()
        top = 0.45 + 0.25 * rng.uniform(size=grid.n[:2])[..., None]
        phi = np.maximum.reduce([x[..., 0] - 0.63, x[..., 1] - 0.55, x[..., 2] - top])
        grid.set_phi(phi)
    # viscous number mubar dt / (rho h^2) = 30, as in the slump: A is not mass-dominated
    solver = vp.StressSolver(grid, vp.bingham(6000.0, 30.0), RHO)
    solver.sigma.from_numpy(random_stress(grid, rng, scale=20.0))
    sdt = DT / RHO
    solver._prepare(sdt)
    solver._list_indices()
    solver._evaluate(sdt, 1.0 / grid.h)
    fop = FaceOperator(grid, k=0.1)
    fop.setup(solver, sdt)
    return grid, solver, fop, rng


def _matrix_free(grid, solver, fop, x):
    """M/dt x + B^T Ct^-1 B x by the solver's kernels, on the active faces."""
    wf = grid.w_face.to_numpy()
    vel, s_in, s_out, bt = solver.tv, solver.cg.p, solver.cg.z, solver.tv2
    vel.from_numpy(x * (wf > 0))
    ops.fill_face_ghosts(vel, grid.walls_vec)
    ops.strain_plus_potential(vel, solver.sigma, solver.sigma, solver.coef, grid.w_stress,
                              solver.diag_b, s_in, 1.0 / grid.h, 0.0, ops.MODE_STRAIN)
    s_out.fill(0)
    fop.apply_ct_inverse(solver, s_in, s_out)
    solver._divergence(s_out, bt)
    return (wf * RHO / DT * x + bt.to_numpy()) * (wf > 0)


def test_stencil_is_the_matrix_free_operator(state):
    grid, solver, fop, rng = state
    wf = grid.w_face.to_numpy()
    x = rng.standard_normal(wf.shape) * (wf > 0)
    want = _matrix_free(grid, solver, fop, x)
    out = solver.tv2
    xin = solver.tv
    xin.from_numpy(x)
    out.fill(0)
    fop.apply(solver, xin, out)
    got = out.to_numpy()
    scale = np.abs(want).max()
    # the viscous part must matter, or the comparison would only check the mass
    mass = np.abs(wf * RHO / DT * x).max()
    assert np.abs(want - wf * RHO / DT * x).max() > 0.1 * mass
    assert np.abs(got - want).max() <= 1e-12 * scale
    assert np.all(got[wf <= 0] == 0.0)


def test_stencil_is_symmetric_positive_definite(state):
    grid, solver, fop, rng = state
    wf = grid.w_face.to_numpy()
    x = rng.standard_normal(wf.shape) * (wf > 0)
    y = rng.standard_normal(wf.shape) * (wf > 0)
    ax, ay = (_matrix_free(grid, solver, fop, v) for v in (x, y))
    assert abs((y * ax).sum() - (x * ay).sum()) <= 1e-12 * np.abs(y * ax).sum()
    assert (x * ax).sum() > 0.0


def test_ct_inverse_inverts_each_block(state):
    """Ct^-1 x against the blocks built here: a cell's normal block
    c3 Qn + c1 qs qs^T + k c3 E E^T, an edge's sum of c3/4 + c1 s^2/16 over its cells."""
    grid, solver, fop, rng = state
    ws = grid.w_stress.to_numpy()
    coef = solver.coef.to_numpy()
    sig = solver.sigma.to_numpy()
    x = rng.standard_normal(ws.shape) * (ws > 0)
    solver.cg.p.from_numpy(x)
    solver.cg.z.fill(0)
    fop.apply_ct_inverse(solver, solver.cg.p, solver.cg.z)
    y = solver.cg.z.to_numpy()
    cells = np.argwhere((ws[..., 0] > 0) & (coef[..., 3] > 0))
    assert len(cells) > 10
    for I in map(tuple, cells):
        qs = QN @ sig[I][:3]
        blk = coef[I][3] * QN + coef[I][1] * np.outer(qs, qs) + 0.1 * coef[I][3] / 3.0
        assert np.allclose(blk @ y[I][:3], x[I][:3], rtol=1e-10, atol=1e-12)
    n_edges = 0
    for s in range(3, 6):
        for I in map(tuple, np.argwhere(ws[..., s] > 0)):
            d = sum(0.25 * coef[tuple(np.add(I, o))][3]
                    + coef[tuple(np.add(I, o))][1] * sig[I][s] ** 2 / 16.0 for o in EDGE_CELLS[s])
            if d > 0:
                n_edges += 1
                assert y[I][s] * d == pytest.approx(x[I][s], rel=1e-10)
    assert n_edges > 10


def test_bad_options_are_clear_errors(state):
    grid = state[0]
    with pytest.raises(ValueError, match="pressure curvature"):
        FaceOperator(grid, k=0.0)
    with pytest.raises(ValueError, match="radial"):
        FaceOperator(grid, radial=1.5)


def _dense(grid, solver, fop):
    """The stencil as a dense matrix on the active faces (C order of (i, j, k, c))."""
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    ids = -np.ones(fmask.shape, np.int64)
    ids[fmask] = np.arange(fmask.sum())
    st = fop.stencil_numpy()
    act = solver.act.to_numpy()[:fop.n]
    n = np.array(grid.n)
    q, c, c2, a, b, e = np.nonzero(st)
    I = act[q]
    J = I + np.stack([a, b, e], 1) - 1
    for d in range(3):
        if grid.walls.periodic(d):
            J[:, d] = (J[:, d] - PAD) % n[d] + PAD
    a_mat = np.zeros((fmask.sum(),) * 2)
    np.add.at(a_mat, (ids[I[:, 0], I[:, 1], I[:, 2], c], ids[J[:, 0], J[:, 1], J[:, 2], c2]),
              st[q, c, c2, a, b, e])
    return a_mat, ids


def _reference_sweep(a_mat, ids, b, x, reverse):
    """Gauss-Seidel over the edge patches in numpy: families sxy, sxz, syz, each edge of
    a family in index order (every storage index); each patch of at least two unknown
    faces (ids >= 0) solved exactly."""
    shape = np.array(ids.shape[:3])
    idx = np.argwhere(np.ones(tuple(shape), bool))
    idx = idx[np.all((idx >= 1) & (idx < shape - 1), axis=1)]
    patches = []
    for s in (3, 4, 5):
        f = np.stack([ids[tuple((idx + np.array(o)).T) + (c,)] for c, o, _ in STRAIN_STENCIL[s]],
                     1)
        patches += [row[row >= 0] for row in f if (row >= 0).sum() >= 2]
    x = x.copy()
    for f in (patches[::-1] if reverse else patches):
        r = b[f] - a_mat[f] @ x
        x[f] += np.linalg.solve(a_mat[np.ix_(f, f)], r)
    return x


def test_edge_patch_gauss_seidel_is_the_reference_sweep_and_smooths(state):
    grid, solver, fop, rng = state
    gs = EdgePatchGS()
    gs.setup(fop.level(solver), True)
    a_mat, ids = _dense(grid, solver, fop)
    fmask = grid.w_face.to_numpy() > 0
    b = rng.standard_normal(a_mat.shape[0])
    x0 = rng.standard_normal(a_mat.shape[0])
    want = _reference_sweep(a_mat, ids, b, x0, False)
    want = _reference_sweep(a_mat, ids, b, want, True)
    bb, xx = (np.zeros(fmask.shape) for _ in range(2))
    bb[fmask], xx[fmask] = b, x0
    solver.tv.from_numpy(bb)
    solver.tv2.from_numpy(xx)
    gs.sweep(solver.tv, solver.tv2)
    gs.sweep(solver.tv, solver.tv2, reverse=True)
    got = solver.tv2.to_numpy()
    assert np.abs(got[fmask] - want).max() <= 1e-10 * np.abs(want).max()
    assert np.all(got[~fmask] == 0.0)
    # a smoother: the error in A's energy norm shrinks, and most in its rough part
    x_star = np.linalg.solve(a_mat, b)
    energy = lambda e: float(e @ a_mat @ e)   # noqa: E731
    assert energy(want - x_star) < 0.5 * energy(x0 - x_star)


def _coarse_dense(level):
    """A coarse level's stencil as a dense matrix on its faces (C order of (i, j, k, c))."""
    ex = level.exists.to_numpy() > 0
    ids = -np.ones(ex.shape, np.int64)
    ids[ex] = np.arange(ex.sum())
    st = level.stencil_numpy()
    act = level.act.to_numpy()[:level.n_act]
    q, c, c2, a, b, e = np.nonzero(st)
    I = act[q]
    J = I + np.stack([a, b, e], 1) - 2
    a_mat = np.zeros((ex.sum(),) * 2)
    np.add.at(a_mat, (ids[I[:, 0], I[:, 1], I[:, 2], c], ids[J[:, 0], J[:, 1], J[:, 2], c2]),
              st[q, c, c2, a, b, e])
    return a_mat, ex, ids


def test_galerkin_levels_are_the_probes(state):
    """Two coarse levels by the kernels against the probe's numpy prolongation and
    Galerkin product (tools/_face_multigrid.py, whose V-cycle the probe measured)."""
    grid, solver, fop, rng = state
    if any(grid.walls.periodic(d) for d in range(3)):
        pytest.skip("coarse levels: walls only")
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
    from _face_multigrid import Sparse, galerkin, prolongation
    from taichi_vp.face_multigrid import CoarseLevel

    a_mat, ids = _dense(grid, solver, fop)
    fmask = grid.w_face.to_numpy() > 0
    where = np.argwhere(fmask)
    coords, comp = where[:, :3] - PAD, where[:, 3]
    r, c = np.nonzero(a_mat)
    A = Sparse(r, c, a_mat[r, c], a_mat.shape[0])
    lvl1 = CoarseLevel(grid.n, grid.real)
    lvl1.build(fop.level(solver), True, True)
    lvl2 = CoarseLevel(lvl1.n, grid.real)
    lvl2.build(lvl1.level(), True, True)
    for level in (lvl1, lvl2):
        P, coords, comp, nc = prolongation(coords, comp, True, True)
        A = galerkin(A, P, nc)
        got, ex, _ = _coarse_dense(level)
        assert ex.sum() == nc and nc >= 12
        assert np.array_equal(np.argwhere(ex)[:, :3] - PAD, coords)
        want = A.dense()
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()


def test_edge_patch_gauss_seidel_on_a_coarse_level(state):
    """The same sweep on a coarse level's 3 x 125 stencil."""
    grid, solver, fop, rng = state
    if any(grid.walls.periodic(d) for d in range(3)):
        pytest.skip("coarse levels: walls only")
    from taichi_vp.face_multigrid import CoarseLevel
    lvl1 = CoarseLevel(grid.n, grid.real)
    lvl1.build(fop.level(solver), True, True)
    a_mat, ex, ids = _coarse_dense(lvl1)
    gs = EdgePatchGS()
    gs.setup(lvl1.level(), True)
    b = rng.standard_normal(a_mat.shape[0])
    x0 = rng.standard_normal(a_mat.shape[0])
    want = _reference_sweep(a_mat, ids, b, x0, False)
    want = _reference_sweep(a_mat, ids, b, want, True)
    bb, xx = (np.zeros(ex.shape) for _ in range(2))
    bb[ex], xx[ex] = b, x0
    import taichi as ti
    b_t, x_t = (ti.Vector.ndarray(3, grid.real, ex.shape[:3]) for _ in range(2))
    b_t.from_numpy(bb)
    x_t.from_numpy(xx)
    gs.sweep(b_t, x_t)
    gs.sweep(b_t, x_t, reverse=True)
    got = x_t.to_numpy()
    assert np.abs(got[ex] - want).max() <= 1e-10 * np.abs(want).max()
    x_star = np.linalg.solve(a_mat, b)
    energy = lambda e: float(e @ a_mat @ e)   # noqa: E731
    assert energy(want - x_star) < 0.5 * energy(x0 - x_star)


@pytest.mark.parametrize("coarsest", [40, 150])
def test_vcycle_is_the_probes(state, coarsest):
    """The V-cycle of the kernels (Gauss-Seidel patches, rigid corrections, Galerkin
    levels, a dense coarsest solve) is the probe's numpy V-cycle, whose contraction the
    probe measured (0.15 on the slump at 26 to 100 cells), and it contracts here too."""
    grid, solver, fop, rng = state
    if any(grid.walls.periodic(d) for d in range(3)):
        with pytest.raises(NotImplementedError):
            FaceMultigrid(grid)
        return
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
    from _face_multigrid import Hierarchy, Sparse

    a_mat, ids = _dense(grid, solver, fop)
    fmask = grid.w_face.to_numpy() > 0
    where = np.argwhere(fmask)
    r, c = np.nonzero(a_mat)
    hier = Hierarchy(Sparse(r, c, a_mat[r, c], a_mat.shape[0]), where[:, :3] - PAD,
                     where[:, 3], nu=2, coarsest=coarsest, smoother="patches-gs",
                     surface_neumann=True)
    mg = FaceMultigrid(grid, nu=2, coarsest=coarsest)
    mg.setup(solver, fop)
    assert len(mg.levels) == len(hier.levels) >= 2
    b = rng.standard_normal(a_mat.shape[0])
    want = hier.vcycle(b)
    full = np.zeros(fmask.shape)
    full[fmask] = b
    solver.tv.from_numpy(full)
    mg.vcycle(solver.tv, solver.tv2)
    got = solver.tv2.to_numpy()
    assert np.abs(got[fmask] - want).max() <= 1e-9 * np.abs(want).max()
    # V-cycles as an iteration: the error shrinks by at least half a cycle here
    x = np.zeros_like(b)
    x_star = np.linalg.solve(a_mat, b)
    e0 = np.sqrt((x_star) @ a_mat @ x_star)
    for _ in range(3):
        full[fmask] = b - a_mat @ x
        solver.tv.from_numpy(full)
        mg.vcycle(solver.tv, solver.tv2)
        x = x + solver.tv2.to_numpy()[fmask]
    e3 = np.sqrt((x - x_star) @ a_mat @ (x - x_star))
    assert e3 < 0.5 ** 3 * e0


def test_bad_multigrid_options_are_clear_errors(state):
    grid = state[0]
    with pytest.raises(ValueError, match="nu"):
        FaceMultigrid(grid, nu=0)
    with pytest.raises(ValueError, match="coarsest"):
        FaceMultigrid(grid, coarsest=0.5)
    with pytest.raises(ValueError, match="coarse_nu"):
        FaceMultigrid(grid, coarse_nu=0)


def test_vcycle_with_one_coarse_sweep_still_contracts(state):
    """One sweep each way on the coarse levels (coarse_nu=1, the cheaper cycle): still a
    contraction of at least one half per cycle."""
    grid, solver, fop, rng = state
    if any(grid.walls.periodic(d) for d in range(3)):
        return
    a_mat, _ = _dense(grid, solver, fop)
    fmask = grid.w_face.to_numpy() > 0
    mg = FaceMultigrid(grid, coarsest=40, coarse_nu=1)
    mg.setup(solver, fop)
    assert len(mg.levels) >= 3
    b = rng.standard_normal(a_mat.shape[0])
    x, full = np.zeros_like(b), np.zeros(fmask.shape)
    x_star = np.linalg.solve(a_mat, b)
    for _ in range(3):
        full[fmask] = b - a_mat @ x
        solver.tv.from_numpy(full)
        mg.vcycle(solver.tv, solver.tv2)
        x = x + solver.tv2.to_numpy()[fmask]
    e = x - x_star
    assert np.sqrt(e @ a_mat @ e) < 0.5 ** 3 * np.sqrt(x_star @ a_mat @ x_star)
    # and it is another cycle than the default's
    full[fmask] = b
    solver.tv.from_numpy(full)
    mg.vcycle(solver.tv, solver.tv2)
    one = solver.tv2.to_numpy()[fmask]
    two = FaceMultigrid(grid, coarsest=40)
    two.setup(solver, fop)
    two.vcycle(solver.tv, solver.tv2)
    assert np.abs(one - solver.tv2.to_numpy()[fmask]).max() > 1e-6 * np.abs(one).max()
