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
convergence change nothing). Sums are taken in a fixed order, so CPU runs stay
bit-reproducible.
"""

import taichi as ti

from . import backend
from . import operators as ops
from .reductions import CHUNK, sum_listed

# the scalars the CG loop keeps on the device
RZ, BETA, ALPHA, RR, STATE, ITS, PAP = range(7)
N_SCALARS = 8
# listed indices from which the CG loops run in parallel on a CPU (see PCG.parallel_min)
PARALLEL_MIN = 30000
# STATE values
RUNNING, CONVERGED, BREAKDOWN, CAPPED = 0, 1, 2, 3


class PCG:
    """Work arrays of the CG loop, allocated once for a grid's storage shape."""

    def __init__(self, storage, real):
        size = storage[0] * storage[1] * storage[2]
        v6 = lambda: ti.Vector.ndarray(6, real, storage)  # noqa: E731
        self.r, self.z, self.p, self.hp = v6(), v6(), v6(), v6()  # residual, P^-1 r, search, H p
        self.part = ti.ndarray(real, size)                 # per listed index partial sums
        self.part2 = ti.ndarray(real, size // CHUNK + 1)   # chunk sums
        self.scal = ti.ndarray(real, N_SCALARS)            # see RZ .. PAP
        self.check_every = 4      # CG iterations between reads of the device scalars
        # listed indices below which the CG kernel runs on one thread: on the 2-core test VM
        # a parallel loop costs ~55 us to dispatch, more than its work at the slump's size
        self.parallel_min = PARALLEL_MIN if backend.current()["device"] in ("x64", "arm64") \
            else 0
        self.last_state = RUNNING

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
        _cg_init(act, n, grad, self.r, self.p, d, self.scal)
        diagonal = getattr(precond, "diagonal", None)
        fused = diagonal is not None
        pinv = diagonal if fused else self.z
        launched = 0
        while True:
            batch = min(self.check_every, max_its - launched)
            for _ in range(batch):
                if not fused:
                    precond.apply(self.r, self.z)
                _cg_iteration(act, n, pinv, self.r, self.z, self.p, self.hp, d, self.part,
                              self.part2, self.scal, atol, max_its, *hessian_args, fused,
                              n < self.parallel_min)
            launched += batch
            s = self.scal.to_numpy()
            state, its = int(s[STATE]), int(s[ITS])
            if state != RUNNING or launched >= max_its:
                break
        self.last_state = state
        if state == BREAKDOWN:
            return its, its > 0
        return its, state == CONVERGED


@ti.kernel
def _cg_init(act: ti.types.ndarray(), n: ti.i32, grad: ti.types.ndarray(),
             r: ti.types.ndarray(), p: ti.types.ndarray(), d: ti.types.ndarray(),
             scal: ti.types.ndarray()):
    """r = -grad, p = 0, d = 0 on the listed indices; the scalars to their start."""
    for k in range(n):
        I = act[k]
        r[I] = -grad[I]
        p[I] = p[I] * 0.0
        d[I] = d[I] * 0.0
    for i in range(scal.shape[0]):
        scal[i] = 0.0
    scal[RZ] = 1.0


@ti.kernel
def _cg_iteration(act: ti.types.ndarray(), n: ti.i32, pinv: ti.types.ndarray(),
                  r: ti.types.ndarray(), z: ti.types.ndarray(), p: ti.types.ndarray(),
                  hp: ti.types.ndarray(), d: ti.types.ndarray(), part: ti.types.ndarray(),
                  part2: ti.types.ndarray(), scal: ti.types.ndarray(), atol: float,
                  max_its: ti.i32, sig: ti.types.ndarray(), coef: ti.types.ndarray(),
                  ws: ti.types.ndarray(), wf: ti.types.ndarray(), diag_b: ti.types.ndarray(),
                  tv: ti.types.ndarray(), tv2: ti.types.ndarray(), walls: ops.walls_t,
                  inv_h: float, sdt: float, eps: float, periodic: ti.template(),
                  fused: ti.template(), serial: ti.template()):
    """One PCG iteration while scal[STATE] is RUNNING (else nothing changes):
    z = P^-1 r (here if ``fused``: z = pinv r; else the preconditioner's launch did it),
    beta = r.z / r.z_old, p = z + beta p, Hp, alpha = r.z / p.Hp, d += alpha p,
    r -= alpha Hp, and the state from |r| against atol and the iteration cap."""
    ti.loop_config(serialize=serial)
    for k in range(n):
        if scal[STATE] == RUNNING:
            I = act[k]
            if ti.static(fused):
                z[I] = pinv[I] * r[I]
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
    pap = ops.hessian_stages(act, n, p, sig, coef, ws, wf, diag_b, tv, tv2, hp, part, part2,
                             walls, inv_h, sdt, eps, periodic, serial)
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
            part[k] = (rk * rk).sum()
    rr = sum_listed(part, part2, n, serial)
    if scal[STATE] == RUNNING:
        scal[RR] = rr
        scal[ITS] += 1.0
        if ti.sqrt(rr) <= atol:
            scal[STATE] = CONVERGED
        elif scal[ITS] >= max_its:
            scal[STATE] = CAPPED
