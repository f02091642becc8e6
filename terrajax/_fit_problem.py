"""A fit's problem and its coordinates: what every evaluation needs (`Problem`), the bound
transforms between the descent's unconstrained coordinates and the soil's fields, the domain of
each field, the starting points, and the rows a table leaves without a measurement."""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._params import FITTABLE, Rover, Soil, field_value, with_fields

__all__ = ["Problem", "clip_to_domain", "domain_of", "mark_absent", "natural_and_slope",
           "present_rows", "se_estimates", "se_shares", "soil_of", "soil_with_multipliers",
           "start_points", "to_natural", "to_unconstrained", "u_bounds", "varied_fields",
           "varied_values"]


class Problem(NamedTuple):
    """What every evaluation of a fit needs (built once by `prepare`)."""

    soil: Soil
    rover: Rover
    params: tuple
    kinds: tuple
    scales: np.ndarray  # typical scale per parameter (FITTABLE)
    data: tuple  # condition masses, slopes, rolls; run → condition index; measurements, σ;
    # each condition's rover (an index into `rover`, the distinct rovers stacked)
    sigma: np.ndarray  # (2·n_runs,) the residuals' σ (slip, then slip angle)
    measured: np.ndarray  # (2·n_runs,) the measurements (slip, then slip angle [rad])
    n_conditions: int
    n_runs: int
    sigma_replicate: tuple
    robust: bool
    quadrature: object
    # test-bed runs (none: None, 0): their model inputs, measurements and σ (`bed_parts`),
    # each run's condition (replicate group), the measurements' SE² (channels·n_bed,), and
    # the run-to-run soil variation estimated for them
    bed: tuple | None = None
    n_bed: int = 0
    bed_index: np.ndarray | None = None
    bed_se2: np.ndarray | None = None
    bed_variation: float | None = None
    bed_input_se: np.ndarray | None = None  # (2, n_bed) the measured slip's and load's SE
    # which part of each residual's σ² the replicates estimated (`misfit_reference`): one
    # (share of σ² (its rows,), replicate degrees of freedom) per estimate
    estimated_variance: tuple | None = None
    # the standard errors a table estimated from its replicates' SD (`se_estimates`)
    se_estimates: tuple = ()


def to_natural(kind, u, soil):
    """The natural value of a fitted field from its descent coordinate `u`: log for fields
    that are positive by nature (k, kφ, n, ρ), the value itself for those with a bound an
    estimate can sit at (c, c_a ≥ 0; δ = φ·u with u ∈ [0, 1]), which the descent keeps by
    projection (`_U_BOUNDS`). A sigmoid or softplus there would flatten the gradient toward the
    bound, and an estimate that reached it could not come back."""
    if kind == "positive":
        return jnp.exp(u)
    if kind == "angle":
        return 0.5 * math.pi * jax.nn.sigmoid(u)
    if kind == "delta":
        return soil.phi * u
    return u  # "nonnegative", "free"


def natural_and_slope(kind, u, soil):
    """(`to_natural`, its derivative in u) at a concrete u, in NumPy (the host's chain rule
    from the descent coordinates to the natural parameters)."""
    u = float(u)
    if kind == "positive":
        return math.exp(u), math.exp(u)
    if kind == "angle":
        sig = 1.0 / (1.0 + math.exp(-u))
        return 0.5 * math.pi * sig, 0.5 * math.pi * sig * (1.0 - sig)
    if kind == "delta":
        return float(soil.phi) * u, float(soil.phi)
    return u, 1.0


#: Bounds of the descent coordinates (projected): c, c_a ≥ 0; δ/φ ∈ [0, 1]; φ's sigmoid
#: within ±30 (beyond, it saturates and its derivative underflows).
_U_BOUNDS = {"nonnegative": (0.0, math.inf), "delta": (0.0, 1.0), "angle": (-30.0, 30.0),
             "positive": (-math.inf, math.inf), "free": (-math.inf, math.inf)}


def u_bounds(kinds):
    """(lower (p,), upper (p,)) bounds of the descent coordinates."""
    return tuple(np.array([_U_BOUNDS[k][i] for k in kinds]) for i in (0, 1))


def to_unconstrained(kind, value, soil):
    value = float(value)
    if kind == "positive":
        # a profile grid can reach the domain's open bound 0: the smallest normal number
        return math.log(max(value, 2.2250738585072014e-308))
    if kind == "nonnegative":
        return max(value, 0.0)
    if kind == "angle":
        p = min(max(value / (0.5 * math.pi), 1e-6), 1 - 1e-6)
        return math.log(p / (1 - p))
    if kind == "delta":
        return min(max(value / float(soil.phi), 0.0), 1.0)
    return value


def domain_of(name, soil):
    """(lowest, highest) admissible value of a fittable field."""
    kind = FITTABLE[name][0]
    if kind in ("positive", "nonnegative"):
        return 0.0, math.inf
    if kind == "delta":
        return 0.0, float(soil.phi)
    if kind == "angle":
        return 0.0, 0.5 * math.pi
    return -math.inf, math.inf


