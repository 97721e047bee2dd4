"""The project's scenes, by name: each module has ``main(argv)`` (its command line) and,
for the paper's scenes, ``build(...)`` (the Scene) and ``measure(sim)``."""

import importlib

SCENES = {
    "slump_test": "taichi_vp.scenes.slump_test",
    "falling_sphere": "taichi_vp.scenes.falling_sphere",
    "inclined_film": "taichi_vp.scenes.inclined_film",
}
ALIASES = {"slump": "slump_test", "sphere": "falling_sphere", "film": "inclined_film"}


def load(name: str):
    """The scene module called ``name`` (or an alias: slump, sphere, film)."""
    key = ALIASES.get(name, name)
    if key not in SCENES:
        import difflib

        near = difflib.get_close_matches(name, list(SCENES) + list(ALIASES), n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise KeyError(f"unknown scene {name!r}{hint} (scenes: {', '.join(SCENES)})")
    return importlib.import_module(SCENES[key])
