"""An independent plain NumPy/SciPy implementation of the wheel-force model (docs/model.md).

It shares no code with terrajax: the bottom integrals use `scipy.integrate.quad` (adaptive),
and the sidewall earth pressure solves the trial wedge's force balance as a 2×2 linear system
(instead of the library's closed form) and optimises µ with `scipy.optimize.minimize_scalar`.
Soil parameters are passed as a plain dict of floats.

The shear direction is docs/model.md's as written, **unregularised** (Eq. 20–23): (vjt, vjl)/|v|,
a sign function where |v| = 0. The integrals are split where the direction jumps (vjt = 0 at
θ = ±acos(1/(1 − s)) when s < 0 and β = 0) and at θ = 0, where |v| is smallest, so the
quadrature sees only smooth pieces. The library regularises |v| (`Quadrature.slip_speed_eps`);
comparing against this reference is what bounds that change of the model.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad
from scipy.optimize import minimize_scalar


def _direction(vt, vl):
    """(vt, vl)/|v| [-], docs/model.md's unregularised shear direction; (sign vt, 0) where vl = 0
    (Eq. 20–23 as a sign function; the one point where vt = vl = 0 has measure zero)."""
    v = np.hypot(vt, vl)
    safe = np.where(v > 0, v, 1.0)
    return np.where(v > 0, vt / safe, 0.0), np.where(v > 0, vl / safe, 0.0)


def _breakpoints(s, lo, hi):
    """Angles in (lo, hi) where the shear direction changes fastest or jumps: θ = 0 and, for
    s < 0, the roots ±acos(1/(1 − s)) of vjt = 1 − (1 − s)cosθ."""
    points = [0.0]
    if s < 0:
        root = math.acos(1.0 / (1.0 - s))
        points += [-root, root]
    return [t for t in points if lo < t < hi]


def soil_dict(soil):
    """Plain floats from a terrajax.Soil (the only contact with the library)."""
    return {name: np.asarray(getattr(soil, name), dtype=float).tolist()
            for name in ("c", "phi", "rho", "kc", "kphi", "n", "a0", "a1", "k", "ca", "delta",
                         "lam", "gravity")}


def _lam(p, s):
    return sum(coef * s**i for i, coef in enumerate(p["lam"]))


def _patch(p, r, b, hc, s, t):
    """Contact interval (where hc + y·t > 0), λ, plate width lw and modulus K; None if none."""
    half = b / 2
    if t > 0:
        y_lo, y_hi = max(-half, min(half, -hc / t)), half
    elif t < 0:
        y_lo, y_hi = -half, min(half, max(-half, -hc / t))
    else:
        y_lo, y_hi = (-half, half) if hc > 0 else (0.0, 0.0)
    be = y_hi - y_lo
    if be <= 0:
        return None
    lam = _lam(p, s)
    h_max = hc + half * abs(t)
    lc = r * (math.sin(math.acos(1 - h_max / r)) + math.sin(math.acos(1 - lam * h_max / r)))
    lw = min(lc, be)
    big_k = p["c"] * p["kc"] + p["rho"] * p["gravity"] * lw * p["kphi"]
    return y_lo, y_hi, lam, lw, big_k


def _bottom(p, r, b, hc, s, beta, gamma, tol, components=3):
    """(Fxb, Fyb, Fzb) [N] by adaptive quadrature; with `components=4` also the torque
    T = r²∫∫τt dθ dy [N·m]."""
    t = math.tan(gamma)
    patch = _patch(p, r, b, hc, s, t)
    if patch is None:
        return np.zeros(components)
    y_lo, y_hi, lam, lw, big_k = patch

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
            dt, dl = _direction(vt, vl)
            taut, taul = tau * float(dt), tau * float(dl)
            if comp == 0:
                return r * (taut * math.cos(theta) - sigma * math.sin(theta))
            if comp == 1:
                return r * taul
            if comp == 3:
                return r * r * taut
            return r * (taut * math.sin(theta) + sigma * math.cos(theta))

        total = 0.0
        for lo, hi in ((tr, tm), (tm, tf)):
            points = _breakpoints(s, lo, hi)
            total += quad(f, lo, hi, epsabs=tol, epsrel=tol, limit=200,
                          points=points or None)[0]
        return total

    return np.array([quad(slice_integrands, y_lo, y_hi, args=(comp,), epsabs=tol, epsrel=tol,
                          limit=200)[0] for comp in range(components)])


def wheel_torque(p, r, b, hc, s, beta, gamma, tol=1e-10):
    """The driving torque T = r²∫∫τt dθ dy [N·m] by adaptive quadrature."""
    return float(_bottom(p, r, b, hc, s, beta, gamma, tol, components=4)[3])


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
    def objective(m):  # a trial wedge without compressive contact is not a candidate
        value = sign * wedge_normal_force(p, depth, wall, surf, m, passive, pile)
        return value if math.isfinite(value) else 1e30

    res = minimize_scalar(objective, bounds=(a, b), method="bounded", options={"xatol": 1e-11})
    value = sign * min(res.fun, objective(grid[i]))
    return value if passive else max(value, 0.0)


def _face(p, r, edge, wall, surf, passive, n_nodes=40):
    if edge <= 0:
        return 0.0
    tff = math.acos(1 - edge / r)
    x, w = np.polynomial.legendre.leggauss(n_nodes)
    total = 0.0
    for xi, wi in zip(x, w, strict=False):
        theta = tff * xi
        depth = r * (math.cos(theta) - math.cos(tff)) * math.cos(wall)
        total += tff * wi * wall_pressure(p, depth, wall, surf, passive, passive) \
            * r * math.cos(theta)
    return total


def wheel_forces(p, r, b, hc, s, beta, gamma, alpha, tol=1e-10):
    """(Fx, Fy, Fz) [N]: bottom + sidewall, straight from docs/model.md."""
    bottom = _bottom(p, r, b, hc, s, beta, gamma, tol)
    t = math.tan(gamma)
    eps = alpha - gamma  # wheel plane tilt from vertical, top leaning downhill when > 0
    down_edge, up_edge = hc - b / 2 * t, hc + b / 2 * t
    down_passive = beta < 0
    if beta == 0:  # no face moves into the soil: no resistance is mobilised
        return bottom
    f_down = _face(p, r, down_edge, -eps, -alpha, down_passive)
    f_up = _face(p, r, up_edge, eps, alpha, not down_passive)
    fs = (f_down - f_up) if down_passive else (f_up - f_down)
    d = p["delta"]
    side = np.array([-fs * math.sin(d) * abs(math.sin(beta)), -fs * math.cos(d) * math.sin(beta),
                     fs * math.sin(d)])
    return bottom + side


# --- a fast vectorised variant for equilibrium solves (fixed high-order rules, dense µ grid) ---

def _gl(n, lo, hi):
    x, w = np.polynomial.legendre.leggauss(n)
    lo, hi = np.asarray(lo, float)[..., None], np.asarray(hi, float)[..., None]
    return lo + 0.5 * (hi - lo) * (x + 1), 0.5 * (hi - lo) * w


def _bottom_fast(p, r, b, hc, s, beta, gamma, n=32, torque=False):
    """(Fxb, Fyb, Fzb) [N] with fixed Gauss rules; with `torque`, also T [N·m] (4 values)."""
    t = math.tan(gamma)
    patch = _patch(p, r, b, hc, s, t)
    if patch is None:
        return np.zeros(4 if torque else 3)
    y_lo, y_hi, lam, lw, big_k = patch
    y, wy = _gl(n, y_lo, y_hi)
    h = np.maximum(hc + y * t, 1e-15)
    tf = np.arccos(1 - h / r)
    tr = -np.arccos(1 - lam * h / r)
    tm = (p["a0"] + p["a1"] * s) * tf
    # Each slice in pieces between θr, θm, θf and the direction's breakpoints (θ = 0 and the
    # roots of vjt for s < 0), clipped to the slice: empty pieces carry zero weight.
    extra = [0.0] + ([math.acos(1.0 / (1.0 - s))] * 2 if s < 0 else [])
    if s < 0:
        extra[1] = -extra[1]
    edges = np.sort(np.column_stack([tr, tm, tf] + [np.clip(np.full_like(tf, e), tr, tf)
                                                    for e in extra]), axis=1)
    total = np.zeros(4)
    tf2, tr2, tm2 = tf[:, None], tr[:, None], tm[:, None]
    for k in range(edges.shape[1] - 1):
        th, wt = _gl(n, edges[:, k], edges[:, k + 1])
        rear = th < tm2
        th_eq = np.where(rear, tf2 - (th - tr2) * (tf2 - tm2) / (tm2 - tr2), th)
        sig = big_k * (r / lw) ** p["n"] * np.maximum(np.cos(th_eq) - np.cos(tf2), 0) ** p["n"]
        jt = r * ((tf2 - th) - (1 - s) * (np.sin(tf2) - np.sin(th)))
        jl = -r * (1 - s) * (tf2 - th) * math.tan(beta)
        tau = (p["c"] + sig * math.tan(p["phi"])) * (1 - np.exp(-np.hypot(jt, jl) / p["k"]))
        vt = 1 - (1 - s) * np.cos(th)
        vl = -(1 - s) * math.tan(beta)
        dt, dl = _direction(vt, np.full_like(vt, vl))
        taut, taul = tau * dt, tau * dl
        w = r * wy[:, None] * wt
        total += [np.sum(w * (taut * np.cos(th) - sig * np.sin(th))), np.sum(w * taul),
                  np.sum(w * (taut * np.sin(th) + sig * np.cos(th))), np.sum(w * r * taut)]
    return total if torque else total[:3]


def wheel_torque_fast(p, r, b, hc, s, beta, gamma, n=32):
    """The driving torque T = r²∫∫τt dθ dy [N·m] with fixed Gauss rules."""
    return float(_bottom_fast(p, r, b, hc, s, beta, gamma, n, torque=True)[3])


def _wedge_vectorised(p, depth, wall, surf, mu, passive, pile):
    """Wall-normal force / cos δ of trial wedges at angles `mu` (array), by Cramer's rule."""
    phi, delta = p["phi"], p["delta"]
    cw = math.cos(wall)
    gap = np.sin(mu - surf)
    plane_len = depth * math.cos(wall - surf) / (cw * gap)  # u
    t_surf = depth * np.cos(mu - wall) / (cw * gap)
    area = 0.5 * plane_len * depth * np.cos(mu - wall) / cw
    if pile:
        area = area + 0.5 * t_surf**2 * math.sin(surf + phi) * math.cos(wall - surf) / math.cos(
            wall + phi)
    weight = p["rho"] * p["gravity"] * area
    sgn = 1.0 if passive else -1.0
    a11 = math.cos(wall) + sgn * math.tan(delta) * math.sin(wall)
    a21 = math.sin(wall) - sgn * math.tan(delta) * math.cos(wall)
    a12 = -np.sin(mu) - sgn * math.tan(phi) * np.cos(mu)
    a22 = np.cos(mu) - sgn * math.tan(phi) * np.sin(mu)
    wall_len = depth / cw
    r1 = -sgn * p["ca"] * wall_len * math.sin(wall) + sgn * p["c"] * plane_len * np.cos(mu)
    r2 = weight + sgn * p["ca"] * wall_len * math.cos(wall) + sgn * p["c"] * plane_len * np.sin(mu)
    det = a11 * a22 - a12 * a21
    n_w = (r1 * a22 - a12 * r2) / det
    n_f = (a11 * r2 - a21 * r1) / det
    return np.where(n_f >= 0, n_w / math.cos(delta), np.nan)


