"""The two-axle equilibrium of the traverses' plant (`_rollout.py`): front and rear axle on
their own terrain, one slip ratio for the rigid chassis. Built of `_equilibrium`'s single-
condition pieces (its stated interface), solved by `_newton.root_solve` with the same
continuation stages.

Interface: `solve_axles`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ._equilibrium import (
    evaluate,
    finish,
    first_stage,
    project_unknowns,
    residual,
    residual_and_jacobian,
    stage_schedule,
    start_point,
)
from ._newton import root_solve, with_tangents_of

__all__ = ["solve_axles"]


def _project_axles(z):
    """Bounds of the coupled unknowns, each axle's as a single condition's."""
    return _coupled(jax.vmap(project_unknowns)(_axle_unknowns(z)))


#: Where each axle's unknowns (log h_up, log h_down, s, β) sit among the coupled ones.
_AXLE_COLUMNS = ((0, 1, 6, 2), (3, 4, 6, 5))


def _axle_unknowns(z):
    """(2, 4): each axle's (log h_up, log h_down, s, β) from the coupled unknowns."""
    return jnp.stack([jnp.stack([z[i] for i in columns]) for columns in _AXLE_COLUMNS])


def _coupled(per_axle):
    """(7,) coupled values from per-axle ones (2, 4) (or (2, 4, 7) → (7, 7)): the unknowns
    (log h_up, log h_down, β per axle, then s) from each axle's, or the equations, both
    axles' vertical (up, down) and lateral balances and the rover's longitudinal balance.
    The slip ratio's entry is the mean of the axles' (for the unknowns, both axles hold the
    same s; for the equations, each axle's row counts half the weight's share of the drawbar
    pull)."""
    return jnp.stack([per_axle[0, 0], per_axle[0, 1], per_axle[0, 3], per_axle[1, 0],
                      per_axle[1, 1], per_axle[1, 3], 0.5 * (per_axle[0, 2] + per_axle[1, 2])])


def _coupled_jacobian(per_axle):
    """∂(coupled equations)/∂z (7, 7) from each axle's ∂(Eq. 8)/∂(its unknowns) (2, 4, 4):
    an axle's rows depend on its own unknowns and the common slip ratio only. Placed into
    zeros, not summed with zero weights, so that a non-finite entry stays in its own place."""
    d = per_axle.shape[-1] + 3
    spread = jnp.stack([jnp.zeros((4, d), per_axle.dtype).at[:, list(columns)].set(per_axle[a])
                        for a, columns in enumerate(_AXLE_COLUMNS)])
    return _coupled(spread)


# Each axle's piece of `_equilibrium` (`residual`, `residual_and_jacobian`, `evaluate`),
# vmapped over the axles and jitted at module level: a traverse's solve traces them several
# times (the residual as custom_root's function and in its linearisation, the pieces again
# under each transformation of the step), and every trace after the first with the same
# shapes reuses the first's jaxpr.
@functools.partial(jax.jit, static_argnums=0)
def _per_axle(piece, rover, soils, slopes, rolls, grades, z, rule):
    """`piece(rover, soil, slope, roll, x, rule, grade)` of each axle (leading axis 2) at
    coupled unknowns z (7,): the residual (2, 4), the (Jacobian (2, 4, 4), residual, wheels)
    or the (residual, `ContactForces` of its two wheels)."""
    return jax.vmap(lambda so, a, p, g, x: piece(rover, so, a, p, x, rule, g))(
        soils, slopes, rolls, grades, _axle_unknowns(z))


def solve_axles(rover, soils, slopes, rolls, grades, init_x, has_init, quadrature, max_steps,
                 tol, active=True):
    """Front and rear axle in one equilibrium with a common slip ratio.

    The chassis is rigid and its wheels turn alike, so both axles move forward at one speed:
    one slip ratio s. Each axle carries half the weight on its own terrain (leading axis 2 of
    `soils`, `slopes`, `rolls`, `grades`: cross slope, roll relative to it, grade, soil) and
    balances its own vertical loads and side force (Eq. 8 per axle, each with its own β);
    the drawbar pull balances for the whole rover, Σ_axles (Fx_up + Fx_down) =
    (W/2)·Σ_axles sin(grade), so an axle on firm soil pulls one on loose soil along.
    Unknowns (7): (log h_up, log h_down, β) per axle and s. `init_x` (2, 4) are per-axle
    starts as `unknowns_of` gives them; `has_init` (2,) whether each is usable.

    Returns an `Equilibrium` with leading axis 2 (front, rear); each axle's residual is its
    own (vertical up, vertical down, the rover's longitudinal balance, lateral) [-], so the
    coupled solve converged where both axles did. The forces and residuals are the solver's
    last evaluation (where it is stale, the solve did not converge), with the model's tangents
    where differentiated (`with_tangents_of`): the model is compiled once per solve.
    """
    def axle_residuals(z, eps):
        rule = quadrature.with_slip_speed_eps(eps)
        return _per_axle(residual, rover, soils, slopes, rolls, grades, z, rule)

    def fn(z, eps):
        return _coupled(axle_residuals(z, eps))

    def jacobian(z, eps):
        # Each axle's Jacobian from its wheels' own tangents (`residual_and_jacobian`):
        # 3 per wheel, where `jax.jacfwd` of `fn` would push all 7 unknowns through both axles.
        rule = quadrature.with_slip_speed_eps(eps)
        jac, res, wheels = _per_axle(residual_and_jacobian, rover, soils, slopes, rolls, grades,
                                     z, rule)
        return _coupled_jacobian(jac), _coupled(res), (res, wheels)

    def model(rover, soils, slopes, rolls, grades, z):
        r, pair = _per_axle(evaluate, rover, soils, slopes, rolls, grades, z, quadrature)
        return r, pair.total

    starts = jax.vmap(lambda so, a, p, x0, has: start_point(rover, so, a, p, x0, has))(
        soils, slopes, rolls, init_x, has_init)
    guess = _coupled(starts)
    warm = jnp.all(has_init & jnp.all(jnp.isfinite(init_x), axis=-1))
    dtype = guess.dtype
    shapes = (jax.ShapeDtypeStruct((2, 4), dtype),
              (jax.ShapeDtypeStruct((2, 2, 3), dtype), jax.ShapeDtypeStruct((2, 2), bool)))
    z, iterations, (_, (r, (totals, wall)), current) = root_solve(
        fn, guess, stage_schedule(quadrature), max_steps, tol, _project_axles,
        (1.0, 1.0, 0.3, 1.0, 1.0, 0.3, 0.3), active, first_stage(warm), jacobian=jacobian,
        aux=shapes, last_evaluation=True)
    # The solver's last evaluation at z, with the model's tangents where differentiated.
    r, totals = with_tangents_of(model, (rover, soils, slopes, rolls, grades, z), (r, totals))
    res = r.at[:, 2].set(0.5 * (r[0, 2] + r[1, 2]))
    return jax.vmap(lambda so, a, p, g, x, rr, own, forces, valid: finish(
        rover, so, a, p, x, iterations, quadrature, max_steps, tol, g, rr,
        (own, (forces, valid), current)))(
        soils, slopes, rolls, grades, _axle_unknowns(z), res, r, totals, wall)
