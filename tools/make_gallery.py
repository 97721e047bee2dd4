"""Regenerate the README's gallery: runs the paper's two scenes for the four fluids and renders
them with the project's own renderer into docs/gallery/.

    python tools/make_gallery.py               # 25 cells along the box edge (minutes)
    python tools/make_gallery.py --res 50      # the paper's resolution (an hour or more)

Runs go to runs/gallery/<scene>_<fluid>/ (kept, so `taichi-vp render` can redo pictures).
"""

import argparse
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
FLUIDS = ("newtonian", "bingham", "dilatant", "pseudoplastic")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--res", type=int, default=25)
    p.add_argument("--runs", default=os.path.join(ROOT, "runs", "gallery"))
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "gallery"))
    p.add_argument("--skip-runs", action="store_true", help="only render existing runs")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    runs = {}
    for scene, t_end, frame_dt in (("slump_test", 0.8, 0.1), ("falling_sphere", 0.4, 0.05)):
        for fluid in FLUIDS:
            out = os.path.join(args.runs, f"{scene}_{fluid}")
            runs[scene, fluid] = out
            if args.skip_runs:
                continue
            res = args.res - args.res % 2 if scene == "falling_sphere" else args.res
            cmd = [sys.executable, "-m", "taichi_vp", "run", scene, "--fluid", fluid,
                   "--res", str(res), "--t-end", str(t_end), "--frame-dt", str(frame_dt),
                   "--out", out, "--quiet"]
            print("+", " ".join(cmd[2:]), flush=True)
            subprocess.run(cmd, check=True, env={**os.environ, "PYTHONPATH": ROOT})
    from taichi_vp import render

    made = [
        render.compare([runs["slump_test", f] for f in FLUIDS], 0.8,
                       os.path.join(args.out, "slump_four_fluids.png"), "speed",
                       window_size=(1600, 420)),
        render.compare([runs["falling_sphere", f] for f in FLUIDS], 0.4,
                       os.path.join(args.out, "sphere_four_fluids.png"), "speed",
                       window_size=(1600, 420)),
        render.render_frame(runs["slump_test", "bingham"], None, "potential",
                            os.path.join(args.out, "slump_bingham_potential.png"),
                            window_size=(800, 600)),
        render.render_section(runs["slump_test", "bingham"], None,
                              os.path.join(args.out, "slump_bingham_section.png"),
                              window_size=(800, 560)),
    ]
    with open(os.path.join(args.out, "README.md"), "w") as f:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=ROOT).stdout.strip()
        how = ("rendered from the runs already in " + os.path.relpath(args.runs, ROOT)
               if args.skip_runs else f"runs and renders took {time.perf_counter() - t0:.0f} s")
        f.write(f"# Gallery\n\nMade by `python tools/make_gallery.py --res {args.res}` (the "
                f"sphere at the even resolution below it) at commit {commit}; {how}.\n\n")
        for path in made:
            f.write(f"![{os.path.basename(path)}]({os.path.basename(path)})\n\n")
    print("\n".join(made))


if __name__ == "__main__":
    main()
