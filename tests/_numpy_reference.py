"""An independent plain NumPy/SciPy implementation of the wheel-force model (MODEL.md).

It shares no code with terrajax: the bottom integrals use `scipy.integrate.quad` (adaptive),
and the sidewall earth pressure solves the trial wedge's force balance as a 2×2 linear system
(instead of the library's closed form) and optimises µ with `scipy.optimize.minimize_scalar`.
Soil parameters are passed as a plain dict of floats.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad
from scipy.optimize import minimize_scalar


#: The regularisation of |v| that the library documents (README, "Deviations from MODEL.md").
SLIP_SPEED_EPS = 1e-2


def soil_dict(soil):
    """Plain floats from a terrajax.Soil (the only contact with the library)."""
    return {name: np.asarray(getattr(soil, name), dtype=float).tolist()
            for name in ("c", "phi", "rho", "kc", "kphi", "n", "a0", "a1", "k", "ca", "delta",
                         "lam", "gravity")}


def _lam(p, s):
    return sum(coef * s**i for i, coef in enumerate(p["lam"]))


def _bottom(p, r, b, hc, s, beta, gamma, tol):
    t = math.tan(gamma)
    half = b / 2
    # contact interval where hc + y t > 0
    if t > 0:
        y_lo, y_hi = max(-half, min(half, -hc / t)), half
    elif t < 0:
        y_lo, y_hi = -half, min(half, max(-half, -hc / t))
    else:
        y_lo, y_hi = (-half, half) if hc > 0 else (0.0, 0.0)
    be = y_hi - y_lo
    if be <= 0:
        return np.zeros(3)
    lam = _lam(p, s)
    h_max = hc + half * abs(t)
    lc = r * (math.sin(math.acos(1 - h_max / r)) + math.sin(math.acos(1 - lam * h_max / r)))
    lw = min(lc, be)
    big_k = p["c"] * p["kc"] + p["rho"] * p["gravity"] * lw * p["kphi"]

    def slice_integrands(y, comp):
        h = hc + y * t
        if h <= 0:
            return 0.0
        tf = math.acos(1 - h / r)
        tr = -math.acos(1 - lam * h / r)
        tm = (p["a0"] + p["a1"] * s) * tf

        def f(theta):
            if theta >= tm:
                th_eq = theta
            else:
                th_eq = tf - (theta - tr) * (tf - tm) / (tm - tr)
            x = max(math.cos(th_eq) - math.cos(tf), 0.0)
            sigma = big_k * (r / lw) ** p["n"] * x ** p["n"]
            jt = r * ((tf - theta) - (1 - s) * (math.sin(tf) - math.sin(theta)))
            jl = -r * (1 - s) * (tf - theta) * math.tan(beta)
            j = math.hypot(jt, jl)
            tau = (p["c"] + sigma * math.tan(p["phi"])) * (1 - math.exp(-j / p["k"]))
            vt = 1 - (1 - s) * math.cos(theta)
            vl = -(1 - s) * math.tan(beta)
            v = math.sqrt(vt * vt + vl * vl + SLIP_SPEED_EPS**2)
            taut, taul = tau * vt / v, tau * vl / v
            if comp == 0:
                return r * (taut * math.cos(theta) - sigma * math.sin(theta))
            if comp == 1:
                return r * taul
            return r * (taut * math.sin(theta) + sigma * math.cos(theta))

        a = quad(f, tr, tm, epsabs=tol, epsrel=tol, limit=200)[0]
        c = quad(f, tm, tf, epsabs=tol, epsrel=tol, limit=200)[0]
        return a + c

    return np.array([quad(slice_integrands, y_lo, y_hi, args=(comp,), epsabs=tol, epsrel=tol,
                          limit=200)[0] for comp in range(3)])


def wedge_normal_force(p, depth, wall, surf, mu, passive, pile):
    """Wall-normal force of a trial wedge from its 2×2 force balance (per metre of wall)."""
    # Wall foot at the origin, soil on +x; the face rises along (-sin wall, cos wall).
    top = np.array([-depth * math.tan(wall), depth])
    e_mu = np.array([math.cos(mu), math.sin(mu)])
    e_surf = np.array([math.cos(surf), math.sin(surf)])
    # exit point of the failure plane on the surface: u e_mu = top + t e_surf
    u, t_surf = np.linalg.solve(np.column_stack([e_mu, -e_surf]), top)
    if u <= 0 or t_surf <= 0:
        return math.nan
    exit_pt = u * e_mu
    area = 0.5 * abs(top[0] * exit_pt[1] - top[1] * exit_pt[0])
    if pile:
        e_wall = np.array([-math.sin(wall), math.cos(wall)])
        e_repose = np.array([-math.cos(p["phi"]), math.sin(p["phi"])])
        v, w = np.linalg.solve(np.column_stack([e_repose, -e_wall]), top - exit_pt)
        apex = top + w * e_wall
        d1, d2 = exit_pt - top, apex - top
        area += 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    weight = p["rho"] * p["gravity"] * area
    wall_len = depth / math.cos(wall)
    plane_len = u
    sgn = 1.0 if passive else -1.0
    n_wall = np.array([math.cos(wall), math.sin(wall)])
    down_wall = np.array([math.sin(wall), -math.cos(wall)])
    n_plane = np.array([-math.sin(mu), math.cos(mu)])
    tan_d, tan_f = math.tan(p["delta"]), math.tan(p["phi"])
    # unknowns N_w, N_f; known: weight, cohesion and adhesion
    a = np.column_stack([n_wall + sgn * tan_d * down_wall, n_plane - sgn * tan_f * e_mu])
    rhs = (np.array([0.0, weight]) - sgn * p["ca"] * wall_len * down_wall
           + sgn * p["c"] * plane_len * e_mu)
    n_w, n_f = np.linalg.solve(a, rhs)
    if n_f < 0:
        return math.nan
    return n_w / math.cos(p["delta"])


def wall_pressure(p, depth, wall, surf, passive, pile):
    if depth <= 0:
        return 0.0
    lo, hi = surf + 1e-7, math.pi / 2 + min(wall, 0.0) - 1e-7
    grid = np.linspace(lo, hi, 400)
    vals = np.array([wedge_normal_force(p, depth, wall, surf, m, passive, pile) for m in grid])
    ok = np.isfinite(vals) & (vals > 0 if passive else np.isfinite(vals))
    if not np.any(ok):
        # No trial wedge with compressive contact on its failure plane: cohesion holds the
        # soil up (active side), nothing pushes on the wall.
        return 0.0
    if passive:
        # keep the branch before the first sign change of the denominator
        i = int(np.nanargmin(np.where(ok, vals, np.inf)))
        sign = 1.0
    else:
        i = int(np.nanargmax(np.where(ok, vals, -np.inf)))
        sign = -1.0
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = minimize_scalar(lambda m: sign * wedge_normal_force(p, depth, wall, surf, m, passive,
                                                             pile),
                          bounds=(a, b), method="bounded", options={"xatol": 1e-11})
    value = sign * res.fun
    return value if passive else max(value, 0.0)


def _face(p, r, edge, wall, surf, passive, n_nodes=40):
    if edge <= 0:
        return 0.0
    tff = math.acos(1 - edge / r)
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    total = 0.0
    for xi, wi in zip(x, w):
        theta = tff * xi
        depth = r * (math.cos(theta) - math.cos(tff)) * math.cos(wall)
        total += tff * wi * wall_pressure(p, depth, wall, surf, passive, passive) \
            * r * math.cos(theta)
    return total


def wheel_forces(p, r, b, hc, s, beta, gamma, alpha, tol=1e-10):
    """(Fx, Fy, Fz) [N]: bottom + sidewall, straight from MODEL.md."""
    bottom = _bottom(p, r, b, hc, s, beta, gamma, tol)
    t = math.tan(gamma)
    eps = alpha - gamma  # wheel plane tilt from vertical, top leaning downhill when > 0
    down_edge, up_edge = hc - b / 2 * t, hc + b / 2 * t
    down_passive = beta < 0
    f_down = _face(p, r, down_edge, -eps, -alpha, down_passive)
    f_up = _face(p, r, up_edge, eps, alpha, not down_passive)
    fs = (f_down - f_up) if down_passive else (f_up - f_down)
    d = p["delta"]
    side = np.array([-fs * math.sin(d) * abs(math.sin(beta)), -fs * math.cos(d) * math.sin(beta),
                     fs * math.sin(d)])
    return bottom + side
