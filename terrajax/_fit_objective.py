"""A fit's objective over every data kind: the problem built from rover and test-bed runs, and
the loss, gradient and Jacobian of a batch of starts, one compiled program per data kind."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._export import exported_programs
from ._fit_problem import Problem
from ._fit_rover import prepare_rover, rover_residuals
from ._fit_testbed import bed_residuals, bed_sinkages, prepare_bed

__all__ = ["bed_objective", "bed_sinkage_state", "cold_state", "evaluate_starts", "prepare",
           "rover_objective"]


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


def _masked(r, full, extra, robust):
    """(loss, gradient, residuals, Jacobian in u, soil Jacobian) of one data kind's residuals
    `r` (n,), from their Jacobian `full` (n, p + 2) in (u, log k, log kφ) and `extra` (n, 2),
    their derivatives in a test-bed run's measured slip and load (zero for rover runs)."""
    jac = full[:, :-2]
    soil_jac = jnp.concatenate([full[:, -2:], extra], axis=1)
    # NaN residuals (a condition without equilibrium at these parameters) make the loss large
    # but finite, so the line search backs off instead of failing.
    finite = jnp.isfinite(r) & jnp.all(jnp.isfinite(full), axis=1)
    r = jnp.where(finite, r, 1e3)
    jac = jnp.where(finite[:, None], jac, 0.0)
    soil_jac = jnp.where(finite[:, None], soil_jac, jnp.nan)
    if robust:
        return jnp.sum(jnp.log1p(r * r)), jac.T @ (2.0 * r / (1.0 + r * r)), r, jac, soil_jac
    return 0.5 * jnp.sum(r * r), jac.T @ r, r, jac, soil_jac


def rover_objective(u, soil, rover, data, params, kinds, robust, quadrature, state):
    """The rover runs' share of one start's (loss, gradient, residuals, Jacobian, soil
    Jacobian (with zero columns for the test bed's measured slip and load)) and their warm
    state (the conditions' solver unknowns, 4·n_conditions), from one solve and one forward
    pass at its roots (`rover_residuals`). `state` (4·n_conditions,): a previous evaluation's
    nearby unknowns, where the equilibria start where finite (fewer Newton iterations, the
    same roots)."""
    theta = jnp.concatenate([u, jnp.zeros(2, u.dtype)])
    n_conditions = data[0].shape[0]
    init_x = state.reshape(n_conditions, 4)
    r, full, x = rover_residuals(theta, soil, rover, data, params, kinds, quadrature,
                                 init_x, jnp.all(jnp.isfinite(init_x), axis=-1))
    return (*_masked(r, full, jnp.zeros((r.shape[0], 2), r.dtype), robust), x.reshape(-1))


def bed_objective(u, soil, bed, params, kinds, robust, quadrature, sinkages):
    """The test-bed runs' share, as `rover_objective`'s, with their soil Jacobian's columns
    for each run's measured slip and load, at the runs' sinkages [m] (n_bed,) at `u`
    (`bed_sinkage_state`), which are also the warm state."""
    theta = jnp.concatenate([u, jnp.zeros(2, u.dtype)])
    r, full, extra, sinkages = bed_residuals(theta, soil, bed, params, kinds, quadrature,
                                             sinkages=sinkages)
    return (*_masked(r, full, extra, robust), sinkages)


def bed_sinkage_state(u, soil, bed, params, kinds, quadrature, state):
    """Each test-bed run's sinkage [m] (n_bed,) at `u`, solved from `state` (n_bed,), a
    previous evaluation's (NaN: cold): `bed_sinkages`."""
    theta = jnp.concatenate([u, jnp.zeros(2, u.dtype)])
    return bed_sinkages(theta, soil, bed, params, kinds, quadrature, state)


