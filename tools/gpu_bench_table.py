"""The GPU benchmark's table (tools/gpu_bench.sh): one markdown row per run, from each run's
summary.json (and history.csv, for a run stopped at its time limit).

    python tools/gpu_bench_table.py --runs WORK/runs.tsv --env WORK/env.json --out OUT/gpu_bench.md

``runs.tsv``: tab-separated, a header then one line per run: name, scene, fluid, res, t_end,
limit_s, rc (the exit code; 124 = stopped at its time limit), summary (path), history
(path), note (why a run did not start, if it did not). ``env.json``: what gpu_bench.sh found (GPU, driver, Taichi's arch, versions).
The CPU column comes from docs/bench_scenes.md (2 cores), where it has the same scene,
fluid, resolution and end time. Needs only the standard library.
"""

import argparse
import csv
import json
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE_KEYS = {"slump": "slump", "slump_test": "slump", "sphere": "sphere",
              "falling_sphere": "sphere"}


def cpu_reference(path=os.path.join(ROOT, "docs", "bench_scenes.md")):
    """{(scene, fluid, res, t_end): wall s} from the CPU benchmark's table."""
    try:
        with open(path) as f:
            text = f.read()
    except OSError:
        return {}
    m = re.search(r"--res (\d+)", text)
    if not m:
        return {}
    res = int(m.group(1))
    ref = {}
    header = None
    for line in text.splitlines():
        if not line.startswith("|"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            if "wall (s)" in cells and "scene" in cells:
                header = cells
            continue
        if set(cells[0]) <= set("-: "):
            continue
        if len(cells) != len(header):
            break
        row = dict(zip(header, cells))
        try:
            ref[(row["scene"], row["fluid"], res, float(row["t_end (s)"]))] = \
                float(row["wall (s)"])
        except (KeyError, ValueError):
            continue
    return ref


def history_ends(path):
    try:
        with open(path) as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return None, None
    return (rows[0], rows[-1]) if rows else (None, None)


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def measures(src):
    parts = []
    for key, label, spec, unit in (("slump_mm", "slump", ".0f", " mm"),
                                   ("spread_mm", "spread", ".0f", " mm"),
                                   ("height_final_m", "height", ".3f", " m")):
        if src.get(key) not in (None, ""):
            parts.append(f"{label} {float(src[key]):{spec}}{unit}")
    return ", ".join(parts) or "-"


def row_for(run, env, ref):
    name, res, t_end = run["name"], int(run["res"]), float(run["t_end"])
    rc = int(run["rc"]) if run["rc"] not in ("", None) else None
    s = {}
    if run.get("summary") and os.path.exists(run["summary"]):
        with open(run["summary"]) as f:
            s = json.load(f)
    first, last = history_ends(run.get("history", ""))
    if s:
        status = s.get("status", "?")
    elif run.get("note"):
        status = run["note"]
    else:
        status = f"no summary (rc {rc})"
    if rc == 124 or "KeyboardInterrupt" in str(s.get("error", "")):
        status = f"stopped at its {run['limit_s']} s limit"
    elif status == "failed":
        status = f"failed: {str(s.get('error', ''))[:80]}"
    elif rc not in (0, None) and s:
        status += f" (rc {rc})"
    t_reached = s.get("t_reached_s")
    if t_reached is not None and t_reached < t_end - 1e-9:
        status += f", t = {t_reached:.3f} of {t_end:g} s"
    device = s.get("device") or "-"
    if device == "cuda" and env.get("gpu"):
        device = f"cuda ({env['gpu']})"
    drift = s.get("volume_drift")
    if drift is None and first and last:
        drift = float(last["fluid_volume_m3"]) / float(first["fluid_volume_m3"]) - 1.0
    meas = s if any(k in s for k in ("slump_mm", "height_final_m")) else (last or {})
    split = s.get("time_split_s") or {}
    cpu = ref.get((SCENE_KEYS.get(run["scene"], run["scene"]), run["fluid"], res, t_end))
    wall = s.get("process_wall_s")
    speedup = cpu / wall if (cpu and wall and status == "finished") else None
    status = status.replace("|", "/").replace("\n", " ")
    return (f"| {name} | {device} | {res} | {t_end:g} | {status} | {fmt(wall, '.1f')} | "
            f"{fmt(s.get('wall_time_s'), '.1f')} | {fmt(split.get('stress_solve'), '.1f')} | "
            f"{fmt(s.get('steps'), 'd')} | {fmt(s.get('newton_iterations_total'), 'd')} | "
            f"{fmt(s.get('cg_iterations_total'), 'd')} | "
            f"{'-' if drift is None else f'{100 * drift:+.2f} %'} | {measures(meas)} | "
            f"{fmt(cpu, '.0f')} | {'-' if speedup is None else f'{speedup:.1f}x'} |")


def table(runs, env, ref):
    lines = ["# GPU benchmark (tools/gpu_bench.sh)", ""]
    facts = [("GPU", env.get("gpu")), ("driver", env.get("driver")),
             ("Taichi", env.get("taichi")),
             (f"Taichi's arch for --arch {env.get('asked', '?')}", env.get("arch")),
             ("Python", env.get("python")), ("precision", "f64 (the scenes' default)"),
             ("offline cache", env.get("cache", "cold at the first run (a fresh machine)")),
             ("surface frames", env.get("surfaces")), ("date", env.get("date"))]
    lines += [f"* {k}: {v}" for k, v in facts if v]
    lines += ["", "wall: the whole process (Python's and Taichi's start, kernel compilation "
              "included), as in docs/bench_scenes.md; run: `run()` alone; CPU: "
              "docs/bench_scenes.md, 2 cores, offline cache warm, same scene, fluid, "
              "resolution and end time.", "",
              "| run | device | res | t_end (s) | status | wall (s) | run (s) | "
              "stress solve (s) | steps | Newton | CG | volume drift | measures | "
              "CPU 2-core wall (s) | speed-up |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [row_for(r, env, ref) for r in runs]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", required=True, help="runs.tsv written by gpu_bench.sh")
    p.add_argument("--env", default=None, help="env.json written by gpu_bench.sh")
    p.add_argument("--out", default=None, help="markdown file (default: stdout only)")
    args = p.parse_args(argv)
    with open(args.runs) as f:
        runs = list(csv.DictReader(f, delimiter="\t"))
    env = {}
    if args.env and os.path.exists(args.env):
        with open(args.env) as f:
            env = json.load(f)
    text = table(runs, env, cpu_reference())
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
