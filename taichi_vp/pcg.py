"""Preconditioned conjugate gradients for the Newton systems of the stress solve.

``PCG.solve`` solves ``(Hess Phi + eps diag) d = -grad Phi`` on the listed storage indices
(:meth:`StressSolver._list_indices`) to ``|residual| <= atol``. The Hessian is applied
matrix-free by the stages of :func:`operators.hessian_stages`; the preconditioner is an
object with two methods (see :mod:`taichi_vp.precond`):

* ``setup(solver)``: build what it needs from the solver's current coefficients;
* ``apply(r, z)``: ``z = P^-1 r`` on the listed indices, as one kernel launch; a
  preconditioner whose ``diagonal`` attribute is an array (Jacobi) is applied inside the CG
  kernel instead, with no launch of its own.

One CG iteration is one kernel launch (plus the preconditioner's): the product, the sums,
alpha, beta and the updates are stages of one kernel, the scalars stay on the device, and
the host reads them back every ``check_every`` iterations (iterations launched after
convergence leave d, r and the scalars as they are; only scratch arrays are rewritten). With a diagonal preconditioner ``z = P^-1 r`` and ``r.z`` are
taken in the update stage and ``UNROLL`` iterations run per launch. Sums are taken in a
fixed order, so CPU runs stay bit-reproducible.
"""

import taichi as ti

from . import backend
from . import operators as ops
from .reductions import CHUNK, sum_listed

# the scalars the CG loop keeps on the device
RZ, BETA, ALPHA, RR, STATE, ITS, PAP, RZ_NEXT = range(8)
N_SCALARS = 8
# listed indices from which the CG loops run in parallel on a CPU of more than two threads
# (see parallel_min); with two threads or fewer they never do
PARALLEL_MIN = 30000
NEVER = 2 ** 31 - 1
# CG iterations per launch with a diagonal preconditioner (the kernel holds their stages)
UNROLL = 2
# STATE values
RUNNING, CONVERGED, BREAKDOWN, CAPPED = 0, 1, 2, 3


def parallel_min() -> int:
    """Listed indices below which the CG kernel and the Newton loop's listed kernels run on
    one thread. On a GPU: 0 (always parallel). On a CPU of two threads or fewer: never
    parallel. On this project's 2-core VM the 128^3 slump to 0.1 s (34,603 listed indices)
    took 174, 181 and 168 s with them on one thread, and 245, 176 and 200 s with them in
    parallel (docs/performance.md): no faster when the machine was quiet, much slower when
    it was not, since a parallel loop costs 40-100 us to hand to the thread pool whatever its
    size (docs/bench_threads.md). On more threads: PARALLEL_MIN, an estimate (not measured)."""
    if not backend.on_cpu():
        return 0
    return NEVER if backend.cpu_threads() <= 2 else PARALLEL_MIN


