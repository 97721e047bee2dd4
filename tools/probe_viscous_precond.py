"""Which preconditioner would make the CG count independent of the grid: a model problem.

    python tools/probe_viscous_precond.py --n 8 16 32 --V 1 10 50

The Newton matrix of the stress solve for a Newtonian fluid, ``H = dt B M^-1 B^T + C``, on a
periodic MAC grid of n^3 cells, all fluid (rho = 1, mu = 1, h = 1/n, dt = V h^2: V is the
viscous number ``mubar dt / (rho h^2)`` of docs/performance.md). Stresses as in METHOD.md
(normal stresses at the cells, shear stresses on the edges); ``C = Q / mu`` on a cell's
normal stresses (no curvature along the pressure) and ``1 / mu`` on an edge. CG to 1e-8
from a random right-hand side (its constant pressure removed: the periodic box's null
space), counted for

With ``--rigid`` a ball of cells is ten times as viscous (C = 0.1 / mu there: the solver's
curvature floor in a Bingham fluid's rigid cells); an edge's curvature is the mean of 1/mu
over its four cells.

* ``jacobi``: the diagonal of H (what the solver does by default);
* ``woodbury k``: ``P = H + eps_p E E^T`` with ``eps_p = k / mu`` (a pressure curvature),
  inverted exactly by the Woodbury identity in velocity space,
  ``P^-1 = C_e^-1 - C_e^-1 B (M/dt + B^T C_e^-1 B)^-1 B^T C_e^-1``, the middle solve by CG
  to 1e-11 (``inner k``: its mean iterations). A multigrid V-cycle on that velocity
  operator (an implicit-viscosity operator with a grad-div term of weight 1 / eps_p) is
  what would replace the inner CG in the solver.

A model, not the solver: no free surface, no walls, no fraction weights, no rigid cells.
"""
import numpy as np

R = np.roll


def strain(u, v, w, h):
    """B u: cell normal strains and edge 2 e_ab (index conventions: face i is the low face
    of cell i; edge at node index i is between cells i-1 and i)."""
    exx = (R(u, -1, 0) - u) / h
    eyy = (R(v, -1, 1) - v) / h
    ezz = (R(w, -1, 2) - w) / h
    gxy = (u - R(u, 1, 1)) / h + (v - R(v, 1, 0)) / h
    gxz = (u - R(u, 1, 2)) / h + (w - R(w, 1, 0)) / h
    gyz = (v - R(v, 1, 2)) / h + (w - R(w, 1, 1)) / h
    return np.stack([exx, eyy, ezz, gxy, gxz, gyz])


def div(s, h):
    """B^T s (the adjoint of strain)."""
    sxx, syy, szz, sxy, sxz, syz = s
    u = (R(sxx, 1, 0) - sxx) / h + (sxy - R(sxy, -1, 1)) / h + (sxz - R(sxz, -1, 2)) / h
    v = (R(syy, 1, 1) - syy) / h + (sxy - R(sxy, -1, 0)) / h + (syz - R(syz, -1, 2)) / h
    w = (R(szz, 1, 2) - szz) / h + (sxz - R(sxz, -1, 0)) / h + (syz - R(syz, -1, 1)) / h
    return u, v, w


def edge_inverse(inv_mu):
    """The curvature of each edge family: the mean of 1/mu over the edge's four cells."""
    out = []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        m = inv_mu + R(inv_mu, 1, a)
        out.append(0.25 * (m + R(m, 1, b)))
    return np.stack(out)


def Cmul(s, mu_c):
    """C s: Q / mu_c on a cell's normal stresses, the edge curvature on an edge."""
    out = np.empty_like(s)
    a, b, c = s[0], s[1], s[2]
    out[0] = (2 * a - b - c) / (6 * mu_c)
    out[1] = (2 * b - a - c) / (6 * mu_c)
    out[2] = (2 * c - a - b) / (6 * mu_c)
    out[3:] = s[3:] * edge_inverse(1.0 / mu_c)
    return out


def pressure(s):
    return (s[0] + s[1] + s[2]) / 3.0


