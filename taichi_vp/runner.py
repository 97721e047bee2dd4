"""Running a scene to its end time with outputs: what scene scripts call.

``run(scene, out)`` steps a :class:`~taichi_vp.simulation.Simulation` to ``scene.t_end``,
landing on every frame time, and writes into ``out``:

* ``frames/particles_NNNN.vtu`` and ``frames/surface_NNNN.vtu`` per frame (frame 0 is the
  initial state);
* ``history.csv``: one row per frame (time, steps, volume, kinetic energy, largest speed,
  solver counts, and what the scene's ``measure`` adds);
* ``summary.json`` at the end (and, if the run fails, with ``"status": "failed"`` and the
  error, before the error is raised again).
"""

import math
import os
import platform
import sys
import time

import numpy as np
import taichi as ti

from . import backend
from .output import History, write_json, write_particles, write_surface
from .simulation import Scene, Simulation

BASE_COLUMNS = ("t_s", "step", "dt_s", "fluid_volume_m3", "kinetic_energy_J", "max_speed_m_s",
                "newton_iterations", "cg_iterations", "solver_converged")


def run(scene: Scene, out: "str | None" = None, measure=None, on_frame=None,
        quiet: bool = False, extra_summary: "dict | None" = None) -> dict:
    """Run ``scene`` to its end time. ``measure(sim) -> dict`` adds columns to the history
    and final values to the summary; ``on_frame(sim, frame)`` is called at every frame
    (particles and grid fields are readable from ``sim``). Returns the summary."""
    t_start = time.perf_counter()
    sim = Simulation(scene)
    frames_dir = None
    history = None
    if out is not None:
        frames_dir = os.path.join(out, "frames")
        os.makedirs(frames_dir, exist_ok=True)
    extra0 = measure(sim) if measure else {}
    if out is not None:
        history = History(os.path.join(out, "history.csv"),
                          list(BASE_COLUMNS) + list(extra0.keys()))
    summary = {
        "scene": scene.name,
        "fluid": scene.fluid.describe(),
        "fluid_kind": scene.fluid.name,
        "resolution": scene.resolution,
        "cells": list(scene.cells),
        "h_m": scene.h,
        "box_m": scene.box.tolist(),
        "symmetry_planes": list(scene.symmetry),
        "t_end": scene.t_end,
        "particles": sim.count,
        "arch": backend.current()["arch"],
        "precision": backend.current()["precision"],
        "python": platform.python_version(),
        "taichi": ".".join(str(v) for v in ti.__version__),
        "status": "running",
    }
    if extra_summary:
        summary.update(extra_summary)
    frame = 0
    last_info = None

    def write_frame():
        vol = sim.volume()
        row = {"t_s": sim.t, "step": sim.step_count,
               "dt_s": last_info.dt if last_info else 0.0,
               "fluid_volume_m3": vol, "kinetic_energy_J": sim.kinetic_energy(),
               "max_speed_m_s": sim.max_speed(),
               "newton_iterations": last_info.newton if last_info else 0,
               "cg_iterations": last_info.cg if last_info else 0,
               "solver_converged": int(last_info.converged) if last_info else 1}
        row.update(measure(sim) if measure else {})
        t0 = time.perf_counter()
        if frames_dir is not None:
            write_particles(os.path.join(frames_dir, f"particles_{frame:04d}.vtu"),
                            sim.positions(), sim.velocities())
            write_surface(os.path.join(frames_dir, f"surface_{frame:04d}.vtu"), sim.phi(),
                          sim.window_origin(), sim.h)
        if history is not None:
            history.add(row)
        if on_frame is not None:
            on_frame(sim, frame)
        sim.totals.time["output"] += time.perf_counter() - t0
        if not quiet:
            extra = " ".join(f"{k}={_short(v)}" for k, v in row.items()
                             if k not in BASE_COLUMNS)
            print(f"[{scene.name}] frame {frame:3d} t={sim.t:.4f} s steps={sim.step_count} "
                  f"max|u|={row['max_speed_m_s']:.3f} m/s vol={vol:.4e} m^3 {extra} "
                  f"({time.perf_counter() - t_start:.1f} s)", flush=True)
        return row

    try:
        write_frame()
        n_frames = max(1, math.ceil(scene.t_end / scene.frame_dt - 1e-9))
        for k in range(1, n_frames + 1):
            target = min(k * scene.frame_dt, scene.t_end)
            while sim.t < target - 1e-12 * max(1.0, target):
                last_info = sim.step(target)
            frame = k
            row = write_frame()
    except BaseException as err:
        summary.update(_totals(sim, t_start))
        summary["status"] = "failed"
        summary["error"] = f"{type(err).__name__}: {err}"
        if out is not None:
            write_json(os.path.join(out, "summary.json"), summary)
        raise
    finally:
        if history is not None:
            history.close()
    summary.update(_totals(sim, t_start))
    summary["status"] = "finished"
    summary["fluid_volume_initial_m3"] = sim.volume_initial
    summary["fluid_volume_final_m3"] = row["fluid_volume_m3"]
    summary["volume_drift"] = row["fluid_volume_m3"] / sim.volume_initial - 1.0
    summary["shape_volume_m3"] = scene.shape.volume * 1.0
    summary["max_speed_final_m_s"] = row["max_speed_m_s"]
    summary["kinetic_energy_final_J"] = row["kinetic_energy_J"]
    summary["frames"] = frame + 1
    for k, v in row.items():
        if k not in BASE_COLUMNS:
            summary[k] = v
    if out is not None:
        write_json(os.path.join(out, "summary.json"), summary)
    return summary


