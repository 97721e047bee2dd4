"""The saddle preconditioner's options against Jacobi on the paper's Bingham slump (or,
``--scene sphere``, its Newtonian falling sphere; an even ``--res``).

    python tools/bench_saddle.py --res 50 --t-end 0.1 --repeats 2 \
        --variant jacobi --variant saddle --variant saddle:coarse_nu=2 \
        --variant saddle:cg_first=60
    python tools/bench_saddle.py --res 25 50 100 --t-end 0.1 --repeats 1 \
        --variant saddle:cg_first=0 --variant saddle:cg_first=0,ct=patches

Each variant is ``jacobi``, ``multigrid`` or ``saddle`` with ``name=value`` options of
:class:`taichi_vp.saddle.Saddle` after a colon (comma-separated). All run in this process
(kernels compiled by a short run of each first), interleaved ``--repeats`` times; the table
gives the stress solve's time (median), Newton and Krylov iterations (CG or GMRES, with
CG's in ``cg_first``) and the hierarchies built; with several ``--res``, one table each and
the exponent of Krylov iterations per Newton step against the mean fluid cells, fitted by
least squares over them. Timings compare within one run only: this
VM's speed varies from one process to the next.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def parse_variant(text):
    name, _, opts = text.partition(":")
    kw = {}
    for item in filter(None, opts.split(",")):
        k, _, v = item.partition("=")
        try:
            kw[k] = int(v) if v.lstrip("-").isdigit() else float(v)
        except ValueError:
            kw[k] = v                          # (a word, such as k=auto)
    if name == "saddle-patches":          # (the registry's name for ct=patches)
        name = "saddle"
        kw.setdefault("ct", "patches")
    if kw and name != "saddle":
        raise SystemExit(f"options are for the saddle preconditioner only: {text!r}")
    return name, kw


def run(res, t_end, name, kw, scene="slump"):
    """The scene (the Bingham slump, or the Newtonian sphere) to t_end with preconditioner
    ``name`` (Saddle options kw): (stress solve time, Newton, Krylov, hierarchies built,
    the range of Ct's pressure curvature over the last setup of each step that built a
    hierarchy or None, the mean count of fluid cells over the steps)."""
    import taichi_vp as vp
    from taichi_vp import precond as pc
    from taichi_vp.saddle import Saddle
    from taichi_vp.scenes import falling_sphere, slump_test
    from taichi_vp.simulation import scene_solver

    made = []

    def factory(grid):
        made.append(Saddle(grid, **kw))
        return made[-1]

    keep = pc.PRECONDITIONERS["saddle"]
    pc.PRECONDITIONERS["saddle"] = factory
    try:
        module, fluid = ((slump_test, "bingham") if scene == "slump"
                         else (falling_sphere, "newtonian"))
        sim = vp.Simulation(module.build(fluid, res, t_end, t_end,
                                         solver=scene_solver(preconditioner=name)))
        newton = krylov = 0
        ks, cells = [], []
        built = {}
        while sim.t < t_end - 1e-12:
            st = sim.step()
            cells.append(int((sim.fractions() > 0).sum()))
            newton += st.newton
            krylov += st.cg
            for p in made:          # (each preconditioner that built a hierarchy this step;
                if p.setups > built.get(id(p), 0):     # the scene may make more than one)
                    built[id(p)] = p.setups
                    ks.append(p.face.k_used)
    finally:
        pc.PRECONDITIONERS["saddle"] = keep
    return (sim.totals.time["stress_solve"], newton, krylov,
            sum(p.setups for p in made), (min(ks), max(ks)) if ks else None,
            sum(cells) / max(len(cells), 1))


def fit_exponent(cells, per_newton):
    """Least-squares slope of log(Krylov / Newton) against log(mean fluid cells)."""
    import numpy as np
    x, y = np.log(np.asarray(cells, float)), np.log(np.asarray(per_newton, float))
    return float(np.polyfit(x, y, 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs="+", default=[50],
                    help="cells along the scene's long axis; several: also the fitted "
                         "exponent of Krylov / Newton against the mean fluid cells")
    ap.add_argument("--t-end", type=float, default=0.1)
    ap.add_argument("--scene", choices=("slump", "sphere"), default="slump")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--variant", action="append", default=None,
                    help="jacobi, multigrid or saddle[:name=value,...] (repeatable)")
    ap.add_argument("--out", default=None, help="markdown file to write the table to")
    args = ap.parse_args(argv)
    variants = [parse_variant(v) for v in (args.variant or ["jacobi", "saddle"])]
    import taichi_vp as vp
    vp.init("cpu", "f64")
    for name, kw in variants:                  # compile outside the timings
        run(min(min(args.res), 16), 0.02, name, kw, args.scene)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    res_text = " ".join(str(r) for r in args.res)
    lines = [f"`python tools/bench_saddle.py --scene {args.scene} --res {res_text} "
             f"--t-end {args.t_end} "
             f"--repeats {args.repeats}` at `{commit}` on {platform.node()} "
             f"({os.cpu_count()} cores), CPU, f64.", ""]
    per = {i: [] for i in range(len(variants))}      # (fluid cells, Krylov / Newton) per res
    for res in args.res:
        rows = {i: [] for i in range(len(variants))}
        for rep in range(args.repeats):
            for i, (name, kw) in enumerate(variants):
                rows[i].append(run(res, args.t_end, name, kw, args.scene))
                t, n, k, s, kr, fc = rows[i][-1]
                print(f"  {res} {rep} {name} {kw}: solve {t:.2f} s, Newton {n}, Krylov {k}, "
                      f"hierarchies {s}, k {kr}, fluid cells {fc:.0f}", flush=True)
        if len(args.res) > 1:
            lines += [f"{res} cells:", ""]
        lines += ["| variant | stress solve (s, median) | Newton | Krylov | Krylov / Newton | "
                  "hierarchies | Ct's k | fluid cells (mean) |",
                  "|---|---|---|---|---|---|---|---|"]
        for i, (name, kw) in enumerate(variants):
            t = statistics.median(r[0] for r in rows[i])
            _, n, k, s, kr, fc = rows[i][0]
            per[i].append((fc, k / max(n, 1)))
            kt = "" if kr is None else (f"{kr[0]:.3g}" if kr[0] == kr[1]
                                        else f"{kr[0]:.3g}-{kr[1]:.3g}")
            lines.append(f"| {_label(name, kw)} | {t:.2f} | {n} | {k} | "
                         f"{k / max(n, 1):.1f} | {s} | {kt} | {fc:.0f} |")
        lines.append("")
    if len(args.res) > 1:
        lines += ["| variant | Krylov / Newton at " + ", ".join(map(str, args.res))
                  + " cells | fitted exponent against the fluid cells |", "|---|---|---|"]
        for i, (name, kw) in enumerate(variants):
            cells, counts = zip(*per[i])
            lines.append(f"| {_label(name, kw)} | {', '.join(f'{c:.2f}' for c in counts)} | "
                         f"{fit_exponent(cells, counts):.3f} |")
    text = "\n".join(lines).rstrip() + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)


def _label(name, kw):
    opts = ", ".join(f"{a}={b}" for a, b in kw.items())
    return f"{name}{' (' + opts + ')' if opts else ''}"


if __name__ == "__main__":
    main()
