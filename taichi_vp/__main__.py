"""``python -m taichi_vp``: the command line (see :mod:`taichi_vp.cli`)."""

from .cli import console

console()
