"""What the benchmark and probe tools share."""

import os


def publish(text: str, path: str = "") -> None:
    """Print text, and if path is given write it there through a temporary file, so that an
    interrupted run never leaves half a table."""
    print(text)
    if path:
        with open(path + ".part", "w") as f:
            f.write(text)
        os.replace(path + ".part", path)


class _Captured(Exception):
    """Raised by the wrapped solve of the step that reaches the probe's time."""


def bingham_slump_at(res: int, t: float):
    """The paper's Bingham slump at ``res`` cells stepped to time t (CPU, f64), held in the
    middle of the step that reaches t: right after its stress solve, before the particles
    move and the surface, the fractions and the weights are rebuilt for the next step. So
    the stress solver holds the Newton matrix of that solve's last step as it had it (its
    weights, stresses and coefficients; a preconditioner's setup is from the direction
    before the last line search, so call ``precond.setup`` before using it).

    Returns (sim, dt): the Simulation (its time still that of the step's start) and the
    step's dt (s)."""
    import taichi_vp as vp
    from taichi_vp.scenes import slump_test

    vp.init("cpu", "f64")
    sim = vp.Simulation(slump_test.build("bingham", res, t, t))
    while True:
        solver = sim.win.solver        # (a step may move the window: a new solver)

        def solve(dt, _solve=solver.solve, **kw):
            info = _solve(dt, **kw)
            if abs(t - (sim.t + dt)) <= 1e-12 * max(1.0, t):
                raise _Captured(dt)
            return info

        solver.solve = solve
        try:
            sim.step(t)
        except _Captured as c:
            return sim, c.args[0]
        finally:
            del solver.solve