def cg(A, b, M=None, tol=1e-8, maxit=5000, dot=None):
    dot = dot or (lambda x, y: float((x * y).sum()))
    x = np.zeros_like(b)
    r = b.copy()
    z = M(r) if M else r
    p = z.copy()
    rz = dot(r, z)
    nb = np.sqrt(dot(b, b))
    for it in range(1, maxit + 1):
        Ap = A(p)
        a = rz / dot(p, Ap)
        x += a * p
        r -= a * Ap
        if np.sqrt(dot(r, r)) <= tol * nb:
            return x, it
        z = M(r) if M else r
        rz2 = dot(r, z)
        p = z + (rz2 / rz) * p
        rz = rz2
    return x, maxit


def run(n, V, rigid=False, mu=1.0, rho=1.0):
    h = 1.0 / n
    dt = V * rho * h * h / mu
    mu_c = np.full((n, n, n), mu)
    if rigid:
        # a ball of "rigid" cells: the solver's curvature floor 0.1/mu there (10 mu)
        x = (np.arange(n) + 0.5) * h - 0.5
        X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
        mu_c[X * X + Y * Y + Z * Z < 0.3 ** 2] = 10.0 * mu

    def H(s):
        u, v, w = div(s, h)
        return dt / rho * strain(u, v, w, h) + Cmul(s, mu_c)

    rng = np.random.default_rng(1)
    g = rng.standard_normal((6, n, n, n))
    # remove the null space: a constant pressure (periodic box)
    g[:3] -= pressure(g).mean()
    res = {}
    # Jacobi: diag of H; B M^-1 B^T diag: normal 2 dt/(rho h^2), edge 4 dt/(rho h^2)
    dK = np.array([2, 2, 2, 4, 4, 4.0])[:, None, None, None] * dt / (rho * h * h)
    dC = np.concatenate([np.stack([1.0 / (3.0 * mu_c)] * 3), edge_inverse(1.0 / mu_c)])
    d = dK + dC
    _, res["jacobi"] = cg(H, g, lambda r: r / d)

    # Woodbury with eps_p: P = H + eps_p * (pressure part), exact inner solve
    for kappa in (1.0, 0.1):
        eps = kappa / mu
        edge_mu = 1.0 / edge_inverse(1.0 / mu_c)

        def Cinv(s):
            # C_e = C + eps E E^T, E = (1,1,1)/sqrt 3: on a cell's normal stresses 2 mu_c on
            # the deviator and 1/eps along E (E E^T s = the mean times (1,1,1))
            p = pressure(s)
            out = np.empty_like(s)
            for c in range(3):
                out[c] = 2 * mu_c * (s[c] - p) + p / eps
            out[3:] = edge_mu * s[3:]
            return out

        def A(uvw):
            u, v, w = uvw
            s = Cinv(np.stack(strain(u, v, w, h)))
            du, dv, dw = div(s, h)
            return np.stack([rho / dt * u + du, rho / dt * v + dv, rho / dt * w + dw])

        inner = []

        def P(r):
            cr = Cinv(r)
            bt = np.stack(div(cr, h))
            x, its = cg(A, bt, tol=1e-11, maxit=20000)
            inner.append(its)
            return cr - Cinv(strain(x[0], x[1], x[2], h))
        _, res[f"woodbury k={kappa}"] = cg(H, g, P)
        res[f"inner k={kappa}"] = int(np.mean(inner))
    return res


def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--V", type=float, nargs="+", default=[1.0, 10.0, 50.0])
    ap.add_argument("--rigid", action="store_true",
                    help="a ball of cells (radius 0.3 of the box) ten times as viscous: the "
                         "curvature floor of a Bingham fluid's rigid cells")
    args = ap.parse_args(argv)
    rows = []
    for V in args.V:
        for n in args.n:
            r = run(n, V, args.rigid)
            rows.append((V, n, r))
            print(V, n, r, flush=True)
    keys = list(rows[0][2])
    print("\n| V | n | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for V, n, r in rows:
        print(f"| {V:g} | {n} | " + " | ".join(str(r[k]) for k in keys) + " |")


if __name__ == "__main__":
    main()
