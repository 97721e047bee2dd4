"""The saddle preconditioner (taichi_vp/saddle.py): flexible GMRES on stresses and face
velocities, preconditioned by the block factorization with the face multigrid.

What must hold: the saddle product's Schur complement is the Newton matrix; the block
factorization solves its velocity row exactly when the V-cycle is exact; the GMRES
direction meets the residual the Newton driver asks and is CG's direction; a whole solve
reaches the same stresses as Jacobi CG in fewer Krylov iterations; Ct's pressure
curvature follows the viscous number, and at a low one that saves iterations; bad input is
refused. With the stress patches (``ct="patches"``): their Ct^-1 is the additive Schwarz
sum of the probed curvature's patches, their later V-cycles solve their own face operator,
and a direction with them meets the same residual."""

import os
import sys

import numpy as np
import pytest
import taichi as ti

import taichi_vp as vp
from taichi_vp import face_operator as fo
from taichi_vp import saddle as sd
from taichi_vp.saddle import Saddle
from taichi_vp.stress_solve import SolverOptions

from taichi_vp import precond as pc
from taichi_vp import operators as ops
from taichi_vp import stress_patches as sp

from helpers import random_faces

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
import probe_woodbury_slump as probe  # noqa: E402

DT = 0.05
RHO = 1000.0


def _block_grid(rng):
    """Free-slip walls around a block with a ragged top (as in test_face_operator)."""
    grid = vp.MacGrid((8, 7, 9), 0.1, vp.Walls.make("free_slip"))
    x = grid.cell_centres()
    top = 0.45 + 0.25 * rng.uniform(size=grid.n[:2])[..., None]
    phi = np.maximum.reduce([x[..., 0] - 0.63, x[..., 1] - 0.55, x[..., 2] - top])
    grid.set_phi(phi)
    return grid


@pytest.fixture(scope="module")
def state():
    """A Bingham block (viscous number 30, as in the slump) one loose Newton step into its
    collapse under gravity, so the Newton coefficients are a real flow's, and the saddle
    preconditioner set up there; its V-cycle is the coarsest level's exact solve
    (coarsest above the faces)."""
    grid, solver = _slump_solver("jacobi", tol=1e-2)
    info = _gravity_step(grid, solver)
    assert info.converged and info.newton_iterations >= 1
    sdt = DT / RHO
    exact = Saddle(grid, coarsest=100000, cg_first=0)
    exact.prepare(solver, sdt)
    exact.setup(solver)
    exact.build(solver)
    return grid, solver, exact, sdt, np.random.default_rng(11)


def _stress_in(solver, x):
    a = solver.cg.p
    a.from_numpy(x)
    return a


def _divergence(grid, solver, s):
    """B^T s on the faces, by the solver's kernel (ghosts folded), as numpy."""
    solver._divergence(_stress_in(solver, s), solver.tv)
    return solver.tv.to_numpy() * (grid.w_face.to_numpy() > 0)


def _unknown_stress(grid, rng):
    ws = grid.w_stress.to_numpy()
    return rng.standard_normal(ws.shape) * (ws > 0), ws > 0


def test_saddle_product_has_the_newton_matrix_as_schur_complement(state):
    """K [s; D B^T s] = [H s; 0]: the saddle rows are the Newton matrix's."""
    grid, solver, pre, sdt, rng = state
    s, smask = _unknown_stress(grid, rng)
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    u = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0) * _divergence(grid, solver, s)
    pre.z_s.from_numpy(s)
    pre.z_u.from_numpy(u)
    sd._k_product(solver.act, solver.n_act, pre.z_s, pre.z_u, solver.sigma, solver.coef,
                  grid.w_stress, grid.w_face, solver.diag_b, pre.b_u, pre.k_s, pre.k_u,
                  grid.walls_vec, 1.0 / grid.h, sdt, solver.options.proximal, True)
    top, bottom = pre.k_s.to_numpy(), pre.k_u.to_numpy()
    out = solver.cg.hp
    solver.hessian_product(_stress_in(solver, s), out, sdt)
    hs = out.to_numpy()
    assert np.abs(hs).max() > 0
    assert np.abs((top - hs) * smask).max() <= 1e-10 * np.abs(hs).max()
    assert np.abs(bottom * fmask).max() <= 1e-10 * np.abs(_divergence(grid, solver, s)).max()
    # and with another velocity the top row changes by B (u' - u): not H any more
    pre.z_u.from_numpy(u + rng.standard_normal(u.shape) * fmask * np.abs(u).max())
    sd._k_product(solver.act, solver.n_act, pre.z_s, pre.z_u, solver.sigma, solver.coef,
                  grid.w_stress, grid.w_face, solver.diag_b, pre.b_u, pre.k_s, pre.k_u,
                  grid.walls_vec, 1.0 / grid.h, sdt, solver.options.proximal, True)
    assert np.abs((pre.k_s.to_numpy() - hs) * smask).max() > 1e-3 * np.abs(hs).max()