def evaluate_starts(u, soil, rover, data, bed, params, kinds, robust, quadrature, state,
                    rows=None):
    """(loss (B,), gradient (B, p), residuals (B, n), their Jacobian (B, n, p), their
    sensitivity to log k and log kφ and to a test-bed run's measured slip and load
    (B, n, 4; zero for the rover runs), the warm state (B, `cold_state`'s layout)) of every
    start (rows of `u`, B of them), warm-started from `state` where finite. The residuals are
    the rover runs' (slip, slip angle), then the test-bed runs' (Fx, Fy, sinkage, torque).

    Each data kind is its own compiled program (`rover_objective`), the test bed's two: its
    runs' sinkage solves (`bed_sinkage_state`), then the residuals and Jacobian at those
    sinkages (`bed_objective`). Each is compiled once per problem shape, so repeated fits
    (coverage studies, design checks) reuse it, and kept across processes (`exported`); all
    are compiled (or loaded) at once, each on a thread: XLA's work releases the GIL, and its
    passes over one program run on one core. The rover runs' program runs on a thread of its
    own beside the test bed's (`Program.start`), each on a core. `rows` (B,) bool: the rows
    to evaluate (default all); the others cost nothing and come back NaN (a descent's
    finished rows, a line search's accepted ones)."""
    rows = np.ones(len(u), bool) if rows is None else np.asarray(rows, bool)
    split = 4 * data[0].shape[0]
    requests = []
    if split:
        requests.append(("fit_rover_runs", _rover_starts_traced,
                         (u, soil, rover, data, params, kinds, robust, quadrature,
                          state[:, :split], rows), tuple, None))
    if bed is not None:
        bed_state = state[:, split:]
        requests.append(("fit_testbed_sinkages", _bed_sinkages_traced,
                         (u, soil, bed, params, kinds, quadrature, bed_state, rows), tuple,
                         None))
        # compiled beside the others: the sinkages it takes are shaped as the state
        requests.append(("fit_testbed_runs", _bed_starts_traced,
                         (u, soil, bed, params, kinds, robust, quadrature, bed_state, rows),
                         tuple, None))
    programs = exported_programs(requests)
    rover_outputs = programs[0].start() if split else None  # beside the test bed's
    parts = []
    if bed is not None:
        sinkages = np.asarray(programs[-2](*requests[-2][2])[0])
        args = requests[-1][2]
        parts.append(programs[-1](*args[:-2], sinkages, rows))
    if split:
        parts.insert(0, rover_outputs())
    parts = [[np.asarray(a) for a in out] for out in parts]
    if len(parts) == 1:
        return tuple(parts[0])
    (rover_loss, rover_grad, *rover_rest), (bed_loss, bed_grad, *bed_rest) = parts
    return (rover_loss + bed_loss, rover_grad + bed_grad,
            *(np.concatenate(pair, axis=1) for pair in zip(rover_rest, bed_rest, strict=True)))


def _over_starts(one, u, state, rows):
    # jitted, so that the shapes' trace is the one the rows reuse (not a second trace)
    one = jax.jit(one)
    shapes = jax.eval_shape(one, u[0], state[0])

    def skipped(*_):
        return jax.tree_util.tree_map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes)

    # One row after another, so that a row not wanted is skipped, not computed and dropped
    # (under `vmap` a `cond` computes both branches).
    return jax.lax.map(lambda a: jax.lax.cond(a[2], one, skipped, *a[:2]), (u, state, rows))


def _rover_starts_traced(u, soil, rover, data, params, kinds, robust, quadrature, state, rows):
    return _over_starts(lambda v, s: rover_objective(v, soil, rover, data, params, kinds,
                                                     robust, quadrature, s), u, state, rows)


def _bed_starts_traced(u, soil, bed, params, kinds, robust, quadrature, state, rows):
    return _over_starts(lambda v, s: bed_objective(v, soil, bed, params, kinds, robust,
                                                   quadrature, s), u, state, rows)


def _bed_sinkages_traced(u, soil, bed, params, kinds, quadrature, state, rows):
    return _over_starts(lambda v, s: (bed_sinkage_state(v, soil, bed, params, kinds,
                                                        quadrature, s),), u, state, rows)
