"""The main job (``scenes/slump_test.py``: the paper's Bingham slump, 50^3 to 0.8 s, its 41
frames) with the frames written beside the run (the default) and in the run's process
(``--inline-frames``), and at a baseline commit, alternating fresh processes.

    python tools/bench_frames.py --baseline ae2eb32 --repeats 3 --out docs/bench_frames.md

Reports each run's wall time and CPU time over wall time (the scene process and its
children: the frame writer), the medians and their ratios, and checks that the counts and
the measures are the same in all three.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
from _common import publish  # noqa: E402
from bench_scenes import run_scene  # noqa: E402

SAME = ("steps", "newton_iterations_total", "cg_iterations_total", "slump_mm", "spread_mm",
        "fluid_volume_final_m3")


def _git(*args):
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default=None, help="commit to run too (before the "
                    "frames were written beside the run)")
    ap.add_argument("--res", type=int, default=50)
    ap.add_argument("--t-end", type=float, default=0.8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="markdown file to write")
    args = ap.parse_args(argv)
    commit = _git("rev-parse", "--short", "HEAD")
    tmp = tempfile.mkdtemp(prefix="bench_frames_")
    variants = {"beside (default)": (ROOT, ()), "inline (--inline-frames)":
                (ROOT, ("--inline-frames",))}
    if args.baseline:
        base = os.path.join(tmp, "tree")
        _git("worktree", "add", "--detach", base, args.baseline)
        variants = {f"{args.baseline} (baseline)": (base, ()), **variants}
    try:
        for tree, _ in variants.values():          # compile outside the timings
            run_scene("slump_test.py", "bingham", 12, 0.05, root=tree)
        runs = {k: [] for k in variants}
        for _ in range(args.repeats):
            for name, (tree, extra) in variants.items():
                s = run_scene("slump_test.py", "bingham", args.res, args.t_end, extra=extra,
                              root=tree, frames=None)
                runs[name].append(s)
                print(f"  {name}: {s['process_wall_s']:.1f} s wall, CPU/wall "
                      f"{s['process_cpu_s'] / s['process_wall_s']:.2f}, frames "
                      f"{s['frames']}, output {s['time_split_s']['output']:.1f} s, writer "
                      f"{s.get('frame_writer', '-')} {s.get('frame_writer_busy_s', 0):.1f} s",
                      flush=True)
    finally:
        if args.baseline:
            _git("worktree", "remove", "--force", base)
    first = next(iter(runs.values()))[0]
    # each quantity that is not the same in every run, once, with each variant's values
    differ = [f"{k}: " + ", ".join(
        f"{name} {'/'.join(dict.fromkeys(f'{s[k]:.10g}' for s in rs))}"
        for name, rs in runs.items())
        for k in SAME if any(s[k] != first[k] for rs in runs.values() for s in rs)]
    med = {k: statistics.median(s["process_wall_s"] for s in rs) for k, rs in runs.items()}
    ref = med["inline (--inline-frames)"]
    lines = [f"# The main job with its frames written beside the run (commit {commit})", "",
             f"`python tools/bench_frames.py{' --baseline ' + args.baseline if args.baseline else ''}"
             f" --res {args.res} --t-end {args.t_end:g} --repeats {args.repeats}`: "
             f"`scenes/slump_test.py --res {args.res} --t-end "
             f"{args.t_end:g}` (Bingham, {first['frames']} frames), each run a fresh process, "
             f"alternating; {platform.node()} ({platform.machine()}, {os.cpu_count()} cores), "
             f"CPU, f64, offline cache warm. Wall time of the process (Taichi's start "
             f"included); CPU / wall counts the scene process and its children.", "",
             "| variant | wall (s), each run | median (s) | against inline | CPU / wall | "
             "output in the run (s) | writer busy (s) |", "|---|---|---|---|---|---|---|"]
    for name, rs in runs.items():
        cw = statistics.median(s["process_cpu_s"] / s["process_wall_s"] for s in rs)
        out = statistics.median(s["time_split_s"]["output"] for s in rs)
        busy = [s["frame_writer_busy_s"] for s in rs if "frame_writer_busy_s" in s]
        busy = f"{statistics.median(busy):.1f}" if busy else "-"
        each = ", ".join(f"{s['process_wall_s']:.1f}" for s in rs)
        lines.append(f"| {name} | {each} | "
                     f"{med[name]:.1f} | {ref / med[name]:.2f}x | {cw:.2f} | {out:.1f} | "
                     f"{busy} |")
    lines += ["", ("Steps, Newton and CG counts, slump, spread and final volume: the same "
                   "in every run." if not differ else "Differences: " + "; ".join(differ))]
    publish("\n".join(lines) + "\n", args.out or "")


if __name__ == "__main__":
    main()
