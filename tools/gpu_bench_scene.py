"""Run one paper scene for the GPU benchmark (tools/gpu_bench.sh), also on a machine
without PyVista.

    python tools/gpu_bench_scene.py slump --fluid bingham --res 50 --arch gpu --out DIR --quiet

The scene (``slump`` / ``sphere`` or a full name) runs through its own ``main``, exactly as
``scenes/<scene>.py`` would, with one difference where PyVista cannot be imported (the GPU
machines have no PyVista and its VTK wheel is too big to carry): the ``phi = 0`` surface
frames (``frames/surface_NNNN.vtu``, made with PyVista's marching cubes) are skipped. The
particle and cell-field frames, ``history.csv``, ``summary.json`` and the checkpoints are
written as always. ``summary.json`` gets ``surface_frames`` (written or skipped) and
``process_wall_s`` (this process, Python's and Taichi's start included, as in
docs/bench_scenes.md's wall column).
"""

import importlib.util
import json
import os
import sys
import time

T0 = time.perf_counter()
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        sys.exit("usage: gpu_bench_scene.py SCENE [scene options]")
    scene, rest = argv[0], argv[1:]
    out = rest[rest.index("--out") + 1] if "--out" in rest else None
    if importlib.util.find_spec("pyvista") is not None:
        surfaces = "written"
    else:
        import taichi_vp.runner as runner

        runner.write_surface = lambda *args, **kwargs: False
        surfaces = "skipped (pyvista not installed)"
    from taichi_vp.scenes import load

    try:
        load(scene).main(rest)
    finally:
        path = os.path.join(out, "summary.json") if out else None
        if path and os.path.exists(path):
            with open(path) as f:
                summary = json.load(f)
            summary["surface_frames"] = surfaces
            summary["process_wall_s"] = time.perf_counter() - T0
            from taichi_vp.output import write_json

            write_json(path, summary)


if __name__ == "__main__":
    main()
