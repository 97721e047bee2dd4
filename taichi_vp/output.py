"""Files a run writes: frames (particles and the surface, VTK ``.vtu`` that meshio reads and
ParaView opens), ``history.csv`` and ``summary.json``.

Every file is written under a temporary name and renamed into place, so an interrupted run
leaves only whole files behind.
"""

import csv
import json
import math
import os

import numpy as np


def _replace(tmp: str, path: str) -> None:
    os.replace(tmp, path)


def write_json(path: str, data: dict) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(_clean(data), f, indent=2, sort_keys=False)
        f.write("\n")
    _replace(tmp, path)


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def write_particles(path: str, positions: np.ndarray, velocities: np.ndarray) -> None:
    """Particles as VTK vertices with point data ``velocity`` (m/s) and ``speed``."""
    import meshio

    n = len(positions)
    mesh = meshio.Mesh(np.asarray(positions, dtype=float),
                       [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))],
                       point_data={"velocity": np.asarray(velocities, dtype=float),
                                   "speed": np.linalg.norm(velocities, axis=1)})
    tmp = path[:-4] + ".tmp.vtu"
    mesh.write(tmp, binary=True)
    _replace(tmp, path)


def surface_mesh(phi: np.ndarray, origin, h: float):
    """The zero level set of phi (cell centres of a window whose first cell starts at origin)
    as (points, triangles), by VTK's marching cubes through PyVista. None if empty."""
    import pyvista as pv

    if not (np.any(phi < 0) and np.any(phi > 0)):
        return None
    img = pv.ImageData(dimensions=phi.shape, spacing=(h, h, h),
                       origin=tuple(float(o) + 0.5 * h for o in origin))
    img.point_data["phi"] = np.asarray(phi, dtype=float).ravel(order="F")
    surf = img.contour([0.0], scalars="phi").triangulate()
    if surf.n_cells == 0:
        return None
    tri = surf.faces.reshape(-1, 4)[:, 1:]
    return np.asarray(surf.points, dtype=float), np.asarray(tri, dtype=np.int64)


def write_surface(path: str, phi: np.ndarray, origin, h: float) -> bool:
    """The surface as a VTK triangle mesh; returns False (and writes nothing) if empty."""
    import meshio

    got = surface_mesh(phi, origin, h)
    if got is None:
        return False
    pts, tri = got
    tmp = path[:-4] + ".tmp.vtu"
    meshio.Mesh(pts, [("triangle", tri)]).write(tmp, binary=True)
    _replace(tmp, path)
    return True


class History:
    """A CSV file written row by row (flushed, so a crash keeps what was measured)."""

    def __init__(self, path: str, columns):
        self.columns = list(columns)
        self.path = path
        self._f = open(path, "w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(self.columns)
        self._f.flush()

    def add(self, row: dict) -> None:
        self._w.writerow([_fmt(row.get(c)) for c in self.columns])
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.9g}"
    return v

