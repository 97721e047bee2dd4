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


def bingham_slump_at(res: int, t: float):
    """The paper's Bingham slump at ``res`` cells stepped to time t (CPU, f64): the
    Simulation, its stress solver left as its last Newton step had it."""
    import taichi_vp as vp
    from taichi_vp.scenes import slump_test

    vp.init("cpu", "f64")
    sim = vp.Simulation(slump_test.build("bingham", res, t, t))
    while sim.t < t - 1e-12:
        sim.step()
    return sim
