"""The two-axle equilibrium of the traverses' plant (`_rollout.py`): front and rear axle on
their own terrain, one slip ratio for the rigid chassis. Built of `_equilibrium`'s single-
condition pieces (its stated interface), solved by `_newton.root_solve` with the same
continuation stages.

Interface: `solve_axles`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._equilibrium import (
    finish,
    first_stage,
    project_unknowns,
    residual,
    stage_schedule,
    start_point,
)
from ._newton import root_solve

__all__ = ["solve_axles"]


def _project_axles(z):
    """Bounds of the coupled unknowns, each axle's as a single condition's."""
    return _coupled(jax.vmap(project_unknowns)(_axle_unknowns(z)))


def _coupled(per_axle):
    """(7,) coupled unknowns from per-axle ones (2, 4); s from the front axle's."""
    return jnp.stack([per_axle[0, 0], per_axle[0, 1], per_axle[0, 3], per_axle[1, 0],
                      per_axle[1, 1], per_axle[1, 3], per_axle[0, 2]])


def _axle_unknowns(z):
    """(2, 4): each axle's (log h_up, log h_down, s, β) from the coupled unknowns."""
    return jnp.stack([jnp.stack([z[0], z[1], z[6], z[2]]), jnp.stack([z[3], z[4], z[6], z[5]])])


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
    coupled solve converged where both axles did.
    """
    def axle_residuals(z, eps):
        rule = quadrature.with_slip_speed_eps(eps)
        return jax.vmap(lambda so, a, p, g, x: residual(rover, so, a, p, x, rule, g))(
            soils, slopes, rolls, grades, _axle_unknowns(z))

    def fn(z, eps):
        r = axle_residuals(z, eps)
        return jnp.stack([r[0, 0], r[0, 1], r[0, 3], r[1, 0], r[1, 1], r[1, 3],
                          0.5 * (r[0, 2] + r[1, 2])])

    starts = jax.vmap(lambda so, a, p, x0, has: start_point(rover, so, a, p, x0, has))(
        soils, slopes, rolls, init_x, has_init)
    guess = _coupled(starts).at[6].set(0.5 * (starts[0, 2] + starts[1, 2]))
    warm = jnp.all(has_init & jnp.all(jnp.isfinite(init_x), axis=-1))
    z, iterations = root_solve(fn, guess, stage_schedule(quadrature), max_steps, tol,
                               _project_axles,
                               (1.0, 1.0, 0.3, 1.0, 1.0, 0.3, 0.3), active,
                               first_stage(warm), trials="residual")
    r = axle_residuals(z, quadrature.slip_speed_eps)
    longitudinal = 0.5 * (r[0, 2] + r[1, 2])
    res = r.at[:, 2].set(longitudinal)
    return jax.vmap(lambda so, a, p, g, x, rr: finish(rover, so, a, p, x, iterations,
                                                       quadrature, max_steps, tol, g, rr))(
        soils, slopes, rolls, grades, _axle_unknowns(z), res)