def test_block_factorization_solves_the_velocity_row(state):
    """With an exact velocity solve, z = P^-1 r meets P's second row,
    ``B^T z_s - (M/dt) z_u = r_u``, and its first row where Ct is inverted
    (``z_s = Ct^-1 (r_s - B z_u)``, so ``B^T z_s`` is that of the row)."""
    grid, solver, pre, sdt, rng = state
    assert len(pre.mg.levels) == 1          # the exact solve: the coarsest level only
    s, smask = _unknown_stress(grid, rng)
    coef = solver.coef.to_numpy()
    bare = smask[..., 0] & (coef[..., 3] <= 0.0)
    s[bare, :3] = 0.0                      # (Jacobi there: not P's rows)
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    r_u = rng.standard_normal(wf.shape) * fmask
    n = solver.n_act
    at = tuple(solver.act.to_numpy()[:n].T)
    v = np.concatenate([s[at], r_u[at]], axis=1)
    z, kz = pre.precondition_and_multiply(solver, sdt, v.ravel())
    z = z.reshape(n, 9)
    z_s, z_u = np.zeros(s.shape), np.zeros(r_u.shape)
    z_s[at], z_u[at] = z[:, :6], z[:, 6:]
    # the fused kernel's K z is the saddle product of z
    pre.z_s.from_numpy(z_s)
    pre.z_u.from_numpy(z_u)
    sd._k_product(solver.act, n, pre.z_s, pre.z_u, solver.sigma, solver.coef, grid.w_stress,
                  grid.w_face, solver.diag_b, pre.b_u, pre.k_s, pre.k_u, grid.walls_vec,
                  1.0 / grid.h, sdt, solver.options.proximal, True)
    want = np.concatenate([pre.k_s.to_numpy()[at], pre.k_u.to_numpy()[at]], axis=1)
    assert np.abs(kz.reshape(n, 9) - want).max() <= 1e-12 * np.abs(want).max()
    row2 = _divergence(grid, solver, z_s) - wf / sdt * z_u * fmask
    assert np.abs(z_u * fmask).max() > 0
    scale = max(np.abs(r_u).max(), np.abs(_divergence(grid, solver, z_s)).max())
    assert np.abs((row2 - r_u) * fmask).max() <= 1e-8 * scale


def _direction(solver, sdt, atol, name, **kw):
    """The Newton direction at the solver's state by preconditioner ``name`` (the saddle
    one without CG first, options kw)."""
    solver.precond = pc.make(name, solver) if name == "jacobi" else \
        Saddle(solver.grid, cg_first=0, **kw)
    solver.precond.prepare(solver, sdt)
    solver.dirn.fill(0)
    its, ok = solver._newton_direction(sdt, 1.0 / solver.grid.h, atol, 5000)
    return its, ok, solver.dirn.to_numpy()


@pytest.mark.parametrize("ct", ["block", "patches"])
def test_gmres_direction_meets_the_newton_residual_and_is_cgs(state, ct):
    grid, solver, _, sdt, _ = state
    grad = solver.grad.to_numpy()
    smask = grid.w_stress.to_numpy() > 0
    gnorm = float(np.linalg.norm(grad[smask]))
    its_j, ok_j, d_j = _direction(solver, sdt, 1e-10 * gnorm, "jacobi")
    its_s, ok_s, d_s = _direction(solver, sdt, 1e-10 * gnorm, "saddle", ct=ct)
    assert ok_j and ok_s
    if ct == "patches":          # a yielded fluid: they couple, three V-cycles
        pre = solver.precond
        assert pre.cycles_now == 3 and 0 < pre.patches.coupled <= pre.patches.patches
    out = solver.cg.hp
    solver.hessian_product(_stress_in(solver, d_s), out, sdt)
    assert np.linalg.norm((out.to_numpy() + grad)[smask]) <= 1e-10 * gnorm
    assert np.abs(d_s - d_j).max() <= 1e-6 * np.abs(d_j).max()
    assert its_s < its_j / 10, (its_s, its_j)
    # a loose tolerance stops early, and the residual then is what was asked
    its_l, ok_l, d_l = _direction(solver, sdt, 0.3 * gnorm, "saddle", ct=ct)
    assert ok_l and its_l < its_s
    solver.hessian_product(_stress_in(solver, d_l), out, sdt)
    assert np.linalg.norm((out.to_numpy() + grad)[smask]) <= 0.3 * gnorm
    solver.precond = pc.make("jacobi", solver)


