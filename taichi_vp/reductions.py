"""Deterministic reductions over padded grid arrays.

Each sum is taken in a fixed order (rows in parallel, then the row sums serially), so the same
inputs give bit-identical results on the CPU however the threads are scheduled. And
:func:`zero`, which clears an array by the same rows.
"""


import taichi as ti

from . import backend
from .layout import PAD


@ti.func
def sum_rows(rows: ti.template()):
    """The sum of a 2-D array of row sums, serially in index order (call at kernel level,
    after the parallel loop that fills the rows)."""
    total = 0.0
    ti.loop_config(serialize=True)
    for i in range(rows.shape[0]):
        for j in range(rows.shape[1]):
            total += rows[i, j]
    return total


@ti.kernel
def dot(a: ti.types.ndarray(), b: ti.types.ndarray(), rows: ti.types.ndarray()) -> float:
    """sum over the array of a . b (vector elements)."""
    for i, j in ti.ndrange(a.shape[0], a.shape[1]):
        s = 0.0
        for k in range(a.shape[2]):
            s += (a[i, j, k] * b[i, j, k]).sum()
        rows[i, j] = s
    return sum_rows(rows)



@ti.kernel
def _dot_faces(a: ti.types.ndarray(), b: ti.types.ndarray(), wf: ti.types.ndarray(),
               rows: ti.types.ndarray(), times_w: ti.template()) -> float:
    for i, j in ti.ndrange(a.shape[0], a.shape[1]):
        s = 0.0
        for k in range(a.shape[2]):
            for c in ti.static(range(3)):
                w = wf[i, j, k][c]
                if w > 0.0:
                    if ti.static(times_w):
                        s += a[i, j, k][c] * b[i, j, k][c] * w
                    else:
                        s += a[i, j, k][c] * b[i, j, k][c] / w
        rows[i, j] = s
    return sum_rows(rows)


def dot_faces(a, b, wf, rows, times_w: bool = False) -> float:
    """sum over active faces (W_f > 0) of a b / W_f, or a b W_f with ``times_w`` (the mass
    weighting of kinetic energy)."""
    return _dot_faces(a, b, wf, rows, bool(times_w))


@ti.kernel
def max_abs(a: ti.types.ndarray(), rows: ti.types.ndarray()) -> float:
    """max over the array of |a| (largest component)."""
    for i, j in ti.ndrange(a.shape[0], a.shape[1]):
        s = 0.0
        for k in range(a.shape[2]):
            s = ti.max(s, ti.abs(a[i, j, k]).max())
        rows[i, j] = s
    total = 0.0
    ti.loop_config(serialize=True)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            total = ti.max(total, rows[i, j])
    return total



@ti.kernel
def sum_cells(a: ti.types.ndarray(), rows: ti.types.ndarray()) -> float:
    """The sum of a padded cell array over the grid's cells (not its ghosts or padding)."""
    for i, j in ti.ndrange(a.shape[0], a.shape[1]):
        s = 0.0
        inside = PAD <= i < a.shape[0] - PAD - 1 and PAD <= j < a.shape[1] - PAD - 1
        if inside:
            for k in range(PAD, a.shape[2] - PAD - 1):
                s += a[i, j, k]
        rows[i, j] = s
    return sum_rows(rows)


@ti.kernel
def count_nonfinite(a: ti.types.ndarray()) -> ti.i32:
    """How many entries of a (vector elements) are NaN or infinite (max() would hide a NaN)."""
    count = 0
    for I in ti.grouped(a):
        v = a[I]
        for c in ti.static(range(v.n)):
            if ti.math.isnan(v[c]) or ti.math.isinf(v[c]):
                count += 1
    return count


CHUNK = 64   # entries per partial sum of a listed reduction


@ti.func
def block_sum(part: ti.template(), c, n):
    """part[c CHUNK .. min(n, (c + 1) CHUNK)) summed in order: the chunk sums of
    :func:`sum_listed`, also for a worker's chunks (the same loop, so the same rounding
    however the compiler treats it)."""
    s = part[c * CHUNK] * 0.0
    for k in range(c * CHUNK, ti.min(n, (c + 1) * CHUNK)):
        s += part[k]
    return s


@ti.func
def sum_listed(part: ti.template(), part2: ti.template(), n, serial: ti.template()):
    """The sum of part[0 .. n) (scalars or vectors) in a fixed order: chunks of CHUNK in
    parallel on a GPU (serially on a CPU, or where ``serial``), then the chunk sums serially (call at kernel level, after the
    loop that fills part; part2 holds at least ceil(n / CHUNK) entries). The order, and so
    the result, is the same either way."""
    nch = (n + CHUNK - 1) // CHUNK
    ti.loop_config(serialize=ti.static(backend.small_loops_serial(serial)))
    for c in range(nch):
        part2[c] = block_sum(part, c, n)
    total = part2[0] * 0.0
    ti.loop_config(serialize=True)
    for c in range(nch):
        total += part2[c]
    return total


@ti.kernel
def _zero3(a: ti.types.ndarray(ndim=3)):
    for i, j in ti.ndrange(a.shape[0], a.shape[1]):
        for k in range(a.shape[2]):
            a[i, j, k] = 0


@ti.kernel
def _zero4(a: ti.types.ndarray(ndim=4)):
    for c, i, j in ti.ndrange(a.shape[0], a.shape[1], a.shape[2]):
        for k in range(a.shape[3]):
            a[c, i, j, k] = 0


def zero(a) -> None:
    """a = 0 (a 3-D or 4-D ndarray, scalar or vector elements; else ``a.fill(0)``), a row
    at a time. Taichi's own fill loops over every element's index tuple, two integer
    divisions each, and for f64 and vector elements through a generic kernel: on this
    project's VM it took 2.1 ms for a 24 x 24 x 44 array of 3-vectors and 0.6 ms for f64
    scalars, this 0.23 and 0.12 ms. Scalar i32 arrays go to ``fill`` too: on a CPU or
    with CUDA Taichi clears 32-bit scalars without a kernel (one kernel fewer to build at
    the start)."""
    nd = len(a.shape)
    if a.dtype == ti.i32 and not hasattr(a, "n"):
        a.fill(0)
    elif nd == 3:
        _zero3(a)
    elif nd == 4:
        _zero4(a)
    else:
        a.fill(0)