def clip_to_domain(name, low, high, soil):
    """The interval, cut to the parameter's admissible range (e.g. c_a ≥ 0, δ ≤ φ)."""
    lowest, highest = domain_of(name, soil)
    return (max(low, lowest), min(high, highest))


def soil_of(u, soil, params, kinds):
    """The soil with `params` set from unconstrained coordinates `u` (shape (p,))."""
    values = tuple(to_natural(k, u[i], soil) for i, k in enumerate(kinds))
    return with_fields(soil, params, values)


def soil_with_multipliers(theta, soil, params, kinds):
    """`soil_of` the descent coordinates `theta[:-2]`, with k and kφ then multiplied by
    exp(theta[-2]) and exp(theta[-1]) (zero in every call: their derivatives are the
    soil-variation model's sensitivities)."""
    s = soil_of(theta[:-2], soil, params, kinds)
    return eqx.tree_at(lambda z: (z.k, z.kphi), s,
                       (s.k * jnp.exp(theta[-2]), s.kphi * jnp.exp(theta[-1])))


def varied_fields(params):
    """The soil fields that `soil_with_multipliers` sets: `params`, then k and kφ where they
    are not among them (the multipliers')."""
    return tuple(dict.fromkeys(tuple(params) + ("k", "kphi")))


def varied_values(theta, soil, params, kinds):
    """(values (F,), their derivatives in `theta` (F, p + 2)) of the `varied_fields` of
    `soil_with_multipliers(theta, ...)`. A model's tangents pushed along these F fields and
    chained through the derivatives give its Jacobian in θ with F tangents instead of p + 2:
    a multiplier's column is its field's, scaled, where the field is fitted too."""
    names = varied_fields(params)

    def values(t):
        s = soil_with_multipliers(t, soil, params, kinds)
        return jnp.stack([field_value(s, name) for name in names])

    return values(theta), jax.jacfwd(values)(theta)


def mark_absent(values, se):
    """(values, SE) with a value that is missing (NaN, a table's empty cell) as 0 and its SE
    as inf: its residual and its row of the Jacobian are then 0, and `present_rows` leaves it
    out of every count."""
    values, se = np.asarray(values, dtype=float), np.asarray(se, dtype=float)
    absent = ~(np.isfinite(values) & np.isfinite(se))
    return np.where(absent, 0.0, values), np.where(absent, np.inf, se)


def present_rows(problem: Problem):
    """Which residual rows hold a measurement (rows,): the others' σ is inf (`mark_absent`)."""
    return np.isfinite(problem.sigma)


def se_estimates(runs, fields, offset):
    """[(residual row, SE² [unit²], degrees of freedom)] of the values whose standard error a
    table estimated from its replicates' SD (`se_dof`), the rows numbered from `offset`,
    channel-major over `fields`."""
    out = []
    for j, name in enumerate(fields):
        for i, run in enumerate(runs):
            nu = run.se_dof.get(name, math.inf)
            se = getattr(run, f"{name}_se")
            if math.isfinite(nu) and math.isfinite(se) and math.isfinite(getattr(run, name)):
                out.append((offset + j * len(runs) + i, se**2, float(nu)))
    return out


def se_shares(problem: Problem, sigma, first=0):
    """The table-estimated SEs' entries of `Problem.estimated_variance` at the residuals'
    σ (rows,), for the rows from `first` on: each row its own estimate."""
    return [(np.array([se2 / sigma[row] ** 2]), nu) for row, se2, nu in problem.se_estimates
            if row >= first]


def start_points(problem: Problem, starts, seed):
    """The unconstrained starts (starts, p): the soil's own values first, then perturbations by
    factors drawn in [1/3, 3], kept away from the bounds (where sigmoid and softplus flatten
    the gradient)."""
    soil, params, kinds = problem.soil, problem.params, problem.kinds
    rng = np.random.default_rng(seed)

    def start_value(p, value):
        kind, scale = FITTABLE[p]
        if kind == "delta":
            return min(max(value, 0.1 * float(soil.phi)), 0.9 * float(soil.phi))
        if kind == "nonnegative":
            return max(value, 0.2 * scale)
        return value

    points = [np.array([to_unconstrained(k, start_value(p, float(field_value(soil, p))), soil)
                        for p, k in zip(params, kinds, strict=True)])]
    for _ in range(starts - 1):
        factors = np.exp(rng.uniform(math.log(1 / 3), math.log(3), len(params)))
        natural = [float(field_value(soil, p)) * f if FITTABLE[p][0] != "delta" else
                   min(float(field_value(soil, p)) * f + 0.05 * f, 0.95 * float(soil.phi))
                   for p, f in zip(params, factors, strict=True)]
        natural = [start_value(p, max(v, 1e-3 * FITTABLE[p][1]))
                   for v, p in zip(natural, params, strict=True)]
        points.append(np.array([to_unconstrained(k, v, soil)
                                for v, k in zip(natural, kinds, strict=True)]))
    return np.stack(points)