def _totals(sim: Simulation, t_start: float) -> dict:
    tot = sim.totals
    return {
        "steps": tot.steps,
        "wall_time_s": time.perf_counter() - t_start,
        "newton_iterations_total": tot.newton,
        "cg_iterations_total": tot.cg,
        "solver_failures": tot.failures,
        "windows_built": tot.windows,
        "time_split_s": dict(tot.time),
        "t_reached_s": sim.t,
    }


def _short(v):
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return v


def script_arch_init(arch: str, precision: str = "f64") -> None:
    """``init`` for scene scripts: a clear one-line error if the GPU is not there."""
    try:
        backend.init(arch=arch, precision=precision)
    except Exception as err:   # Taichi falls back or raises depending on the build
        sys.exit(f"error: cannot start the {arch} backend: {err}")


def scene_parser(description: str, default_res: int, default_t_end: float,
                 default_frame_dt: float):
    """The options every paper scene script takes."""
    import argparse

    from .rheology import FLUIDS

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--fluid", choices=FLUIDS, default="bingham")
    p.add_argument("--res", type=int, default=default_res,
                   help=f"cells along the box edge (default {default_res}, the paper's)")
    p.add_argument("--t-end", type=float, default=default_t_end, help="end time (s)")
    p.add_argument("--frame-dt", type=float, default=default_frame_dt,
                   help="time between output frames (s)")
    p.add_argument("--out", default=None, help="output directory (default runs/<scene>_<fluid>)")
    p.add_argument("--arch", choices=("cpu", "gpu"), default="cpu")
    p.add_argument("--precision", choices=("f64", "f32"), default="f64")
    p.add_argument("--cfl", type=float, default=1.0)
    p.add_argument("--tol", type=float, default=1e-4,
                   help="stress-solve tolerance, |grad Phi| / |B u*| (default 1e-4)")
    p.add_argument("--phi-rule", choices=("averaged", "closed", "nearest"), default="averaged",
                   help="surface from the particles (nearest: the paper's rule)")
    p.add_argument("--quiet", action="store_true")
    return p


def scene_main(args, scene: Scene, measure, default_out: str) -> dict:
    """Run a scene script's scene with its parsed options; prints the summary's key lines."""
    out = args.out or default_out
    summary = run(scene, out, measure=measure, quiet=args.quiet)
    if not args.quiet:
        keys = [k for k in ("slump_mm", "spread_mm", "height_final_m", "centre_of_mass_z_m")
                if k in summary]
        print(f"[{scene.name}] done: {summary['steps']} steps, {summary['wall_time_s']:.1f} s, "
              f"Newton {summary['newton_iterations_total']}, CG "
              f"{summary['cg_iterations_total']}, volume drift "
              f"{100 * summary['volume_drift']:+.2f} %; "
              + ", ".join(f"{k} = {summary[k]:.4g}" for k in keys)
              + f"; written to {out}/")
    return summary