def _curvature(grid, solver, sdt):
    """C = H - B D B^T (the potential's curvature, no proximal term) as a function on
    stress arrays, by the solver's kernels."""
    smask = grid.w_stress.to_numpy() > 0
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    d = np.where(fmask, sdt / np.where(fmask, wf, 1.0), 0.0)

    def C(x):
        solver.hessian_product(_stress_in(solver, x), solver.cg.hp, sdt, eps=0.0)
        hx = solver.cg.hp.to_numpy() * smask
        solver.tv2.from_numpy(d * _divergence(grid, solver, x))
        return hx - _strain(grid, solver, solver.tv2) * smask
    return C


def _strain(grid, solver, faces):
    """B u for a face array (its ghosts filled first), as numpy."""
    ops.fill_face_ghosts(faces, grid.walls_vec)
    ops.strain_plus_potential(faces, solver.sigma, solver.sigma, solver.coef, grid.w_stress,
                              solver.diag_b, solver.cg.z, 1.0 / grid.h, 0.0, ops.MODE_STRAIN)
    return solver.cg.z.to_numpy()


def _cover(grid):
    """An i32 stress array (which unknowns a patch holds)."""
    return ti.Vector.ndarray(6, ti.i32, grid.storage)


def test_stress_patches_are_the_additive_schwarz_of_the_probed_curvature(state):
    """The patches' Ct^-1 is ``sum_c R_c^T D M_c^-1 D R_c`` with M_c C's entries on each
    patch as probing the solver's own product finds them (plus the pressure curvature),
    and it holds the coupling the block Ct leaves out: the two differ."""
    grid, solver, pre, sdt, rng = state
    ws = grid.w_stress.to_numpy()
    smask = ws > 0
    coef = solver.coef.to_numpy()
    assert np.abs(coef[..., 1]).max() > 0          # a yielded fluid: c1 couples a patch
    cell = smask[..., 0] & (coef[..., 3] > 0.0)
    k = pre.face.k_used
    ref = probe.ct_schwarz(_curvature(grid, solver, sdt), smask, cell, k * coef[..., 3],
                           weighted="count")
    patches = sp.StressPatches(grid)
    patches.setup(solver, pre.face.slot, k)
    assert patches.patches == int(cell.sum()) > 0
    x, _ = _unknown_stress(grid, rng)
    out, cov = solver.cg.hp, _cover(grid)
    xa = solver.cg.r
    xa.from_numpy(x)
    out.fill(0)
    patches.apply(solver, pre.face.slot, xa, out, cov)
    got, want = out.to_numpy() * smask, ref(x)
    assert np.abs(want).max() > 0
    assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max()
    # every unknown of a patch cell is held, and an edge where the sum has a value
    held = cov.to_numpy().astype(bool)
    assert held[cell][:, :3].all() and not held[smask[..., 0] & ~cell][:, :3].any()
    assert held[..., 3:].any() and not (np.abs(want) > 0)[~held].any()
    # against the block Ct: the same normal blocks' scale, but not the same inverse
    solver.cg.z.fill(0)
    pre.face.apply_ct_inverse(solver, xa, solver.cg.z)
    block = solver.cg.z.to_numpy() * smask
    assert 1e-3 * np.abs(want).max() < np.abs(block - want).max() < np.abs(want).max()


