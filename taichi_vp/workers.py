"""Workers: one kernel whose tasks run the stages of a loop together on Taichi's CPU pool.

A CG iteration is about ten stages (each stencil stage needs its neighbours' values from the
stage before), and at the paper's sizes each stage is 20-60 us of work on one thread: less
than the 40-100 us Taichi's CPU pool takes to start a parallel loop and wait for it
(docs/bench_threads.md). So the loop is not a sequence of parallel loops but one kernel
whose ``workers`` tasks (one outermost loop, see :func:`is_worker`) each run every stage
over their share of the indices, and meet between stages on counters in ``ctl``:

* stage ``s`` is split into ``workers`` chunks; a worker takes chunk ``c`` of stage ``s``
  by raising ``ctl[CLAIM + c]`` to ``s + 1`` (:func:`claim`: ``atomic_max``, so one worker
  wins), its own chunk first and then any chunk nobody has taken, and counts it in
  ``ctl[DONE]`` when done;
* before stage ``s`` a worker waits until ``ctl[DONE]`` reaches ``s * workers``
  (:func:`wait_done`), that is until every chunk of the stages before is done.

A worker never waits for a chunk nobody holds: the chunks of a stage are taken by whoever
gets there, so one worker alone does all of them (Taichi may run the tasks one after the
other: on a one-thread pool, or where its scheduler puts both on one thread) and the loop
cannot deadlock. It waits only for a chunk another worker is doing. Each chunk writes only
its own indices, and sums are taken in fixed chunks of :data:`CHUNK` and then in order, so
the results are bit-identical however the chunks fall. A worker that waits past a bound (a
bug, not a slow machine: about a minute) sets ``ctl[ERROR]`` and ``ctl[STOP]`` and leaves.
"""

import taichi as ti

from .reductions import CHUNK

MAX_WORKERS = 8
# ctl's entries: chunks done, stop (loop over), error (a wait ran past its bound), claims
DONE, STOP, ERROR, CLAIM = 0, 1, 2, 3
N_CTL = CLAIM + MAX_WORKERS
# iterations of the outermost loop per worker: Taichi's CPU pool runs a loop of 512
# iterations or fewer on one thread, and hands blocks of up to 512 to its threads
BLOCK = 512
SPIN_LIMIT = 2_000_000_000


def ctl_array():
    """The counters of a worker loop (reset with ``fill(0)`` before each launch)."""
    return ti.ndarray(ti.i32, N_CTL)


def check_workers(workers: int) -> int:
    workers = int(workers)
    if not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"workers must be 1 to {MAX_WORKERS}, got {workers}")
    return workers


@ti.func
def is_worker(w):
    """Whether iteration w of the kernel's outermost loop ``for w in range(workers *
    BLOCK)`` is a worker (worker w // BLOCK); the other iterations do nothing."""
    return w % BLOCK == 0


@ti.func
def wait_done(ctl: ti.template(), target):
    """Spin until ctl[DONE] >= target or ctl[STOP] is set (the loop is over: the caller
    reads it next); past the bound set ctl[ERROR] and ctl[STOP] (and return False)."""
    ok = True
    spins = 0
    while ti.atomic_add(ctl[DONE], 0) < target:
        spins += 1
        if spins % 1024 == 0 and stopped(ctl):
            break
        if spins >= SPIN_LIMIT:
            ti.atomic_max(ctl[ERROR], 1)
            ti.atomic_max(ctl[STOP], 1)
            ok = False
            break
    return ok


@ti.func
def claim(ctl: ti.template(), c, s):
    """Take chunk c of stage s, if nobody has (one worker of those that ask wins)."""
    return ti.atomic_max(ctl[CLAIM + c], s + 1) < s + 1


@ti.func
def finish(ctl: ti.template()):
    """Count a chunk as done (after its writes)."""
    ti.atomic_add(ctl[DONE], 1)


@ti.func
def stopped(ctl: ti.template()):
    return ti.atomic_add(ctl[STOP], 0) != 0


@ti.func
def stop(ctl: ti.template()):
    ti.atomic_max(ctl[STOP], 1)


@ti.func
def split(c, workers, m):
    """Chunk c of workers of the range [0, m)."""
    return c * m // workers, (c + 1) * m // workers


@ti.func
def listed_blocks(c, workers, n):
    """Chunk c of workers of the listed indices [0, n), in whole sum blocks of CHUNK
    (the blocks of :func:`taichi_vp.reductions.sum_listed`): (first block, end block)."""
    return split(c, workers, (n + CHUNK - 1) // CHUNK)


@ti.func
def sum_blocks(part2: ti.template(), n):
    """The sum of the block sums part2[0 .. ceil(n / CHUNK)), in order (as sum_listed)."""
    total = part2[0] * 0.0
    for c in range((n + CHUNK - 1) // CHUNK):
        total += part2[c]
    return total
