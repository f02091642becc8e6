"""A vectorised plain-NumPy implementation of the wheel-force model: the speed baseline.

Same integrals and the same Gauss–Legendre rule sizes as terrajax's default, so it reaches the
same accuracy (checked by `benchmarks/contact.py` before timing). The µ search uses the same
grid + parabolic step, then Newton steps with central-difference derivatives.
"""

from __future__ import annotations

import numpy as np


def _acos1m(h, r):
    u = np.clip(h / r, 0.0, 2.0)
    return np.arccos(1.0 - u)


def _gl(n, lo, hi):
    x, w = np.polynomial.legendre.leggauss(n)
    half = 0.5 * (hi - lo)[..., None]
    return lo[..., None] + half * (x + 1.0), half * w


def bottom(p, r, b, hc, s, beta, gamma, n_y, n_t, n_skid=4, eps=1e-4):
    t = np.tan(gamma)
    half = b / 2
    nz = np.abs(t) > 1e-9
    cross = -hc / np.where(nz, t, 1.0)
    y_lo = np.where(nz & (t > 0), np.clip(cross, -half, half), -half)
    y_hi = np.where(nz & (t < 0), np.clip(cross, -half, half), half)
    y_hi = np.where(~nz & (hc <= 0), y_lo, y_hi)
    be = y_hi - y_lo
    lam = np.polyval(p["lam"][::-1], s)
    deep = hc + half * np.abs(t)
    lw = np.minimum(r * (np.sin(_acos1m(deep, r)) + np.sin(_acos1m(lam * deep, r))), be)
    lw_s = np.where(lw > 0, lw, 1.0)
    big_k = p["c"] * p["kc"] + p["rho"] * p["gravity"] * lw_s * p["kphi"]
    y, wy = _gl(n_y, y_lo, y_hi)  # (N, n_y)
    h = hc[:, None] + y * t[:, None]
    tf = _acos1m(h, r)
    tr = -_acos1m(lam[:, None] * h, r)
    tm = (p["a0"] + p["a1"] * s)[:, None] * tf
    # the skidding wheel's ±θ0 as piece boundaries, q's positive part smoothed over ε
    q = (-s / (2 * (1 - s)))[:, None]
    skid = 2 * np.arcsin(np.minimum(np.sqrt(0.5 * (q + np.sqrt(q * q + eps * eps))), 1.0))
    front, rear = np.minimum(skid, tm), np.maximum(-skid, tr)
    pieces = [_gl(n, lo, hi) for n, lo, hi in ((n_t, tr, rear), (n_skid, rear, front),
                                               (n_t, front, tm), (n_t, tm, tf))]
    th = np.concatenate([p[0] for p in pieces], -1)
    wt = np.concatenate([p[1] for p in pieces], -1)
    tf3, tr3, tm3 = tf[..., None], tr[..., None], tm[..., None]
    span = np.where(tm3 - tr3 > 0, tm3 - tr3, 1.0)
    th_eq = np.where(th < tm3, tf3 - (th - tr3) * (tf3 - tm3) / span, th)
    x = np.maximum(np.cos(th_eq) - np.cos(tf3), 0.0)
    sig = (big_k * (r / lw_s) ** p["n"])[:, None, None] * x ** p["n"]
    s3 = s[:, None, None]
    tb = np.tan(beta)[:, None, None]
    jt = r * ((tf3 - th) - (1 - s3) * (np.sin(tf3) - np.sin(th)))
    jl = -r * (1 - s3) * (tf3 - th) * tb
    tau = (p["c"] + sig * np.tan(p["phi"])) * (1 - np.exp(-np.hypot(jt, jl) / p["k"]))
    vt = 1 - (1 - s3) * np.cos(th)
    vl = -(1 - s3) * tb
    inv = 1 / np.sqrt(vt**2 + vl**2 + 1e-8)  # the library's Quadrature.slip_speed_eps = 1e-4
    taut, taul = tau * vt * inv, tau * vl * inv
    w = r * wy[..., None] * wt
    ct, st = np.cos(th), np.sin(th)
    fx = np.sum(w * (taut * ct - sig * st), axis=(1, 2))
    fy = np.sum(w * taul * np.ones_like(ct), axis=(1, 2))
    fz = np.sum(w * (taut * st + sig * ct), axis=(1, 2))
    ok = (be > 0)
    return np.stack([fx, fy, fz], -1) * ok[:, None]


def _factors(mu, wall, surf, phi, delta, sign, pile):
    cw = np.cos(wall)
    sg = np.sin(mu - surf)
    psi = mu + sign * phi
    den = np.cos(psi - wall + sign * delta)
    area = 0.5 * np.cos(wall - surf) * np.cos(mu - wall) / (cw**2 * sg)
    area = area * (1 + pile * np.cos(mu - wall) * np.sin(surf + phi) / (np.cos(wall + phi) * sg))
    return (area * np.sin(psi) / den, sign * np.cos(phi) * np.cos(wall - surf) / (cw * sg) / den,
            sign * np.sin(psi - wall) / cw / den)


