"""Optimal configuration: the roll that trades slip against sideslip and rollover (§5.4).

The paper levels the rover (ψh = α) as a heuristic. Here the roll minimises a documented cost
of the equilibrium's slip ratio, slip angle and rollover risk, with the rover's centre of
gravity following the legs (`configured_rover`), by gradients through the implicit equilibrium.

Cost (dimensionless; the references are the scales a mobility engineer would call "a lot"):

    J(ψh) = (s / s_ref)² + (β / β_ref)² + (risk / risk_ref)²,
    risk = (Wd − Wu) / (Wd + Wu) = 1 − 2·Wu/(Wu + Wd)   (0: equal loads, 1: tipping),

with s_ref = 0.05, β_ref = 2° and risk_ref = 0.5 by default (`CostWeights`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._equilibrium import solve_one
from ._errors import InputError
from ._params import Rover, Soil, as_float_array
from ._quadrature import Quadrature
from ._typing import ArrayLike
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["CostWeights", "RollOptimum", "configured_rover", "rollover_risk", "roll_cost",
           "optimal_roll", "evaluate_roll", "roll_strategies", "ROLL_STRATEGIES"]


class CostWeights(eqx.Module):
    """Reference scales of the roll cost: `slip` s_ref [-], `slip_angle` β_ref [rad],
    `risk` risk_ref [-] (each term is (value / reference)²)."""

    slip: float = 0.05
    slip_angle: float = math.radians(2.0)
    risk: float = 0.5


DEFAULT_WEIGHTS = CostWeights()


def configured_rover(rover: Rover, roll: ArrayLike) -> Rover:
    """The rover with its centre of gravity moved by the legs that set the roll ψh [rad].

    The legs extend on one side and shorten on the other by equal amounts (Eq. 33), so the
    body turns by ψh about the midpoint of the wheel-centre line. With the body's COG at
    z_b = Lh − r above that line at the nominal configuration (ψh = 0):

        Lu = Lu0 − z_b·sin ψh,   Ld = Ld0 + z_b·sin ψh,   Lh = r + z_b·cos ψh.

    Tilting uphill (ψh > 0) moves the COG uphill: the uphill wheels carry more.
    """
    roll = as_float_array(roll)
    body = rover.lh - rover.wheel.radius
    shift = body * jnp.sin(roll)
    return eqx.tree_at(lambda r: (r.lu, r.ld, r.lh), rover,
                       (rover.lu - shift, rover.ld + shift,
                        rover.wheel.radius + body * jnp.cos(roll)))


def rollover_risk(rover: Rover, slope: ArrayLike, gravity: float = 9.81):
    """(Wd − Wu)/(Wd + Wu) [-] for the rover as configured: 0 with equal wheel loads, 1 when
    the uphill wheels lift (Eq. 3–4)."""
    up, down = rover.wheel_loads(slope, gravity)
    return (down - up) / (down + up)


def _cost_and_equilibrium(rover, soil, slope, roll, weights, quadrature, max_steps, tol):
    configured = configured_rover(rover, roll)
    eq = solve_one(configured, soil, slope, roll, jnp.zeros(4, slope.dtype),
                   jnp.asarray(False), quadrature, max_steps, tol)
    risk = rollover_risk(configured, slope, soil.gravity)
    cost = ((eq.slip / weights.slip) ** 2 + (eq.slip_angle / weights.slip_angle) ** 2
            + (risk / weights.risk) ** 2)
    return cost, (eq, risk)


def roll_cost(rover: Rover, soil: Soil, slope: ArrayLike, roll: ArrayLike,
              weights: CostWeights = DEFAULT_WEIGHTS, *,
              quadrature: Quadrature = DEFAULT_QUADRATURE):
    """J(ψh) of the module docstring for one condition (slope α, roll ψh [rad]); NaN where the
    equilibrium does not converge. Differentiable (implicit equilibrium)."""
    slope, roll = as_float_array(slope), as_float_array(roll)
    tol = 1e-10 if slope.dtype == jnp.float64 else 1e-5
    return _cost_and_equilibrium(rover, soil, slope, roll, weights, quadrature, 40, tol)[0]


class RollOptimum(eqx.Module):
    """`optimal_roll`'s result, leading shape S of the conditions.

    - `roll`: the optimal ψh [rad]; `cost`: J there [-].
    - `slip`, `slip_angle` [-, rad] and `risk` [-] at the optimum.
    - `gradient`: dJ/dψh at the optimum [1/rad] (≈ 0 inside the range, signed at a bound).
    - `at_bound`: the optimum is at the rover's roll limit (bool).
    - `converged`: the equilibrium converged at the optimum (bool).
    """

    roll: jax.Array
    cost: jax.Array
    slip: jax.Array
    slip_angle: jax.Array
    risk: jax.Array
    gradient: jax.Array
    at_bound: jax.Array
    converged: jax.Array


def _optimise_one(rover, soil, slope, low, high, weights, coarse, iterations, quadrature,
                  max_steps, tol):
    def cost(roll):
        return _cost_and_equilibrium(rover, soil, slope, roll, weights, quadrature, max_steps,
                                     tol)

    # jitted, so that the placeholder's trace below is the one the loop's body reuses
    value_and_grad = jax.jit(jax.value_and_grad(cost, has_aux=True))
    # 1. A coarse grid finds the basin (the cost can have several local minima, and where an
    #    equilibrium does not exist it is NaN, treated as +inf).
    grid = low + (high - low) * jnp.linspace(0.0, 1.0, coarse)
    values = jax.vmap(lambda q: cost(q)[0])(grid)
    values = jnp.where(jnp.isfinite(values), values, jnp.inf)
    best = jnp.argmin(values)
    spacing = (high - low) / (coarse - 1)
    a = jnp.clip(grid[best] - spacing, low, high)
    b = jnp.clip(grid[best] + spacing, low, high)
    # 2. Within [a, b], the stationary point of J by bisection on the sign of dJ/dψh (the
    #    implicit gradient): robust across the kink of β at ψh = α, and each halving is one
    #    gradient. Where dJ/dψh has the same sign at both ends the minimum is at an end.
    #    Every gradient (at a, at b, the halvings, at the optimum) is one step of one loop, so
    #    the differentiated equilibrium is compiled once instead of four times.
    placeholder = jax.eval_shape(value_and_grad, a)
    zeros = jax.tree_util.tree_map(lambda v: jnp.zeros(v.shape, v.dtype), placeholder)
    last = iterations + 2

    def body(k, state):
        lo, hi, g_a, g_b, _ = state
        interior = 0.5 * (lo + hi)
        final = jnp.where(g_a >= 0, a, jnp.where(g_b <= 0, b, interior))
        x = jnp.where(k == 0, a, jnp.where(k == 1, b, jnp.where(k == last, final, interior)))
        out = value_and_grad(x)
        g = out[1]
        g_a = jnp.where(k == 0, g, g_a)
        g_b = jnp.where(k == 1, g, g_b)
        halving = (k >= 2) & (k < last)
        go_right = g < 0  # still descending: the minimum is to the right
        lo = jnp.where(halving & go_right, interior, lo)
        hi = jnp.where(halving & ~go_right, interior, hi)
        return lo, hi, g_a, g_b, out

    lo, hi, g_a, g_b, ((value, (eq, risk)), gradient) = jax.lax.fori_loop(
        0, last + 1, body, (a, b, jnp.zeros_like(a), jnp.zeros_like(a), zeros))
    interior = 0.5 * (lo + hi)
    roll = jnp.where(g_a >= 0, a, jnp.where(g_b <= 0, b, interior))
    at_bound = ((roll <= low + 1e-9) & (g_a >= 0)) | ((roll >= high - 1e-9) & (g_b <= 0))
    return RollOptimum(roll=roll, cost=value, slip=eq.slip, slip_angle=eq.slip_angle,
                       risk=risk, gradient=gradient, at_bound=at_bound,
                       converged=eq.converged)


@eqx.filter_jit
def _optimise_batch(rover, soil, slope, mass, low, high, weights, coarse, iterations,
                    quadrature, max_steps, tol):
    def one(a, m):
        r = eqx.tree_at(lambda rv: rv.mass, rover, m)
        return _optimise_one(r, soil, a, low, high, weights, coarse, iterations, quadrature,
                             max_steps, tol)

    return jax.vmap(one)(slope, mass)


def optimal_roll(rover: Rover, soil: Soil, slope: ArrayLike, mass: ArrayLike | None = None, *,
                 weights: CostWeights = DEFAULT_WEIGHTS,
                 roll_range: tuple[float, float] | None = None, coarse: int = 17,
                 iterations: int = 30, quadrature: Quadrature = DEFAULT_QUADRATURE,
                 max_steps: int = 40, tol: float | None = None) -> RollOptimum:
    """The roll ψh minimising J (module docstring) over the reachable range, per condition.

    Args:
        rover: the rover (its `roll_min`, `roll_max` bound the search unless `roll_range`).
        soil: the soil.
        slope: slope angles α [rad], any shape S (broadcast with `mass`).
        mass: rover masses [kg], broadcasting with `slope` (default `rover.mass`).
        weights: the cost's reference scales.
        roll_range: (low, high) [rad] instead of the rover's range.
        coarse: grid points of the basin search; iterations: bisection halvings of the
            bracket (30 halve two grid spacings to below 1e-8 rad).

    Returns:
        A `RollOptimum` of shape S. The search is a batched, jitted, vmapped computation.
    """
    if not isinstance(rover, Rover) or not isinstance(soil, Soil):
        raise InputError("optimal_roll takes a terrajax.Rover and a terrajax.Soil.")
    if not isinstance(coarse, int) or coarse < 3:
        raise InputError(f"coarse must be an integer of at least 3, got {coarse!r}.")
    if not isinstance(iterations, int) or iterations < 1:
        raise InputError(f"iterations must be a positive integer, got {iterations!r}.")
    low, high = (rover.roll_min, rover.roll_max) if roll_range is None else roll_range
    low, high = float(low), float(high)
    if not (-math.pi / 2 < low < high < math.pi / 2):
        raise InputError(f"the roll range must satisfy -90° < low < high < 90°, got "
                         f"[{math.degrees(low):.3g}°, {math.degrees(high):.3g}°].")
    slope = np.asarray(slope, dtype=float)
    mass = np.asarray(rover.mass if mass is None else mass, dtype=float)
    if not np.all(np.isfinite(slope)) or np.any(np.abs(slope) >= math.pi / 2):
        raise InputError("every slope must be finite and within (-90, 90) degrees (in rad).")
    if np.any(mass <= 0) or not np.all(np.isfinite(mass)):
        raise InputError("every mass must be a positive number of kilograms.")
    shape = np.broadcast_shapes(slope.shape, mass.shape)
    dtype = jnp.result_type(float)
    if tol is None:
        tol = 1e-10 if dtype == jnp.float64 else 1e-5
    flat_slope = jnp.asarray(np.broadcast_to(slope, shape).reshape(-1), dtype)
    flat_mass = jnp.asarray(np.broadcast_to(mass, shape).reshape(-1), dtype)
    result = _optimise_batch(rover, soil, flat_slope, flat_mass, jnp.asarray(low, dtype),
                             jnp.asarray(high, dtype), weights, coarse, iterations, quadrature,
                             max_steps, tol)
    return jax.tree_util.tree_map(lambda v: v.reshape(shape), result)


@eqx.filter_jit
def _evaluate_batch(rover, soil, slope, roll, mass, weights, quadrature, max_steps, tol):
    def one(a, p, m):
        r = eqx.tree_at(lambda rv: rv.mass, rover, m)

        def cost(q):
            return _cost_and_equilibrium(r, soil, a, q, weights, quadrature, max_steps, tol)

        (value, (eq, risk)), grad = jax.value_and_grad(cost, has_aux=True)(p)
        return RollOptimum(roll=p, cost=value, slip=eq.slip, slip_angle=eq.slip_angle,
                           risk=risk, gradient=grad, at_bound=(p <= r.roll_min) |
                           (p >= r.roll_max), converged=eq.converged)

    return jax.vmap(one)(slope, roll, mass)


def evaluate_roll(rover: Rover, soil: Soil, slope: ArrayLike, roll: ArrayLike,
                  mass: ArrayLike | None = None, *, weights: CostWeights = DEFAULT_WEIGHTS,
                  quadrature: Quadrature = DEFAULT_QUADRATURE) -> RollOptimum:
    """J, its gradient and the equilibrium at given rolls (e.g. ψh = 0 or ψh = α, or a dense
    grid to check `optimal_roll`); slope, roll [rad] and mass [kg] broadcast together."""
    slope, roll = np.asarray(slope, dtype=float), np.asarray(roll, dtype=float)
    mass = np.asarray(rover.mass if mass is None else mass, dtype=float)
    shape = np.broadcast_shapes(slope.shape, roll.shape, mass.shape)
    dtype = jnp.result_type(float)
    flat = [jnp.asarray(np.broadcast_to(v, shape).reshape(-1), dtype) for v in (slope, roll, mass)]
    tol = 1e-10 if dtype == jnp.float64 else 1e-5
    result = _evaluate_batch(rover, soil, *flat, weights, quadrature, 40, tol)
    return jax.tree_util.tree_map(lambda v: v.reshape(shape), result)


#: The strategies `roll_strategies` compares, in its order.
ROLL_STRATEGIES = ("optimal", "levelled", "zero_roll")


def roll_strategies(rover: Rover, soil: Soil, slope: ArrayLike, mass: ArrayLike | None = None, *,
                    weights: CostWeights = DEFAULT_WEIGHTS,
                    quadrature: Quadrature = DEFAULT_QUADRATURE) -> dict:
    """The three roll strategies of a side slope: {"optimal": `optimal_roll`, "levelled": the
    body levelled (ψh = α, within the rover's roll range), "zero_roll": ψh = 0 (within it)},
    each a `RollOptimum` at every slope α [rad] (shape as `slope`) for the `mass` [kg]."""
    low, high = float(rover.roll_min), float(rover.roll_max)
    slope = np.asarray(slope, dtype=float)
    common = dict(weights=weights, quadrature=quadrature)
    return {"optimal": optimal_roll(rover, soil, slope, mass, **common),
            "levelled": evaluate_roll(rover, soil, slope, np.clip(slope, low, high), mass,
                                      **common),
            "zero_roll": evaluate_roll(rover, soil, slope, np.clip(0.0, low, high), mass,
                                       **common)}
