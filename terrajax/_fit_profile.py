"""A fit's profile-likelihood intervals: the loss re-minimised at fixed values of each
parameter, batched, and where it crosses the 95 % threshold."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._fit_descent import descend
from ._fit_problem import Problem, domain_of, to_unconstrained, u_bounds
from ._params import FITTABLE

__all__ = ["CHI2_95", "Profile", "profile_intervals"]


#: χ²(1) quantile of a 95 % interval.
CHI2_95 = 3.841458820694124


#: A constrained fit of the profile stops once its next step would lower the loss by less than
#: this many times the threshold's scale c: Δχ²/c is then within 2e-5 of its minimum, which moves
#: an interval's end by about 1e-5 standard errors (its √(Δχ²/c) rises by about 2 per standard
#: error there), far below the crossing's interpolation error.
PROFILE_GAIN_FLOOR = 1e-5


#: Profile grid offsets from the estimate, in standard errors: a first round about the
#: quadratic profile's crossing at 1.96, then rounds ever wider on a side that has not crossed
#: the threshold yet.
_PROFILE_OFFSETS = (np.array([1.75, 2.25]), np.array([3.0, 4.5]), np.array([7.0, 11.0]),
                    np.array([17.0, 26.0]))


class Profile(NamedTuple):
    interval: dict  # name → (low, high), ±inf where the profile never crossed the threshold
    values: dict  # name → (grid values, Δχ²/c) with the estimate included
    lower_loss: bool  # a profile point found a lower loss than the fit: not the minimum


def profile_intervals(problem: Problem, u_best, x_best, theta, stderr, threshold_scale, loss_best,
                      width, solver, progress=None, u_jacobian=None):
    """95 % profile-likelihood intervals: for each parameter, the loss minimised over the
    others at a grid of fixed values; the interval is where Δχ²/c ≤ χ²₁(0.95), c the ratio
    of the reported variance to the model-based one (so a sandwich or misfit-widened variance
    widens the profile's threshold alike). The grid runs ±1.75 and 2.25 standard errors,
    then 3 and 4.5, 7 and 11, 17 and 26 on a side not yet crossed (so a profile as quadratic
    as its standard error says costs four constrained fits), clipped to the domain (a bound
    is itself a grid point); crossings by quadratic interpolation of the signed root
    √(Δχ²/c) (`_crossing`). A side never crossed within the domain extends to the domain's
    bound (a boundary estimate such as c_a = 0 then gets [0, high]); one never crossed
    within 26 standard errors is open (±inf). The grid's fits are independent: they run
    batched, `width` at a time, warm-started at the estimate moved along the profile's
    linear prediction (the others' conditional optimum under the Gauss–Newton model of
    `u_jacobian`, the whitened residuals' Jacobian in the descent coordinates
    (2·n_runs, p)): the same minima, reached in fewer iterations."""
    soil, params = problem.soil, problem.params
    intervals, values, lower = {}, {}, False
    planned = 2 * len(_PROFILE_OFFSETS[0]) * len(params)  # the first round's points
    done = 0
    for i, name in enumerate(params):
        low_bound, high_bound = domain_of(name, soil)
        spread = stderr[i] if np.isfinite(stderr[i]) and stderr[i] > 0 else \
            0.1 * max(abs(theta[i]), FITTABLE[name][1])
        grid_values, grid_d = [theta[i]], [0.0]
        ends = {}
        for offsets in _PROFILE_OFFSETS:
            sides = [sd for sd in (-1.0, 1.0) if sd not in ends]
            if not sides:
                break
            chosen = []
            for sd in sides:
                bound = low_bound if sd < 0 else high_bound
                for off in offsets:
                    v = theta[i] + sd * off * spread
                    if (sd < 0 and v <= bound) or (sd > 0 and v >= bound):
                        chosen.append(bound)
                        break
                    chosen.append(v)
            points = np.array(chosen)
            d = _profile_points(problem, i, points, u_best, x_best, threshold_scale[i],
                                loss_best, width, solver, u_jacobian)
            done += len(points)
            planned = max(planned, done)
            if progress is not None:
                progress(done, planned)
            lower |= bool(np.any(d < -1e-6 * max(loss_best, 1.0)))
            grid_values += points.tolist()
            grid_d += np.maximum(d, 0.0).tolist()
            order = np.argsort(grid_values)
            gv, gd = np.array(grid_values)[order], np.array(grid_d)[order]
            values[name] = (gv, gd)
            for sd in sides:
                ends_here = _crossing(gv, gd, theta[i], sd)
                if ends_here is not None:
                    ends[sd] = ends_here
                else:
                    reached = np.any(gv == (low_bound if sd < 0 else high_bound))
                    if reached:
                        ends[sd] = low_bound if sd < 0 else high_bound
        intervals[name] = (ends.get(-1.0, -math.inf), ends.get(1.0, math.inf))
    if progress is not None:
        progress(done, done)  # the grids' true size (a bound cuts a side short)
    return Profile(interval=intervals, values=values, lower_loss=lower)


def _crossing(grid, d, centre, side):
    """Where the signed root √d crosses 1.96 on `side` of `centre`, or None (not crossed):
    the quadratic through the bracketing points and the one before them (or after them,
    where the centre is the first: the signed root of a smooth profile is nearly linear, and
    its curvature is what a linear interpolation misses), or the linear interpolation where
    that quadratic leaves the bracket."""
    level = math.sqrt(CHI2_95)
    if side > 0:
        idx = np.nonzero(grid > centre)[0]
    else:
        idx = np.nonzero(grid < centre)[0][::-1]
    finite = [(grid[j], math.sqrt(d[j])) for j in idx if np.isfinite(d[j])]
    points = [(centre, 0.0)] + finite
    for i in range(1, len(points)):
        (v1, r1), (v2, r2) = points[i - 1], points[i]
        if r2 >= level:
            linear = v1 + (level - r1) / (r2 - r1) * (v2 - v1)
            third = points[i - 2] if i >= 2 else (points[i + 1] if i + 1 < len(points) else None)
            if third is None:
                return linear
            quadratic = _quadratic_level(third, (v1, r1), (v2, r2), level)
            inside = quadratic is not None and min(v1, v2) <= quadratic <= max(v1, v2)
            return quadratic if inside else linear
    return None


def _quadratic_level(a, b, c, level):
    """The abscissa in [b, c] where the parabola through the points a, b, c (each (v, r),
    r rising from b to c through `level`) reaches `level`, or None where it has no single
    root there."""
    v = np.array([a[0], b[0], c[0]]) - b[0]  # about b: the fit stays well conditioned
    roots = np.roots(np.polyfit(v, np.array([a[1], b[1], c[1]]) - level, 2))
    inside = [b[0] + t.real for t in roots if np.isreal(t) and 0.0 <= t.real / v[2] <= 1.0]
    return inside[0] if len(inside) == 1 else None


def _profile_points(problem, i, points, u_best, x_best, scale, loss_best, width, solver,
                    u_jacobian=None):
    """Δχ²/c at fixed values `points` of parameter i (the others re-fitted), batched."""
    kind = problem.kinds[i]
    fixed = np.zeros(len(problem.params), bool)
    fixed[i] = True
    out = np.full(len(points), np.nan)
    follow = np.zeros(len(problem.params))  # ∂u_others/∂u_i along the profile (linear model)
    if u_jacobian is not None and np.all(np.isfinite(u_jacobian)):
        cov = np.linalg.pinv(u_jacobian.T @ u_jacobian)
        if cov[i, i] > 0:
            follow = cov[:, i] / cov[i, i]
    follow[i] = 0.0
    low, high = u_bounds(problem.kinds)
    for start in range(0, len(points), width):
        chunk = points[start:start + width]
        natural = np.concatenate([chunk, np.full(width - len(chunk), chunk[0])])
        moved = np.array([to_unconstrained(kind, v, problem.soil) for v in natural])
        u = np.clip(u_best[None, :] + np.outer(moved - u_best[i], follow), low, high)
        u[:, i] = moved
        x0 = np.repeat(x_best[None], width, axis=0)
        run = descend(problem, u, x0, solver, fixed=fixed, gain_floor=PROFILE_GAIN_FLOOR * scale,
                      rows=np.arange(width) < len(chunk))  # not the padding
        # 2ΔL is Δχ² for the squared loss (for the Cauchy loss, its analogue)
        out[start:start + len(chunk)] = 2.0 * (run.value[:len(chunk)] - loss_best) / scale
    return out