def test_patches_factorization_solves_the_velocity_row(state):
    """With the patches and a converged velocity solve (exact V-cycles, forty of them, the
    later ones on the residual of the patches' own face operator), z = P^-1 r meets P's
    second row ``B^T z_s - (M/dt) z_u = r_u`` with P built on the patches' Ct^-1: so both
    halves and the later cycles' residual use that Ct^-1 (the block one in any of them
    would break the row)."""
    grid, solver, _, sdt, rng = state
    pre = Saddle(grid, coarsest=100000, cg_first=0, ct="patches", cycles=40)
    pre.prepare(solver, sdt)
    pre.build(solver)
    assert len(pre.mg.levels) == 1 and pre.cycles_now == 40
    s, smask = _unknown_stress(grid, rng)
    cov = _cover(grid)                    # (where no patch holds a stress: Jacobi, not P)
    solver.cg.r.from_numpy(s)
    solver.cg.hp.fill(0)
    pre.patches.apply(solver, pre.face.slot, solver.cg.r, solver.cg.hp, cov)
    s = s * cov.to_numpy().astype(bool)
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    r_u = rng.standard_normal(wf.shape) * fmask
    n = solver.n_act
    at = tuple(solver.act.to_numpy()[:n].T)
    z, _ = pre.precondition_and_multiply(solver, sdt,
                                         np.concatenate([s[at], r_u[at]], axis=1).ravel())
    z = z.reshape(n, 9)
    z_s, z_u = np.zeros(s.shape), np.zeros(r_u.shape)
    z_s[at], z_u[at] = z[:, :6], z[:, 6:]
    bt = _divergence(grid, solver, z_s)
    assert np.abs(z_u * fmask).max() > 0
    scale = max(np.abs(r_u).max(), np.abs(bt).max())
    assert np.abs((bt - wf / sdt * z_u * fmask - r_u) * fmask).max() <= 1e-8 * scale


def test_stress_patches_are_the_block_ct_without_coupling():
    """A Newtonian fluid's C has no normal-shear coupling (c1 = 0): there the patches'
    Ct^-1, with each edge weighted by the patches that hold it, is the block Ct^-1, and a
    velocity solve gets one V-cycle."""
    grid = _block_grid(np.random.default_rng(5))
    solver = vp.StressSolver(grid, vp.newtonian(200.0), RHO, SolverOptions(tol=1e-2))
    assert _gravity_step(grid, solver).converged
    sdt = DT / RHO
    pre = Saddle(grid, cg_first=0, ct="patches")
    pre.prepare(solver, sdt)
    pre.build(solver)
    assert np.abs(solver.coef.to_numpy()[..., 1]).max() == 0.0
    # no coupling: no defect to correct, one V-cycle a velocity solve
    assert pre.patches.patches > 0 and pre.patches.coupled == 0 and pre.cycles_now == 1
    assert Saddle(grid, ct="patches", cycles=2).cycles == 2       # (unless asked)
    smask = grid.w_stress.to_numpy() > 0
    x = np.random.default_rng(4).standard_normal(smask.shape) * smask
    solver.cg.r.from_numpy(x)
    cov = _cover(grid)
    solver.cg.hp.fill(0)
    pre.patches.apply(solver, pre.face.slot, solver.cg.r, solver.cg.hp, cov)
    solver.cg.z.fill(0)
    pre.face.apply_ct_inverse(solver, solver.cg.r, solver.cg.z)
    held = cov.to_numpy().astype(bool) & smask
    got, block = solver.cg.hp.to_numpy(), solver.cg.z.to_numpy()
    assert held[..., :3].any() and held[..., 3:].any()
    assert np.abs(block[held]).max() > 0
    assert np.abs((got - block)[held]).max() <= 1e-12 * np.abs(block[held]).max()


def test_patch_cycles_solve_the_patches_face_operator(state):
    """With the patches, each later V-cycle works on the residual of
    ``A = M/dt + B^T Ct^-1 B`` with their Ct^-1 (the fused kernel is that product), and
    the cycles shrink it."""
    grid, solver, _, sdt, rng = state
    wf = grid.w_face.to_numpy()
    fmask = wf > 0
    smask = grid.w_stress.to_numpy() > 0
    b = rng.standard_normal(wf.shape) * fmask
    res = []
    for cycles in (1, 2, 3):
        pre = Saddle(grid, coarsest=40, cg_first=0, ct="patches", cycles=cycles)
        pre.prepare(solver, sdt)
        pre.build(solver)
        assert len(pre.mg.levels) >= 2
        pre.b_u.from_numpy(b)
        pre.z_u.fill(0)
        pre._velocity_solve(solver, True)
        z = pre.z_u.to_numpy() * fmask
        # the residual by numpy around the kernels: b - (M/dt z + B^T Ct^-1 B z)
        faces = solver.tv2
        faces.from_numpy(z)
        bz = _strain(grid, solver, faces) * smask
        solver.cg.r.from_numpy(bz)
        solver.cg.hp.fill(0)
        pre.patches.apply(solver, pre.face.slot, solver.cg.r, solver.cg.hp, _cover(grid))
        r = (b - (wf / sdt * z + _divergence(grid, solver, solver.cg.hp.to_numpy() * smask))) \
            * fmask
        res.append(float(np.linalg.norm(r)))
        if cycles == 3:
            sp.patch_face_residual(solver.act, int(solver.n_act), pre.face.slot, pre.z_u,
                                   pre.b_u, grid.w_stress, grid.w_face, *pre.patches.args(),
                                   pre.t_s, pre.z_s, pre.e_r, grid.walls_vec, 1.0 / grid.h,
                                   1.0 / sdt, True)
            fused = pre.e_r.to_numpy() * fmask
            assert np.abs(fused - r).max() <= 1e-10 * np.abs(b).max()
    assert res[2] < res[1] < res[0], res
    assert res[2] < 0.5 * res[0], res