def _pressure(p, depth, wall, surf, sign, n_mu, n_refine):
    """depth (N, m); wall, surf, sign (N,). Returns P (N, m)."""
    phi, delta = p["phi"], p["delta"]
    pile = (sign > 0).astype(float)
    # δ saturation beyond the validity limit (as the library)
    lim = 0.9 * np.cos(wall - surf) / np.sin(phi + surf)
    d_lim = np.arctan2(lim * np.cos(wall) - np.sin(phi), np.cos(phi) - lim * np.sin(wall))
    x_val = np.sin(phi + delta) * np.sin(phi + surf) / (np.cos(delta - wall) * np.cos(wall - surf))
    d_eff = np.where((sign > 0) & (x_val > 0.9), np.clip(d_lim, 0, delta), delta)
    below = np.pi / 2 + np.minimum(wall, 0)
    lo = np.where(sign > 0, surf, np.maximum(surf, -np.pi / 2 + phi + wall + d_eff))
    hi = np.where(sign > 0, np.minimum(below, np.pi / 2 - phi - d_eff + wall), below)
    hi = np.maximum(hi, lo + 1e-3)
    step = (hi - lo) / n_mu
    grid = lo[:, None] + step[:, None] * (np.arange(n_mu) + 0.5)  # (N, G)
    ex = (slice(None), None)

    def obj(mu, h):  # mu, h broadcast (N, ...)
        shp = (-1,) + (1,) * (mu.ndim - 1)
        nr, nc, nca = _factors(mu, wall.reshape(shp), surf.reshape(shp), phi,
                               d_eff.reshape(shp), sign.reshape(shp), pile.reshape(shp))
        val = p["rho"] * p["gravity"] * h**2 * nr + h * (p["c"] * nc + p["ca"] * nca)
        return sign.reshape(shp) * val

    vals = obj(grid[:, None, :], depth[..., None])  # (N, m, G)
    best = np.clip(np.argmin(vals, -1), 1, n_mu - 2)
    take = lambda k: np.take_along_axis(vals, (best + k)[..., None], -1)[..., 0]  # noqa: E731
    fp, fm, fn = take(-1), take(0), take(1)
    curv = fp - 2 * fm + fn
    shift = np.where(curv > 0, 0.5 * (fp - fn) / np.where(curv > 0, curv, 1), 0)
    centre = np.take_along_axis(grid[:, None, :].repeat(depth.shape[1], 1), best[..., None],
                                -1)[..., 0]
    mu = centre + np.clip(shift, -1, 1) * step[ex]
    blo, bhi = centre - step[ex], centre + step[ex]
    eps = 1e-5
    for _ in range(n_refine):
        f0, fpl, fmi = obj(mu, depth), obj(mu + eps, depth), obj(mu - eps, depth)
        g = (fpl - fmi) / (2 * eps)
        c2 = (fpl - 2 * f0 + fmi) / eps**2
        mu = np.clip(np.where(c2 > 0, mu - g / np.where(c2 > 0, c2, 1), mu), blo, bhi)
    val = sign[ex] * obj(mu, depth)
    return np.where(sign[ex] > 0, val, np.maximum(val, 0))


def _face(p, r, edge, wall, surf, sign, n_wall, n_mu, n_refine):
    tff = _acos1m(np.maximum(edge, 0), r)
    th, w = _gl(n_wall, -tff, tff)
    depth = np.maximum(r * (np.cos(th) - np.cos(tff)[:, None]) * np.cos(wall)[:, None], 0)
    pr = _pressure(p, depth, wall, surf, sign, n_mu, n_refine)
    return np.sum(w * pr * r * np.cos(th), -1)


def wheel_forces(p, r, b, hc, s, beta, gamma, alpha, n_y=5, n_t=7, n_wall=6, n_mu=12,
                 n_refine=3):
    """(N, 3) forces for flat arrays of states; `p` a dict of floats (lam a NumPy array)."""
    fb = bottom(p, r, b, hc, s, beta, gamma, n_y, n_t)
    ht = 0.5 * b * np.tan(gamma)
    tilt = gamma - alpha
    down_p = beta < 0
    sd = np.where(down_p, 1.0, -1.0)
    f_down = _face(p, r, hc - ht, tilt, -alpha, sd, n_wall, n_mu, n_refine)
    f_up = _face(p, r, hc + ht, -tilt, alpha, -sd, n_wall, n_mu, n_refine)
    fs = np.where(down_p, f_down - f_up, f_up - f_down)
    d = p["delta"]
    # the lift Fs·sinδ switched on over |β| < 0.5° (3x² − 2x³; 0 at β = 0)
    x = np.minimum(np.abs(np.sin(beta)) / np.sin(np.radians(0.5)), 1.0)
    side = np.stack([-fs * np.sin(d) * np.abs(np.sin(beta)), -fs * np.cos(d) * np.sin(beta),
                     fs * np.sin(d) * x * x * (3 - 2 * x)], -1)
    return fb + side
