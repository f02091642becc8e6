"""A fit's objective over every data kind: the problem built from rover and test-bed runs, and
the loss, gradient and Jacobian of a batch of starts in one compiled evaluation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._export import exported
from ._fit_problem import Problem
from ._fit_rover import prepare_rover, rover_residuals
from ._fit_testbed import bed_residuals, prepare_bed

__all__ = ["cold_state", "evaluate_starts", "objective", "prepare"]


def prepare(campaign, soil, params, rovers, run_rover, robust, quadrature,
            testbed=None, condition_slots=None) -> Problem:
    """The problem of a fit of rover runs (`campaign`, `prepare_rover`), test-bed runs
    (`testbed`, a `TestbedCampaign`: `prepare_bed`) or both: the residuals are the rover runs'
    (slip, slip angle) followed by the test-bed runs' (Fx, Fy, sinkage, and the torque where
    logged). `condition_slots`: `fit`'s."""
    problem = prepare_rover(campaign, soil, params, rovers, run_rover, robust, quadrature,
                            condition_slots)
    return problem if testbed is None else prepare_bed(problem, testbed)


def cold_state(problem: Problem, width):
    """The warm state of `width` starts that have none (NaN): per start, each condition's
    solver unknowns (n_conditions × 4), then each test-bed run's sinkage [m] (n_bed)."""
    return np.full((width, 4 * problem.n_conditions + problem.n_bed), np.nan)


def objective(u, soil, rover, data, bed, params, kinds, robust, quadrature, state):
    """(loss, gradient, residuals, Jacobian of the residuals, their sensitivity to log k and
    log kφ and to a test-bed run's measured slip and load (residuals, 4; zero for the rover
    runs), the warm state) of one start, from one solve and one forward pass
    of the residual at its roots (`rover_residuals`); the Jacobian also gives the covariance.
    `state` (`cold_state`'s layout) is a previous evaluation's nearby: the equilibria and the
    test-bed sinkages start from it where it is finite (fewer Newton iterations, the same
    roots); the returned one is this evaluation's."""
    theta = jnp.concatenate([u, jnp.zeros(2, u.dtype)])
    n_conditions = data[0].shape[0]
    init_x = state[:4 * n_conditions].reshape(n_conditions, 4)
    parts, x, sinkages = [], init_x, state[4 * n_conditions:]
    if n_conditions:  # rover runs
        r, full, x = rover_residuals(theta, soil, rover, data, params, kinds, quadrature,
                                     init_x, jnp.all(jnp.isfinite(init_x), axis=-1))
        parts.append((r, full, jnp.zeros((r.shape[0], 2), r.dtype)))
    if bed is not None:  # test-bed runs
        *bed_part, sinkages = bed_residuals(theta, soil, bed, params, kinds, quadrature,
                                            sinkages)
        parts.append(tuple(bed_part))
    state = jnp.concatenate([x.reshape(-1), sinkages])
    r = jnp.concatenate([q[0] for q in parts])
    full = jnp.concatenate([q[1] for q in parts])
    jac = full[:, :-2]
    soil_jac = jnp.concatenate([full[:, -2:], jnp.concatenate([q[2] for q in parts])], axis=1)
    # NaN residuals (a condition without equilibrium at these parameters) make the loss large
    # but finite, so the line search backs off instead of failing.
    finite = jnp.isfinite(r) & jnp.all(jnp.isfinite(full), axis=1)
    r = jnp.where(finite, r, 1e3)
    jac = jnp.where(finite[:, None], jac, 0.0)
    soil_jac = jnp.where(finite[:, None], soil_jac, jnp.nan)
    if robust:
        return (jnp.sum(jnp.log1p(r * r)), jac.T @ (2.0 * r / (1.0 + r * r)), r, jac, soil_jac,
                state)
    return 0.5 * jnp.sum(r * r), jac.T @ r, r, jac, soil_jac, state


def evaluate_starts(u, soil, rover, data, bed, params, kinds, robust, quadrature, state,
                    rows=None):
    """`objective` for every start (rows of `u`), warm-started from `state` (starts, the
    `cold_state` layout) where finite; compiled once per problem shape, so repeated fits
    (coverage studies, design checks) reuse it, and kept across processes (`exported`).
    `rows` (starts,) bool: the rows to evaluate (default all); the others cost nothing and
    come back NaN (a descent's finished rows, a line search's accepted ones)."""
    rows = np.ones(len(u), bool) if rows is None else np.asarray(rows, bool)
    return exported("fit_evaluation", _evaluate_starts_traced,
                    (u, soil, rover, data, bed, params, kinds, robust, quadrature, state, rows))


def _evaluate_starts_traced(u, soil, rover, data, bed, params, kinds, robust, quadrature,
                            state, rows):
    def one(v, s):
        return objective(v, soil, rover, data, bed, params, kinds, robust, quadrature, s)

    shapes = jax.eval_shape(one, u[0], state[0])

    def skipped(*_):
        return jax.tree_util.tree_map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes)

    # One row after another, so that a row not wanted is skipped, not computed and dropped
    # (under `vmap` a `cond` computes both branches).
    return jax.lax.map(lambda a: jax.lax.cond(a[2], one, skipped, *a[:2]), (u, state, rows))