class PCG:
    """Work arrays of the CG loop, allocated once for a grid's storage shape."""

    def __init__(self, storage, real):
        size = storage[0] * storage[1] * storage[2]
        v6 = lambda: ti.Vector.ndarray(6, real, storage)  # noqa: E731
        self.r, self.z, self.p, self.hp = v6(), v6(), v6(), v6()  # residual, P^-1 r, search, H p
        self.part = ti.ndarray(real, size)                 # per listed index partial sums
        self.part2 = ti.ndarray(real, size // CHUNK + 1)   # chunk sums
        self.part_v = ti.Vector.ndarray(2, real, size)     # (r.r, r.z) partial sums
        self.part2_v = ti.Vector.ndarray(2, real, size // CHUNK + 1)
        self.scal = ti.ndarray(real, N_SCALARS)            # see RZ .. RZ_NEXT
        self.check_every = 4      # CG iterations between reads of the device scalars
        self.parallel_min = parallel_min()

    def clear(self) -> None:
        """Zero the vectors (off the listed indices they must stay 0)."""
        for a in (self.r, self.z, self.p, self.hp):
            a.fill(0)

    def solve(self, act, n: int, hessian_args, precond, grad, d, atol: float, max_its: int):
        """d = approximately -(Hess Phi)^-1 grad (d must be 0 on entry); returns
        (iterations, ok). ok: converged, or broke down after at least one iteration (a
        direction of negative or zero curvature was met; d is the last good iterate).
        act, n: the listed indices; hessian_args: the operator's arguments of the product
        (StressSolver.hessian_args)."""
        diagonal = getattr(precond, "diagonal", None)
        fused = diagonal is not None
        pinv = diagonal if fused else self.z
        serial = n < self.parallel_min
        _cg_init(act, n, grad, pinv, self.r, self.z, self.p, d, self.part, self.part2,
                 self.scal, fused, serial)
        per_launch = UNROLL if fused else 1
        launched = 0
        while True:
            batch = -(-min(self.check_every, max_its - launched) // per_launch)
            for _ in range(batch):
                if not fused:
                    precond.apply(self.r, self.z)
                _cg_iteration(act, n, pinv, self.r, self.z, self.p, self.hp, d, self.part,
                              self.part2, self.part_v, self.part2_v, self.scal, atol,
                              max_its, *hessian_args, fused, serial, per_launch)
            launched += batch * per_launch
            s = self.scal.to_numpy()
            state, its = int(s[STATE]), int(s[ITS])
            if state != RUNNING or launched >= max_its:
                break
        if state == BREAKDOWN:
            return its, its > 0
        return its, state == CONVERGED


@ti.kernel
def _cg_init(act: ti.types.ndarray(), n: ti.i32, grad: ti.types.ndarray(),
             pinv: ti.types.ndarray(), r: ti.types.ndarray(), z: ti.types.ndarray(),
             p: ti.types.ndarray(), d: ti.types.ndarray(), part: ti.types.ndarray(),
             part2: ti.types.ndarray(), scal: ti.types.ndarray(), fused: ti.template(),
             serial: ti.template()):
    """r = -grad, p = 0, d = 0 on the listed indices, the scalars to their start; if fused,
    z = pinv r and its r.z for the first iteration."""
    ti.loop_config(serialize=serial)
    for k in range(n):
        I = act[k]
        rk = -grad[I]
        r[I] = rk
        p[I] = p[I] * 0.0
        d[I] = d[I] * 0.0
        if ti.static(fused):
            zk = pinv[I] * rk
            z[I] = zk
            part[k] = (rk * zk).sum()
    rz = 0.0
    if ti.static(fused):
        rz = sum_listed(part, part2, n, serial)
    ti.loop_config(serialize=True)
    for i in range(scal.shape[0]):
        scal[i] = 0.0
    scal[RZ] = 1.0
    scal[RZ_NEXT] = rz


@ti.kernel
def _cg_iteration(act: ti.types.ndarray(), n: ti.i32, pinv: ti.types.ndarray(),
                  r: ti.types.ndarray(), z: ti.types.ndarray(), p: ti.types.ndarray(),
                  hp: ti.types.ndarray(), d: ti.types.ndarray(), part: ti.types.ndarray(),
                  part2: ti.types.ndarray(), part_v: ti.types.ndarray(),
                  part2_v: ti.types.ndarray(), scal: ti.types.ndarray(), atol: float,
                  max_its: ti.i32, sig: ti.types.ndarray(), coef: ti.types.ndarray(),
                  ws: ti.types.ndarray(), wf: ti.types.ndarray(), diag_b: ti.types.ndarray(),
                  tv: ti.types.ndarray(), tv2: ti.types.ndarray(), walls: ops.walls_t,
                  inv_h: float, sdt: float, eps: float, periodic: ti.template(),
                  fused: ti.template(), serial: ti.template(), unroll: ti.template()):
    """PCG iterations (``unroll`` of them: UNROLL if fused, else one) while scal[STATE] is RUNNING (else nothing
    changes): beta = r.z / r.z_old, p = z + beta p, Hp, alpha = r.z / p.Hp, d += alpha p,
    r -= alpha Hp, and the state from |r| against atol and the iteration cap. z = P^-1 r:
    if ``fused``, z = pinv r in the update stage (with the next r.z); else the
    preconditioner's own launch made z before this one."""
    for _u in ti.static(range(unroll)):
        rz = 0.0
        if ti.static(fused):
            rz = scal[RZ_NEXT]
        else:
            ti.loop_config(serialize=serial)
            for k in range(n):
                if scal[STATE] == RUNNING:
                    I = act[k]
                    part[k] = (r[I] * z[I]).sum()
            rz = sum_listed(part, part2, n, serial)
        if scal[STATE] == RUNNING:
            scal[BETA] = ti.select(scal[ITS] > 0.0, rz / scal[RZ], 0.0)
            scal[RZ] = rz
        ti.loop_config(serialize=serial)
        for k in range(n):
            if scal[STATE] == RUNNING:
                I = act[k]
                p[I] = z[I] + scal[BETA] * p[I]
        pap = ops.hessian_stages(act, n, p, sig, coef, ws, wf, diag_b, tv, tv2, hp, part,
                                 part2, walls, inv_h, sdt, eps, periodic, serial)
        if scal[STATE] == RUNNING:
            scal[PAP] = pap
            if pap > 0.0:
                scal[ALPHA] = scal[RZ] / pap
            else:
                scal[STATE] = BREAKDOWN
        ti.loop_config(serialize=serial)
        for k in range(n):
            if scal[STATE] == RUNNING:
                I = act[k]
                a = scal[ALPHA]
                d[I] += a * p[I]
                rk = r[I] - a * hp[I]
                r[I] = rk
                rzk = 0.0 * a
                if ti.static(fused):
                    zk = pinv[I] * rk
                    z[I] = zk
                    rzk = (rk * zk).sum()
                part_v[k] = ti.Vector([(rk * rk).sum(), rzk])
        sums = sum_listed(part_v, part2_v, n, serial)
        if scal[STATE] == RUNNING:
            scal[RR] = sums[0]
            scal[RZ_NEXT] = sums[1]
            scal[ITS] += 1.0
            if ti.sqrt(sums[0]) <= atol:
                scal[STATE] = CONVERGED
            elif scal[ITS] >= max_its:
                scal[STATE] = CAPPED
