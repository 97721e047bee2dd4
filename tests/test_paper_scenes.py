"""The paper's two scenes at small resolutions: the scripts run end to end and write what
they promise; the qualitative results of the paper hold as numbers; the volume holds."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import taichi_vp as vp
from test_time_stepping import slump, sphere, ROOT

FLUIDS = ("newtonian", "bingham", "dilatant", "pseudoplastic")


@pytest.mark.parametrize("script,extra", [("slump_test", ["slump_mm", "spread_mm"]),
                                          ("falling_sphere",
                                           ["height_final_m", "centre_of_mass_z_m"])])
def test_scene_script_writes_summary_and_frames(tmp_path, script, extra):
    import meshio

    out = tmp_path / script
    cmd = [sys.executable, os.path.join(ROOT, "scenes", script + ".py"), "--fluid",
           "newtonian", "--res", "12", "--t-end", "0.06", "--frame-dt", "0.03", "--out",
           str(out), "--quiet"]
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ["scene", "fluid", "resolution", "t_end", "steps", "wall_time_s",
                "fluid_volume_initial_m3", "fluid_volume_final_m3", "max_speed_final_m_s",
                "newton_iterations_total", "cg_iterations_total"] + extra:
        assert key in summary, key
    assert summary["status"] == "finished" and summary["resolution"] == 12
    assert summary["t_end"] == pytest.approx(0.06)
    frames = sorted(os.listdir(out / "frames"))
    assert [f for f in frames if f.startswith("particles_")] == \
        [f"particles_{k:04d}.vtu" for k in range(3)]
    assert [f for f in frames if f.startswith("surface_")] == \
        [f"surface_{k:04d}.vtu" for k in range(3)]
    p = meshio.read(out / "frames" / "particles_0002.vtu")
    assert len(p.points) == summary["particles"] and "velocity" in p.point_data
    s = meshio.read(out / "frames" / "surface_0002.vtu")
    assert len(s.cells_dict["triangle"]) > 10
    if script == "slump_test":
        rows = (out / "history.csv").read_text().splitlines()
        assert rows[0].split(",")[-3:] == ["slump_mm", "spread_mm", "top_m"]
        assert len(rows) == 4


def test_bad_command_line_is_one_clear_line(tmp_path):
    cmd = [sys.executable, os.path.join(ROOT, "scenes", "slump_test.py"), "--res", "2",
           "--out", str(tmp_path / "x")]
    env = {**os.environ, "PYTHONPATH": ROOT}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode != 0
    assert done.stderr.strip().splitlines()[-1].startswith("error: resolution must be")


RES = 16


@pytest.fixture(scope="module")
def slumps():
    """The four fluids' slump at RES cells along the quarter box, to t = 0.8 s, with the
    volume at t = 0.05 s and every 0.1 s, and the yielded cells at t = 0.05 s."""
    out = {}
    for fluid in FLUIDS:
        sc = slump.build(fluid, res=RES, t_end=0.8, frame_dt=0.1)
        sim = vp.Simulation(sc)
        vols = [sim.volume()]
        sim.run_to(0.05)
        vols.append(sim.volume())
        plug = _unyielded_by_depth(sim)
        for k in range(1, 9):
            sim.run_to(0.1 * k)
            vols.append(sim.volume())
        out[fluid] = dict(measure=slump.measure(sim), volumes=np.array(vols), plug=plug,
                          failures=sim.totals.failures, steps=sim.totals.steps)
    return out


def _unyielded_by_depth(sim):
    """Fractions of unyielded cells (f(sqrt J2) = 0; cells with W > 1/2) (a) within the static
    yield depth Y/(rho g) of the top (less half a cell: cell centres), (b) deeper than a
    third of the height."""
    f = sim.potential()
    W = sim.fractions()
    z = (sim.win.lo[2] + np.arange(W.shape[2]) + 0.5) * sim.h
    zz = np.broadcast_to(z, W.shape)
    fluid = W > 0.5
    top = zz[fluid].max() + 0.5 * sim.h
    depth = top - zz
    y_depth = slump.YIELD_STRESS / (slump.DENSITY * 9.8)
    upper = fluid & (depth < y_depth - 0.5 * sim.h)
    lower = fluid & (depth > top / 3)
    return float(np.mean(f[upper] == 0.0)), float(np.mean(f[lower] == 0.0))


def test_slump_spread_orders_as_in_the_paper(slumps):
    """At t = 0.8 s: pseudoplastic spreads more than Newtonian, which spreads more than
    dilatant (the power laws thin or stiffen at the slump's rates, ~1-10 1/s)."""
    s = {k: v["measure"]["spread_mm"] for k, v in slumps.items()}
    print("spread at 0.8 s (mm):", s)
    assert s["pseudoplastic"] > s["newtonian"] > s["dilatant"]
    assert s["bingham"] < s["newtonian"]


def test_bingham_top_is_a_plug_early(slumps):
    """At t = 0.05 s the top of the Bingham cone, down to the static yield depth Y/(rho g) =
    34 mm, is unyielded: f(sqrt J2) = 0 exactly (the yield stress is not smoothed), while the
    cone below a third of its height flows. The Newtonian cone has no unyielded cell."""
    upper, lower = slumps["bingham"]["plug"]
    print(f"unyielded fraction at 0.05 s: top {upper:.2f}, below a third {lower:.2f}")
    assert upper > 0.9
    assert lower < 0.1
    assert slumps["newtonian"]["plug"] == (0.0, 0.0)


def test_slump_volume_holds_at_small_resolution(slumps):
    """At 16 cells (h = 31 mm: the cone's top radius is 1.6 cells) the volume stays within
    5 % to t = 0.8 s for three fluids, and for the pseudoplastic one (it flows far) to
    t = 0.1 s, while its sheet is still more than two cells thick (it thins to one cell by
    0.3 s, where a surface rule on cells cannot hold the volume: -8 % measured). The 2 % bound
    at the paper's resolution is the slow test below."""
    for fluid, v in slumps.items():
        drift = v["volumes"] / v["volumes"][0] - 1
        print(f"{fluid}: volume drift at 0, 0.05, 0.1 ... 0.8 s: {np.round(100 * drift, 2)} %")
        upto = 3 if fluid == "pseudoplastic" else len(drift)
        assert np.max(np.abs(drift[:upto])) < 0.05


def test_sphere_bingham_spreads_less_than_newtonian():
    """At t = 0.4 s (0.15 s after impact) the Bingham sphere has deformed less than the
    Newtonian one: a smaller footprint and a higher top."""
    got = {}
    for fluid in ("newtonian", "bingham"):
        sc = sphere.build(fluid, res=RES, t_end=0.4, frame_dt=0.4)
        sim = vp.Simulation(sc)
        sim.run_to(0.4)
        got[fluid] = sphere.measure(sim)
    print("sphere at 0.4 s:", {k: (round(v["spread_mm"]), round(v["height_final_m"], 3))
                               for k, v in got.items()})
    assert got["bingham"]["spread_mm"] < got["newtonian"]["spread_mm"]
    assert got["bingham"]["height_final_m"] > got["newtonian"]["height_final_m"]


@pytest.mark.slow
@pytest.mark.parametrize("scene, fluid, bound", [
    ("slump", f, 0.005) for f in ("newtonian", "bingham", "dilatant", "pseudoplastic")] + [
    ("sphere", f, 0.02) for f in ("newtonian", "bingham", "dilatant", "pseudoplastic")])
def test_volume_holds_at_the_paper_resolution(scene, fluid, bound):
    """The paper's runs (50 cells; slumps to 0.8 s, spheres to 0.4 s) with the volume
    correction: the volume stays within 0.5 % for the slumps and 2 % for the spheres, whose
    splashes thin to one or two cells (before issue 12: 0.4-2.9 % and 1.7-10 %)."""
    mod, t_end = (slump, 0.8) if scene == "slump" else (sphere, 0.4)
    sc = mod.build(fluid, res=50, t_end=t_end, frame_dt=0.05)
    sim = vp.Simulation(sc)
    v0 = sim.volume()
    worst = 0.0
    while sim.t < t_end - 1e-12:
        sim.run_to(min(t_end, round(sim.t + 0.05, 10)))
        worst = max(worst, abs(sim.volume() / v0 - 1))
    print(f"{scene} {fluid}: largest volume drift {100 * worst:.2f} %")
    assert worst < bound


def test_inclined_film_script_runs(tmp_path):
    """The film-flow demonstration script at 6 cells: it writes its summary."""
    out = tmp_path / "film"
    cmd = [sys.executable, os.path.join(ROOT, "scenes", "inclined_film.py"), "--cells", "6",
           "--fluid", "newtonian", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": ROOT})
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    film = summary["fluids"]["newtonian"]
    # the exit code says the solve converged; the profile is the exact one at 6 cells
    assert film["converged"] is True
    assert film["surface_error"] < 0.02 and film["max_error"] < 0.05


def test_taichi_vp_run_passes_the_scenes_exit_code(tmp_path):
    """``taichi-vp run`` exits with the scene's code: 0 for a finished run, 2 for a bad
    option (one line)."""
    env = {**os.environ, "PYTHONPATH": ROOT}
    ok = subprocess.run([sys.executable, "-m", "taichi_vp", "run", "slump", "--res", "8",
                         "--t-end", "0.02", "--frame-dt", "0.02", "--quiet", "--no-surfaces",
                         "--out", str(tmp_path / "s")], capture_output=True, text=True,
                        timeout=600, env=env)
    assert ok.returncode == 0, ok.stderr[-2000:]
    bad = subprocess.run([sys.executable, "-m", "taichi_vp", "run", "slump", "--n", "-1",
                          "--fluid", "dilatant", "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, timeout=600, env=env)
    assert bad.returncode == 2 and "n must be" in bad.stderr
