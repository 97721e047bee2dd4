"""The Krylov methods of tools/probe_woodbury_slump.py on a model saddle system.

The probe's finding, on a matrix small enough to hold: with an inexact velocity solve, CG on
the Schur complement ``H = C + B (M/dt)^-1 B^T`` with the Woodbury preconditioner multiplies
the velocity solve's error (here by about 4e5, the largest eigenvalue of
``C^-1 B (M/dt)^-1 B^T``), while flexible GMRES on the saddle system with the same block
factorization, the velocity kept, sees only the velocity solve's own error."""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools"))
import probe_woodbury_slump as probe  # noqa: E402

NS, NU = 120, 60


def _model(contraction):
    """C, B, the face mass, H, and an inexact velocity solve whose error in the energy norm
    of A = M/dt + B^T C^-1 B is ``contraction`` (a symmetric perturbation of A^-1)."""
    rng = np.random.default_rng(0)
    C = np.diag(rng.uniform(0.5, 2.0, NS))
    B = rng.standard_normal((NS, NU))
    mass = np.full(NU, 1e-3)                      # a small face mass: M/dt << B^T C^-1 B
    H = C + B @ np.diag(1.0 / mass) @ B.T
    A = np.diag(mass) + B.T @ np.linalg.inv(C) @ B
    Li = np.linalg.inv(np.linalg.cholesky(A))
    X = rng.standard_normal((NU, NU))
    X = 0.5 * (X + X.T)
    X *= contraction / np.abs(np.linalg.eigvalsh(X)).max()
    A_inv = Li.T @ (np.eye(NU) - X) @ Li
    return C, B, mass, H, A_inv, rng.standard_normal(NS)


def _woodbury_cg(C, B, H, A_inv, r, rtol):
    Ci = np.linalg.inv(C)

    def wood(q):
        return Ci @ q - Ci @ B @ (A_inv @ (B.T @ (Ci @ q)))

    _, its, state = probe.cg(lambda x: H @ x, r, wood, rtol, 2000)
    return its, state


def _saddle_gmres(C, B, mass, H, A_inv, r, rtol, weight=None):
    Ci = np.linalg.inv(C)
    K = np.block([[C, B], [B.T, -np.diag(mass)]])

    def ldu(y):
        s, u = y[:NS], y[NS:]
        zu = A_inv @ (B.T @ (Ci @ s) - u)
        return np.concatenate([Ci @ (s - B @ zu), zu])

    def done(x):
        return np.linalg.norm(r - H @ x[:NS]) <= rtol * np.linalg.norm(r)

    b = np.concatenate([r, np.zeros(NU)])
    x, its, state = probe.fgmres(lambda y: K @ y, b, ldu, 200, done, weight)
    return x, its, state


def test_saddle_gmres_is_not_hurt_by_the_inexact_velocity_solve():
    C, B, mass, H, A_inv, r = _model(0.15)
    cg_its, cg_state = _woodbury_cg(C, B, H, A_inv, r, 1e-8)
    x, gm_its, gm_state = _saddle_gmres(C, B, mass, H, A_inv, r, 1e-8)
    assert gm_state == "converged" and gm_its <= 20
    # the saddle system's iterate is the Newton direction: H s = r, u = (M/dt)^-1 B^T s
    s = np.linalg.solve(H, r)
    assert np.allclose(x[:NS], s, rtol=1e-6, atol=1e-8 * np.abs(s).max())
    assert np.allclose(x[NS:], (B.T @ x[:NS]) / mass, rtol=1e-5)
    assert cg_its >= 5 * gm_its, (cg_its, cg_state, gm_its)


def test_exact_velocity_solve_makes_both_exact():
    C, B, mass, H, A_inv, r = _model(0.0)
    assert _woodbury_cg(C, B, H, A_inv, r, 1e-8)[0] <= 2       # P = H here
    assert _saddle_gmres(C, B, mass, H, A_inv, r, 1e-8)[1] <= 2


def test_weighted_gmres_and_minres_solve_the_saddle_system():
    C, B, mass, H, A_inv, r = _model(0.15)
    s = np.linalg.solve(H, r)
    weight = np.concatenate([1.0 / np.diag(H), 1.0 / np.diag(np.linalg.inv(A_inv))])
    x, its, state = _saddle_gmres(C, B, mass, H, A_inv, r, 1e-8, weight)
    assert state == "converged" and np.allclose(x[:NS], s, rtol=1e-6, atol=1e-8 * abs(s).max())
    # MINRES with the block-diagonal preconditioner diag(C^-1, A~^-1) (symmetric positive)
    K = np.block([[C, B], [B.T, -np.diag(mass)]])
    Ci = np.linalg.inv(C)

    def minv(y):
        return np.concatenate([Ci @ y[:NS], A_inv @ y[NS:]])

    b = np.concatenate([r, np.zeros(NU)])
    x, its, state = probe.minres(lambda y: K @ y, b, minv, 500,
                                 lambda z: np.linalg.norm(r - H @ z[:NS])
                                 <= 1e-8 * np.linalg.norm(r))
    assert state == "converged"
    assert np.allclose(x[:NS], s, rtol=1e-6, atol=1e-8 * np.abs(s).max())
