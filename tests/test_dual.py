"""The dual functional's derivatives: the gradient matches central differences of Phi and
the Hessian-vector product matches differences of the gradient (random stress, random
fractions, every fluid model)."""

import numpy as np
import pytest

import taichi_vp as vp

from helpers import random_state, random_stress, random_faces

MODELS = {
    "newtonian": vp.newtonian(2.0),
    "bingham": vp.bingham(2.0, 3.0),
    "dilatant": vp.power_law(2.0, 1.5, delta=0.05),
    "pseudoplastic": vp.power_law(2.0, 0.6, delta=0.05),
    "herschel_bulkley": vp.herschel_bulkley(2.0, 3.0, 0.7, delta=0.05),
}


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(7)
    grid = vp.MacGrid((4, 5, 4), 0.1, vp.Walls.make("free_slip", x="periodic",
                                                      z_minus="no_slip"))
    random_state(grid, rng)
    solver = vp.StressSolver(grid, MODELS["newtonian"], 1000.0)
    solver.set_ustar(*random_faces(grid, rng))
    return grid, solver, rng


@pytest.mark.parametrize("model", sorted(MODELS))
def test_gradient_matches_finite_differences(setup, model):
    grid, solver, rng = setup
    solver.set_rheology(MODELS[model])
    dt = 0.05
    s0 = random_stress(grid, rng, scale=4.0)
    d = random_stress(grid, rng)
    solver.sigma.from_numpy(s0)
    g = solver.gradient(dt)
    eps = 1e-5
    solver.sigma.from_numpy(s0 + eps * d)
    fp = solver.dual_value(dt)
    solver.sigma.from_numpy(s0 - eps * d)
    fm = solver.dual_value(dt)
    fd = (fp - fm) / (2 * eps)
    an = float((g * d).sum())
    assert abs(fd - an) <= 1e-6 * max(abs(an), 1.0), (fd, an)


def hessian_and_differences(solver, dt, s0, d, eps):
    """(Hess Phi d at s0, central differences of grad Phi along d with step eps)."""
    solver.sigma.from_numpy(s0)
    hd = solver.hessian_apply(dt, d)
    solver.sigma.from_numpy(s0 + eps * d)
    gp = solver.gradient(dt)
    solver.sigma.from_numpy(s0 - eps * d)
    gm = solver.gradient(dt)
    return hd, (gp - gm) / (2 * eps)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_hessian_matches_gradient_differences(setup, model):
    grid, solver, rng = setup
    solver.set_rheology(MODELS[model])
    dt = 0.05
    s0 = random_stress(grid, rng, scale=4.0)
    d = random_stress(grid, rng)
    hd, fd = hessian_and_differences(solver, dt, s0, d, 1e-6)
    err = np.abs(fd - hd).max()
    assert err <= 1e-5 * np.abs(hd).max(), err
    # and the Hessian is symmetric: e . H d == d . H e
    e = random_stress(grid, rng)
    solver.sigma.from_numpy(s0)
    he = solver.hessian_apply(dt, e)
    assert abs((e * hd).sum() - (d * he).sum()) <= 1e-10 * np.abs(e * hd).sum()


def test_hessian_check_after_a_solve_with_rigid_curvature():
    """hessian_apply is the exact Hessian even right after a solve whose Newton matrix gave
    rigid Bingham cells extra curvature (rigid_curvature): no coefficient of that solve is
    left behind. A stale floor of 1/mubar in the rigid cells would be off by far more than
    the tolerance."""
    rng = np.random.default_rng(11)
    grid = vp.MacGrid((5, 5, 5), 0.1, vp.Walls.make("free_slip", z_minus="no_slip"))
    random_state(grid, rng, fill=0.5)
    model = vp.bingham(2.0, 30.0)
    solver = vp.StressSolver(grid, model, 1000.0,
                             vp.SolverOptions(tol=1e-6, rigid_curvature=1.0,
                                              on_failure="ignore"))
    solver.set_ustar(*random_faces(grid, rng, scale=0.01))
    dt = 0.05
    solver.solve(dt)
    s0 = solver.sigma.to_numpy()
    _, q = solver.cell_invariants()
    wc = grid.cell_fractions()
    rigid = (wc > 0) & (q < model.shear_yield_stress * (1 - 1e-3))
    assert rigid.sum() >= 5, "the check needs rigid cells"
    hd, fd = hessian_and_differences(solver, dt, s0, random_stress(grid, rng), 1e-7)
    assert np.abs(fd - hd).max() <= 1e-5 * np.abs(hd).max()