def test_more_v_cycles_fewer_gmres_iterations(state):
    """Each V-cycle of a velocity solve shrinks its error: with three a direction to 1e-8
    needs fewer GMRES iterations than with one, and the same direction."""
    grid, solver, _, sdt, _ = state
    grad = solver.grad.to_numpy()
    smask = grid.w_stress.to_numpy() > 0
    gnorm = float(np.linalg.norm(grad[smask]))
    runs = []
    for cycles in (1, 3):
        solver.precond = Saddle(grid, coarsest=40, cycles=cycles, cg_first=0)
        solver.precond.prepare(solver, sdt)
        solver.dirn.fill(0)
        its, ok = solver._newton_direction(sdt, 1.0 / grid.h, 1e-8 * gnorm, 5000)
        assert ok
        assert len(solver.precond.mg.levels) >= 2       # a real V-cycle, not the exact solve
        runs.append((its, solver.dirn.to_numpy()))
    assert runs[1][0] < runs[0][0], (runs[0][0], runs[1][0])
    assert np.abs(runs[1][1] - runs[0][1]).max() <= 1e-5 * np.abs(runs[0][1]).max()
    solver.precond = pc.make("jacobi", solver)


def _slump_solver(preconditioner, **kw):
    """A Bingham block collapsing under gravity on a free-slip floor, one stress solve."""
    rng = np.random.default_rng(5)
    grid = _block_grid(rng)
    kw.setdefault("tol", 1e-7)
    solver = vp.StressSolver(grid, vp.bingham(6000.0, 30.0), RHO,
                             SolverOptions(preconditioner=preconditioner, **kw))
    return grid, solver


def _gravity_step(grid, solver):
    u, v, w = random_faces(grid, np.random.default_rng(2), scale=0.0)
    solver.set_ustar(u, v, w - 9.81 * DT)
    return solver.solve(DT)


def test_whole_solve_equals_jacobi_in_fewer_krylov_iterations():
    grid, sj = _slump_solver("jacobi")
    info_j = _gravity_step(grid, sj)
    _, ss = _slump_solver("saddle")
    assert isinstance(ss.precond, Saddle) and ss.precond.cg_first == 100   # (the default)
    ss.precond = Saddle(grid, cg_first=0)
    info_s = _gravity_step(grid, ss)
    assert info_j.converged and info_s.converged
    a, b = sj.sigma.to_numpy(), ss.sigma.to_numpy()
    assert np.abs(a).max() > 1.0                      # a real stress (Pa)
    assert np.abs(a - b).max() <= 1e-4 * np.abs(a).max()
    assert info_s.cg_iterations < info_j.cg_iterations / 3, (info_s, info_j)
    assert ss.precond.setups == info_s.newton_iterations
    # the stress patches: the same stresses
    _, sp_ = _slump_solver("saddle")
    sp_.precond = Saddle(grid, cg_first=0, ct="patches")
    info_p = _gravity_step(grid, sp_)
    assert info_p.converged
    assert np.abs(a - sp_.sigma.to_numpy()).max() <= 1e-4 * np.abs(a).max()
    assert info_p.cg_iterations < info_j.cg_iterations / 3, (info_p, info_j)