def _pressure_fast(p, depth, wall, surf, passive, pile):
    if depth <= 0:
        return 0.0
    mu = np.linspace(surf + 1e-6, math.pi / 2 + min(wall, 0.0) - 1e-6, 3001)
    vals = _wedge_vectorised(p, depth, wall, surf, mu, passive, pile)
    ok = np.isfinite(vals) & (vals > 0) if passive else np.isfinite(vals)
    if not np.any(ok):
        return 0.0
    i = int(np.argmin(np.where(ok, vals, np.inf)) if passive else
            np.argmax(np.where(ok, vals, -np.inf)))
    found = vals[i]
    i = min(max(i, 1), len(mu) - 2)
    f0, f1, f2 = vals[i - 1:i + 2]
    denom = f0 - 2 * f1 + f2
    # the parabola through the optimum's neighbours, where all three are admissible wedges
    best = f1 - 0.125 * (f0 - f2) ** 2 / denom if np.isfinite(denom) and denom != 0 else found
    return best if passive else max(best, 0.0)


def wheel_forces_fast(p, r, b, hc, s, beta, gamma, alpha, n=32, n_wall=24,
                      downhill_passive=None):
    """Like `wheel_forces`, with fixed high-order rules: for solving the equilibrium.

    `downhill_passive` (default β < 0) picks the passive face. By default the sidewall forces
    vanish at β = 0 exactly (no face moves into the soil); given, it evaluates the one-sided
    limit β → 0− (True) or 0+ (False) there, which differ in Fz = Fs·sinδ."""
    bottom = _bottom_fast(p, r, b, hc, s, beta, gamma, n)
    if beta == 0 and downhill_passive is None:
        return bottom
    t = math.tan(gamma)
    eps = alpha - gamma
    down_passive = beta < 0 if downhill_passive is None else downhill_passive
    x, w = np.polynomial.legendre.leggauss(n_wall)
    faces = []
    for edge, wall, surf, passive in ((hc - b / 2 * t, -eps, -alpha, down_passive),
                                      (hc + b / 2 * t, eps, alpha, not down_passive)):
        if edge <= 0:
            faces.append(0.0)
            continue
        tff = math.acos(1 - edge / r)
        total = 0.0
        for xi, wi in zip(x, w, strict=False):
            theta = tff * xi
            depth = r * (math.cos(theta) - math.cos(tff)) * math.cos(wall)
            total += tff * wi * _pressure_fast(p, depth, wall, surf, passive, passive) * r * \
                math.cos(theta)
        faces.append(total)
    f_down, f_up = faces
    fs = (f_down - f_up) if down_passive else (f_up - f_down)
    d = p["delta"]
    return bottom + np.array([-fs * math.sin(d) * abs(math.sin(beta)),
                              -fs * math.cos(d) * math.sin(beta), fs * math.sin(d)])


