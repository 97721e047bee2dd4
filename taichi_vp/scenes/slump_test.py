"""The slump test of fresh concrete (the paper's section 5 scene).

The standard cone (top diameter 100 mm, bottom 200 mm, height 300 mm) stands on the floor;
the mould is lifted at t = 0. One quarter is modelled (box 0.5 m cube, two symmetry planes
through the cone's axis); ``--domain half`` models a half (box 1.0 x 0.5 x 0.5 m, one symmetry
plane), which must give the same answer. Defaults are the paper's: 50 cells along the box
edge (h = 10 mm), rho = 3000 kg/m^3, mubar = 1000 Pa s, Bingham Y = 1000 Pa, dilatant n = 1.2,
pseudoplastic n = 0.8, to t = 0.8 s.

Writes DIR/summary.json (slump_mm: drop of the top; spread_mm: diameter of the base, of the
whole cone), DIR/history.csv (slump and spread against time, kinetic energy, volume, largest
speed) and DIR/frames/.

    python scenes/slump_test.py --fluid bingham --res 50 --t-end 0.8 --out runs/slump
"""

import numpy as np

import taichi_vp as vp
from taichi_vp.runner import scene_parser, scene_main, common_overrides
from taichi_vp.shapes import ConeFrustum

DENSITY = 3000.0
MUBAR = 1000.0
YIELD_STRESS = 1000.0
CONE = dict(r_bottom=0.10, r_top=0.05, height=0.30)


def build(fluid: str = "bingham", res: int = 50, t_end: float = 0.8, frame_dt: float = 0.02,
          domain: str = "quarter", **overrides) -> vp.Scene:
    """The scene; ``overrides`` are any further Scene keywords (cfl, solver, ...)."""
    if domain == "quarter":
        box, axis = (0.5, 0.5, 0.5), (0.0, 0.0)
        walls = {"x-": "symmetry", "y-": "symmetry"}
    elif domain == "half":
        box, axis = (1.0, 0.5, 0.5), (0.5, 0.0)
        walls = {"y-": "symmetry"}
    else:
        raise vp.SceneError(f"domain must be 'quarter' or 'half', got {domain!r}")
    # res counts cells along the quarter box's edge (0.5 m) in both domains
    cells_longest = int(res) * (2 if domain == "half" else 1)
    scene = vp.Scene(box=box, resolution=cells_longest,
                     shapes=ConeFrustum((axis[0], axis[1], 0.0), **CONE),
                     fluid=vp.paper_fluid(fluid, MUBAR, YIELD_STRESS), density=DENSITY,
                     walls=walls, t_end=t_end, frame_dt=frame_dt, name=f"slump_{fluid}",
                     **overrides)
    scene.axis = axis
    return scene


def measure(sim) -> dict:
    """slump_mm: drop of the top since t = 0; spread_mm: diameter of the base (whole cone),
    from the particles (their surface lies r beyond them)."""
    x = sim.positions()
    r = sim.radius
    axis = getattr(sim.scene, "axis", (0.0, 0.0))
    top = float(x[:, 2].max()) + r
    base = x[x[:, 2] < x[:, 2].min() + sim.h]
    spread = 2.0 * (float(np.hypot(base[:, 0] - axis[0], base[:, 1] - axis[1]).max()) + r)
    top0 = float(sim.positions_initial[:, 2].max()) + r
    return {"slump_mm": 1000.0 * (top0 - top), "spread_mm": 1000.0 * spread,
            "top_m": top}


def main(argv=None) -> dict:
    p = scene_parser("Slump test (quarter cone, the paper's parameters).", 50, 0.8, 0.02)
    p.add_argument("--domain", choices=("quarter", "half"), default="quarter")
    return scene_main(p, argv, lambda a: build(a.fluid, a.res, a.t_end, a.frame_dt, a.domain,
                                               **common_overrides(a)),
                      measure, "runs/slump_{fluid}")


if __name__ == "__main__":
    main()