def test_cg_first_is_jacobi_when_cg_suffices_and_gmres_finishes_when_not():
    grid, sj = _slump_solver("jacobi")
    info_j = _gravity_step(grid, sj)
    a = sj.sigma.to_numpy()
    # CG's budget above what every direction needs: Jacobi's solve, no hierarchy built
    _, big = _slump_solver("saddle")
    big.precond = Saddle(grid, cg_first=5000)
    info_b = _gravity_step(grid, big)
    assert big.precond.setups == 0
    assert (info_b.newton_iterations, info_b.cg_iterations) == \
        (info_j.newton_iterations, info_j.cg_iterations)
    assert np.array_equal(big.sigma.to_numpy(), a)
    # a budget too small for the hard directions: GMRES goes on from CG's residual
    _, small = _slump_solver("saddle")
    small.precond = Saddle(grid, cg_first=10)
    info_s = _gravity_step(grid, small)
    assert info_s.converged
    assert 1 <= small.precond.setups <= info_s.newton_iterations
    assert small.precond.gmres_iterations > 0
    assert np.abs(a - small.sigma.to_numpy()).max() <= 1e-4 * np.abs(a).max()
    assert info_s.cg_iterations < info_j.cg_iterations / 2, (info_s, info_j)


def test_pressure_curvature_follows_the_viscous_number():
    """k = "auto" (the default) is 0.1 from the viscous number 10 up (the slump's 30-160)
    and falls in proportion below. On a Newtonian block at V = 1, where the lowest mode of
    the preconditioned Newton matrix is a pressure, it gives the same direction as
    k = 0.1 in fewer GMRES iterations (velocity solved exactly: the preconditioner's own
    effect)."""
    assert fo.auto_k(30.0) == fo.auto_k(10.0) == 0.1
    assert fo.auto_k(1.0) == pytest.approx(0.01) and fo.auto_k(1e-9) == fo.K_MIN
    assert fo.auto_k(5.0) == pytest.approx(0.5 * fo.auto_k(10.0))
    for bad in (float("nan"), 0.0, -5.0, float("inf")):
        with pytest.raises(ValueError, match="viscous number"):
            fo.auto_k(bad)
    grid = _block_grid(np.random.default_rng(5))
    solver = vp.StressSolver(grid, vp.newtonian(200.0), RHO, SolverOptions(tol=1e-2))
    assert _gravity_step(grid, solver).converged
    sdt = DT / RHO
    assert 200.0 * sdt / grid.h ** 2 == pytest.approx(1.0)
    grad = solver.grad.to_numpy()
    gnorm = float(np.linalg.norm(grad[grid.w_stress.to_numpy() > 0]))
    runs = {}
    for k in ("auto", 0.1):      # ("auto": the default, so not passed)
        kw = {} if k == "auto" else dict(k=k)
        solver.precond = Saddle(grid, coarsest=100000, cg_first=0, **kw)
        solver.precond.prepare(solver, sdt)
        solver.dirn.fill(0)
        its, ok = solver._newton_direction(sdt, 1.0 / grid.h, 1e-8 * gnorm, 5000)
        assert ok
        runs[k] = (its, solver.dirn.to_numpy(), solver.precond.face.k_used)
    assert runs["auto"][2] == pytest.approx(0.01) and runs[0.1][2] == 0.1
    assert runs["auto"][0] < 0.8 * runs[0.1][0], (runs["auto"][0], runs[0.1][0])
    d = runs[0.1][1]
    assert np.abs(runs["auto"][1] - d).max() <= 1e-5 * np.abs(d).max()
    solver.precond = pc.make("jacobi", solver)


def test_bad_input_is_a_clear_error():
    grid = vp.MacGrid((5, 4, 6), 0.1, vp.Walls.make("free_slip", x="periodic"))
    with pytest.raises(ValueError, match="periodic"):
        vp.StressSolver(grid, vp.bingham(6000.0, 30.0), RHO,
                        SolverOptions(preconditioner="saddle"))
    walls = vp.MacGrid((5, 4, 6), 0.1, vp.Walls.make("free_slip"))
    for bad in (dict(restart=0), dict(cg_first=-1), dict(restart=2.5), dict(cycles=0),
                dict(k="automatic"), dict(k=-0.1), dict(k=True), dict(k=float("nan")),
                dict(k=float("inf")), dict(k=None), dict(ct="schwarz"), dict(ct=None),
                dict(ct="patches", radial=0.5)):
        with pytest.raises(ValueError):
            Saddle(walls, **bad)
    with pytest.raises(ValueError, match="preconditioner"):
        SolverOptions(preconditioner="sadle")
    grid, solver = _slump_solver("jacobi", tol=1e-2)
    assert _gravity_step(grid, solver).converged
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="pressure curvature"):
            sp.StressPatches(grid).setup(solver, solver.act, bad)