def solve_equilibrium(p, r, b, mass, lu, ld, lh, slope, roll, guess):
    """SciPy fsolve on Eq. 8 with the plain model; unknowns (h_up, h_down, s, β) [m, m, -, rad].

    `guess` is the starting point. Returns the solution and the residual / weight."""
    from scipy.optimize import fsolve

    weight, w_up, w_down = _wheel_loads(mass, lu, ld, lh, slope, p["gravity"])
    eff = slope - roll

    def res(z):
        h_up, h_down, s, beta = z
        fu = wheel_forces_fast(p, r, b, h_up, s, beta, roll, slope)
        fd = wheel_forces_fast(p, r, b, h_down, s, beta, roll, slope)
        return np.array([fu[2] - w_up * math.cos(eff), fd[2] - w_down * math.cos(eff),
                         2 * (fu[0] + fd[0]), 2 * (fu[1] + fd[1]) - weight * math.sin(eff)]) \
            / weight

    z = fsolve(res, guess, xtol=1e-12)
    return z, res(z)


def _wheel_loads(mass, lu, ld, lh, slope, g):
    weight = mass * g
    w_up = weight * (ld * math.cos(slope) - lh * math.sin(slope)) / (2 * (lu + ld) * math.cos(
        slope))
    w_down = weight * (lu * math.cos(slope) + lh * math.sin(slope)) / (2 * (lu + ld) * math.cos(
        slope))
    return weight, w_up, w_down


