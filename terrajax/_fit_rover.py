"""The rover runs' part of a fit: their conditions and weights, and their whitened residuals
(slip, slip angle) with the Jacobian through the implicit equilibrium."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._equilibrium import solve_many_sensitivity, unknowns_of
from ._errors import InputError
from ._fit_problem import (
    Problem,
    mark_absent,
    se_estimates,
    se_shares,
    varied_fields,
    varied_values,
)
from ._logs import Campaign
from ._params import FITTABLE
from ._statistics import estimated_variance
from ._variance import replicate_dof, replicate_sigma

__all__ = ["prepare_rover", "rover_residuals"]


def rover_residuals(u, soil, rover, data, params, kinds, quadrature, init_x, has_init):
    """Whitened residuals (slip, then slip angle) of every run, shape (2·n_runs,), their
    Jacobian in `u` (2·n_runs, p + 2), and each condition's solver unknowns (n_conditions, 4)
    to warm-start the next evaluation from (`init_x`, `has_init` (n_conditions,): the
    previous ones, and whether they are usable). `rover` holds the campaign's distinct
    rovers stacked (leading axis R); each condition names its own (`data`'s last entry).

    `u` (p + 2,) holds the descent coordinates, then two log-multipliers of the soil's k and
    kφ (zero in every call): their Jacobian columns are the sensitivities of the run-to-run
    soil-variation model (`component_weights`), had in the same pass. The Jacobian is
    the implicit function's (`solve_many_sensitivity`): s and β are two of the solver's
    unknowns. Its tangents go along the soil fields that `u` sets (`varied_values`), then
    the chain rule gives the columns in `u`."""
    mass, slope, roll, index, slip, slip_angle, sigma_s, sigma_b, rover_index = data
    names = varied_fields(params)
    values, dvalues_du = varied_values(u, soil, params, kinds)

    def make(shared, b):
        rovers, so = shared
        mi, ai, pi, ri = b
        rv = jax.tree_util.tree_map(lambda leaf: leaf[ri], rovers)
        return eqx.tree_at(lambda r: r.mass, rv, mi), so, ai, pi, 0.0

    eq, dx = solve_many_sensitivity(make, (rover, soil), names, values,
                                    (mass, slope, roll, rover_index), init_x, has_init,
                                    quadrature, 40, 1e-10)
    dx = dx @ dvalues_du  # (conditions, 4, p + 2)
    per_condition = jax.tree_util.tree_map(lambda leaf: leaf[rover_index], rover)
    x = unknowns_of(eq, per_condition, roll)
    residuals = jnp.concatenate([(eq.slip[index] - slip) / sigma_s,
                                 (eq.slip_angle[index] - slip_angle) / sigma_b])
    jacobian = jnp.concatenate([dx[index, 2] / sigma_s[:, None],
                                dx[index, 3] / sigma_b[:, None]])
    return residuals, jacobian, x


def prepare_rover(campaign, soil, params, rovers, run_rover, robust, quadrature,
                  condition_slots=None) -> Problem:
    """The problem of the rover runs: conditions (a condition: rover, mass, slope, roll), the
    run → condition index, and the weights σ² = SE² + σ²_rep. `rovers`: the distinct rovers;
    `run_rover` (n_runs,) each run's index into them; `campaign` None: no rover runs.
    `condition_slots`: pad the conditions to this many with copies of the first (`fit`'s)."""
    campaign = Campaign(runs=()) if campaign is None else campaign
    mass, slope, roll = campaign.mass, campaign.slope, campaign.roll
    keys = list(zip(np.asarray(run_rover), np.round(mass, 6), np.round(slope, 8),
                    np.round(roll, 8), strict=True))
    unique = sorted(set(keys))
    index = np.array([unique.index(k) for k in keys])
    cond = np.array(unique, dtype=float).reshape(-1, 4)
    if condition_slots is not None and len(cond):
        if condition_slots < len(cond):
            raise InputError(f"condition_slots={condition_slots} is fewer than the campaign's "
                             f"{len(cond)} distinct conditions (rover, mass, slope, roll).")
        cond = np.concatenate([cond, np.repeat(cond[:1], condition_slots - len(cond), axis=0)])
    sig_rep = (replicate_sigma(keys, campaign.slip), replicate_sigma(keys, campaign.slip_angle))
    # a value a table leaves out: measured 0 with σ = inf, so its residual and Jacobian are 0
    slip, slip_se = mark_absent(campaign.slip, campaign.slip_se)
    slip_angle, slip_angle_se = mark_absent(campaign.slip_angle, campaign.slip_angle_se)
    sigma_s = np.sqrt(slip_se**2 + sig_rep[0] ** 2)
    sigma_b = np.sqrt(slip_angle_se**2 + sig_rep[1] ** 2)
    # NumPy arrays: the compiled evaluation takes them as they are (no transfer programs)
    data = (cond[:, 1], cond[:, 2], cond[:, 3], index, slip, slip_angle, sigma_s, sigma_b,
            cond[:, 0].astype(int))
    stacked = jax.tree_util.tree_map(lambda *leaves: np.stack([np.asarray(v) for v in leaves]),
                                     *rovers)
    runs = campaign.runs
    problem = Problem(
        soil=soil, rover=stacked, params=params, kinds=tuple(FITTABLE[p][0] for p in params),
        scales=np.array([FITTABLE[p][1] for p in params]), data=data,
        sigma=np.concatenate([sigma_s, sigma_b]), measured=np.concatenate([slip, slip_angle]),
        n_conditions=len(cond), n_runs=len(runs), sigma_replicate=sig_rep,
        robust=robust, quadrature=quadrature,
        se_estimates=tuple(se_estimates(runs, ("slip", "slip_angle"), 0)))
    problem = problem._replace(estimated_variance=estimated_variance(
        [(sig_rep[0] ** 2 / sigma_s**2, replicate_dof(index)),
         (sig_rep[1] ** 2 / sigma_b**2, replicate_dof(index))]
        + se_shares(problem, problem.sigma)) if len(index) else ())
    return problem