def levelled_equilibrium(p, r, b, mass, lu, ld, lh, slope, downhill_passive=None,
                         slip_bracket=(-0.02, 0.05)):
    """The equilibrium of the levelled rover (roll ψh = α, so α' = 0) with the unregularised
    model: β = 0 balances the side forces (the bottom's Fy is odd in β, the sidewall's vanishes
    at β = 0), and the slip ratio s where the drawbar pulls of both sides cancel is found by
    bisection (`brentq`), each wheel's sinkage by bisection on its vertical balance. No
    Jacobian of the non-smooth model is needed. At β = 0 the sidewall forces vanish (the
    default); `downhill_passive` instead evaluates the one-sided limit β → 0− (True) or 0+
    (False): these differ from it, and from each other, only where δ > 0 or ca > 0.

    Returns (h_up, h_down, s) [m, m, -]."""
    from scipy.optimize import brentq

    _, w_up, w_down = _wheel_loads(mass, lu, ld, lh, slope, p["gravity"])
    lowest = -0.5 * b * abs(math.tan(slope)) + 2e-3  # 2 mm of the deeper edge in soil

    def forces(h, s):
        return wheel_forces_fast(p, r, b, h, s, 0.0, slope, slope,
                                 downhill_passive=downhill_passive)

    def sinkage(load, s):
        return brentq(lambda h: forces(h, s)[2] - load, lowest, 0.09, xtol=1e-12)

    def drawbar(s):
        return forces(sinkage(w_up, s), s)[0] + forces(sinkage(w_down, s), s)[0]

    s = brentq(drawbar, *slip_bracket, xtol=1e-9)
    return sinkage(w_up, s), sinkage(w_down, s), s
