"""Identification of soil parameters from measured slip and forces (weighted least squares):
`fit`, the entry point, and how its parts fit together.

Residuals per run: the model's prediction minus the measurement, whitened by the run's σ. A
rover run (`_fit_rover`) gives (slip, slip angle) from the rover's equilibrium at its (mass,
slope, roll); a single-wheel test-bed run (`_fit_testbed`) gives (Fx, Fy, sinkage, torque) at
its load and slip. The weights combine each run's standard error with the scatter the
replicates show: σ² = SE² + σ0² + v²·spread of the run's condition, σ0 a scatter that is the
same at every condition and v the relative variation of k and kφ, both estimated from the
replicates (`_fit_weights`), or one pooled scatter per channel (`weights="pooled"`).

The parts, in the order a fit runs them:

- `_fit_problem`: the `Problem` every evaluation needs, the bound transforms (log for fields
  positive by nature, projection for c, c_a ≥ 0 and 0 ≤ δ ≤ φ), the starting points;
- `_fit_objective`: the problem built from both data kinds, and the loss, gradient and
  Jacobian of a batch of starts, one compiled program per data kind (gradients through the
  implicit equilibrium);
- `_fit_descent`: the solvers (`LevenbergMarquardt`, `LBFGS`) and the batched descent with
  its line search; it runs twice, the second time with `_fit_weights`' per-run weights;
- `_fit_uncertainty`: the covariance (model-based or cluster-robust sandwich), the misfit
  tests (lack of fit against pure error; χ² against its reference) and the verdicts;
- `_fit_profile`: the profile-likelihood intervals;
- `_fit_result`: `FitResult` and its JSON (`_fit_summary`: its printed table).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from ._errors import InputError
from ._fit_descent import DEFAULT_SOLVER, LBFGS, Descent, LevenbergMarquardt, descend
from ._fit_objective import cold_state, evaluate_starts, prepare
from ._fit_problem import (
    Problem,
    clip_to_domain,
    natural_and_slope,
    present_rows,
    start_points,
    to_unconstrained,
)
from ._fit_profile import Profile, profile_intervals
from ._fit_result import FitDiagnostics, FitResult, RoverPredictions, TestbedPredictions
from ._fit_testbed import bed_channels
from ._fit_uncertainty import MISFIT_P_VALUE, Uncertainty, inseparable_pairs, uncertainty, verdicts
from ._fit_weights import component_weights, variance_report
from ._logs import Campaign
from ._outliers import find_outliers
from ._params import FITTABLE, Rover, Soil, with_fields
from ._quadrature import Quadrature
from ._results import FIT_RESULTS
from ._testbed import TestbedCampaign
from ._typing import Callback
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["fit", "FitResult", "FitDiagnostics", "RoverPredictions", "TestbedPredictions",
           "LevenbergMarquardt", "LBFGS", "WEIGHTS", "CONVERGED", "MAX_STEPS_REACHED",
           "MODEL_FAILED", "MISFIT_P_VALUE"]

#: `fit`'s weightings: the variance model estimated from the replicates (default), its
#: soil-variation part alone, or one pooled replicate scatter per channel.
WEIGHTS = ("components", "soil-variation", "pooled")


#: The `weights` each weighting reports in `FitDiagnostics.weights`.
_WEIGHTS_LABEL = {"components": "variance components", "soil-variation": "soil variation",
                  "pooled": "pooled"}


CONVERGED, MAX_STEPS_REACHED, MODEL_FAILED = (
    FIT_RESULTS.code(name) for name in ("converged", "max_steps", "model_failed"))


_CODES = FIT_RESULTS.names


def fit(campaign: Campaign | None, soil: Soil,
        params: tuple[str, ...] | list[str] = ("k", "delta", "ca"), rover: Rover | None = None, *,
        solver: LevenbergMarquardt | LBFGS = DEFAULT_SOLVER, robust: bool = False, starts: int = 3,
        seed: int = 0, quadrature: Quadrature = DEFAULT_QUADRATURE, profile: bool = True,
        weights: str = "components", curves: tuple | None = None, progress: bool | Callback = True,
        profile_progress: Callback = None, testbed: TestbedCampaign | None = None,
        outliers: str = "refuse", condition_slots: int | None = None,
        on_estimate: Callable[[FitResult], None] | None = None) -> FitResult:
    """Fit `params` (fields of `soil`) to the measured slip ratio and slip angle of `campaign`,
    and/or the measured forces and sinkage of single-wheel `testbed` runs.

    Args:
        campaign: runs from `read_campaign` (or a `Campaign` built by hand); None for a fit of
            test-bed runs alone.
        soil: the starting soil; fields not in `params` stay fixed at its values.
        params: names of scalar `Soil` fields to fit (see `FITTABLE`).
        rover: the rover (default El-Dorado-II-A), or a sequence of one per run (a campaign
            of several rovers); each run's mass replaces the rover's.
        solver: the descent, with its stopping rules: `LevenbergMarquardt()` (default;
            Gauss–Newton on the whitened residuals, the Jacobian coming through the implicit
            equilibrium, damped) or `LBFGS()` (optax's L-BFGS directions); both take
            `max_steps`, `gtol`, `xtol`, `ftol` and use a backtracking line search on the loss.
        robust: use a Cauchy loss (ρ(r) = log(1 + r²)) instead of squares, against outliers.
        starts: number of starting points, evaluated together in one compiled call (the first
            is `soil` itself, the others perturb it by factors drawn in [1/3, 3] in the
            natural scale); a start that has converged costs nothing more.
        seed: the seed of those perturbations.
        quadrature: the contact's discretisation (`Quadrature`).
        profile: compute profile-likelihood intervals (`interval95`; without it they are the
            Wald intervals).
        weights: "components" (default): each run's σ² = SE² + σ0² + v²·spread of its
            condition, σ0² a scatter per channel that is the same at every condition and v
            the run-to-run variation of k and kφ, both estimated from the replicates
            (`component_weights`; the descent runs twice, the second time from the first's
            end with these weights); "soil-variation": the same with σ0 = 0 for the rover
            runs; "pooled": σ² = SE² + the replicates' pooled scatter, the same at every
            condition. Without replicates all three are SE² alone.
        curves: optional (run index (M,), roll [rad] (M,)): the fitted model is also
            evaluated at each run's rover, mass and slope with these rolls (a plot's curves;
            `RoverPredictions.curve_slip`), with the fit's own compiled evaluation, so a plot adds
            no compilation.
        progress: True (default): a line on stderr per descent iteration and per batch of
            the profiles' constrained fits; False or None: silent; or a callback(iteration,
            max_steps, best_loss) of the descent.
        profile_progress: optional callback(points done, points planned) of the profiles
            (with `progress=True`, the printed lines').
        testbed: optional test-bed runs from `read_testbed`: their residuals (Fx, Fy,
            sinkage, each whitened by its σ) join the rover runs' in one weighted least-squares
            problem (one soil for both; the test bed's run-to-run soil variation is
            estimated apart from the sandbox's).
        on_estimate: optional callback(result), called once with the `FitResult` as it
            stands before the profile intervals are computed (Wald intervals, as with
            `profile=False`; without a profile, the final result). Its estimate, predictions,
            weights and curves are the final result's, so a caller can draw or save them
            while the profiles run (the command line renders its figures meanwhile).
        outliers: "refuse" (default): a run whose measurement sits far from its replicates
            (`find_outliers`: a unit mistake, a failed run) stops the fit with an
            `InputError` naming it, before it can inflate the variance model that would hide
            it; leave such runs out with `without_outliers`, or "keep" them.

    Returns:
        A `FitResult`.
    """
    params = _check_arguments(campaign, soil, params, solver, weights, starts, testbed)
    _check_options(campaign, testbed, outliers, progress, profile_progress, condition_slots,
                   on_estimate)
    campaign, problem, run_rover, curves = _problem_of(campaign, soil, params, rover, robust,
                                                       quadrature, testbed, curves,
                                                       condition_slots)
    line, progress, profile_progress = _progress_callbacks(progress, profile_progress)
    # One batch width for the starts and the profile's grid, so the same compiled programs
    # serve both (the padding repeats the first start and is never evaluated).
    width = max(starts, 2)
    problem, run, best, history, iterations, components = _two_passes(
        problem, campaign, starts, width, seed, weights, solver, progress)
    curve = (None, None) if curves is None else _curves(problem, run.u[best], campaign,
                                                        run_rover, *curves, width)
    found = _estimate(problem, run, best, iterations, components)
    if profile and found.code != MODEL_FAILED:
        if on_estimate is not None:
            on_estimate(_result(problem, run, best, found, history, iterations, components,
                                curve, starts, weights, testbed))
        found = _with_profile(problem, run, best, found, width, solver, profile_progress)
    result = _result(problem, run, best, found, history, iterations, components, curve,
                     starts, weights, testbed)
    if line is not None:
        line.end()
    if on_estimate is not None and found.profiled is None:
        on_estimate(result)
    return result


def _problem_of(campaign, soil, params, rover, robust, quadrature, testbed, curves,
                condition_slots=None):
    """(the campaign (empty for None), the `Problem`, each run's rover index, the checked
    `curves`), refusing data that cannot determine `params`."""
    campaign = Campaign(runs=()) if campaign is None else campaign
    n_runs = len(campaign.runs)
    n_bed = 0 if testbed is None else len(testbed.runs)
    rovers, run_rover = _distinct_rovers(rover, n_runs)
    if 2 * n_runs + 3 * n_bed <= len(params):
        raise InputError(f"{n_runs + n_bed} runs cannot determine {len(params)} parameters.")
    curves = None if curves is None else _check_curves(curves, n_runs)
    problem = prepare(campaign, soil, params, rovers, run_rover, robust, quadrature, testbed,
                      condition_slots)
    measured = int(np.sum(present_rows(problem)))
    if measured <= len(params):
        raise InputError(f"{measured} measured values cannot determine {len(params)} "
                         "parameters.")
    return campaign, problem, run_rover, curves


class _Estimate(NamedTuple):
    """The estimate and what is known of it (`_estimate`)."""

    theta: np.ndarray  # (p,) natural values
    code: int  # `FIT_RESULTS`
    uncertainty: Uncertainty
    wald: dict  # name → (low, high)
    profiled: Profile | None
    failure: str | None
    verdict: dict
    reason: dict


def _estimate(problem: Problem, run: Descent, best, iterations, components) -> _Estimate:
    """The best start's estimate in the natural parameters, its convergence code, covariance
    and misfit tests, Wald intervals, and the verdicts on them."""
    soil, params = problem.soil, problem.params
    u_best = run.u[best]
    theta, dtheta_du = np.array([natural_and_slope(k, u_best[i], soil)
                                 for i, k in enumerate(problem.kinds)]).T
    res = run.residuals[best]
    code = CONVERGED if run.converged else MAX_STEPS_REACHED
    if not np.all(np.isfinite(res)) or np.any(np.abs(res) >= 1e3):
        code = MODEL_FAILED
    # the Jacobian in the natural parameters: chain rule through the bound transforms
    unc = uncertainty(problem, res, run.jacobian[best] / dtheta_du[None, :],
                      None if components is None else (run.soil_jacobian[best], components))
    se = unc.stderr
    wald = {p: clip_to_domain(p, theta[i] - 1.96 * se[i], theta[i] + 1.96 * se[i], soil)
            for i, p in enumerate(params)}
    failure = _failure(code, iterations, unc)
    verdict, reason = verdicts(params, theta, se, wald, unc.correlation, problem.scales, False,
                               soil, failure)
    return _Estimate(theta=theta, code=code, uncertainty=unc, wald=wald, profiled=None,
                     failure=failure, verdict=verdict, reason=reason)


def _with_profile(problem: Problem, run: Descent, best, found: _Estimate, width, solver,
                  profile_progress) -> _Estimate:
    """`found` with profile-likelihood intervals, and the verdicts on those."""
    unc, theta = found.uncertainty, found.theta
    se = unc.stderr
    model_var = np.diag(unc.model_covariance)
    scale = np.where(model_var > 0, se**2 / np.where(model_var > 0, model_var, 1.0), 1.0)
    # the profile's constrained fits: the default descent, stopping at the fit's ftol
    profiled = profile_intervals(problem, run.u[best], run.warm_state[best], theta, se,
                                 np.maximum(scale, 1e-12), float(run.value[best]), width,
                                 LevenbergMarquardt(ftol=solver.ftol), profile_progress,
                                 run.jacobian[best])
    verdict, reason = verdicts(problem.params, theta, se, profiled.interval, unc.correlation,
                               problem.scales, True, problem.soil, found.failure)
    return found._replace(profiled=profiled, verdict=verdict, reason=reason)


def _result(problem: Problem, run: Descent, best, found: _Estimate, history, iterations,
            components, curve, starts, weights, testbed) -> FitResult:
    """The `FitResult` of the estimate: the model at every run (from the whitened residuals
    and the weights) beside the estimate, its uncertainty and the variance model."""
    params, theta, unc, profiled = problem.params, found.theta, found.uncertainty, found.profiled
    n_runs, n_bed = problem.n_runs, problem.n_bed
    res = run.residuals[best]
    present = present_rows(problem)
    predicted = np.where(present, res * np.where(present, problem.sigma, 0.0)
                         + problem.measured, np.nan)  # NaN: no measurement to invert
    channels = 0 if testbed is None else len(bed_channels(testbed))
    bed_predicted = predicted[2 * n_runs:].reshape(channels, n_bed)
    bed_sigma = problem.sigma[2 * n_runs:].reshape(channels, n_bed)
    bed = None if not n_bed else TestbedPredictions(
        predicted_drawbar_pull=bed_predicted[0], predicted_side_force=bed_predicted[1],
        predicted_sinkage=bed_predicted[2], sigma_drawbar_pull=bed_sigma[0],
        sigma_side_force=bed_sigma[1], sigma_sinkage=bed_sigma[2],
        **({} if channels < 4 else dict(predicted_torque=bed_predicted[3],
                                        sigma_torque=bed_sigma[3])))
    rover = None if not n_runs else RoverPredictions(
        predicted_slip=predicted[:n_runs], predicted_slip_angle=predicted[n_runs:2 * n_runs],
        sigma_slip=problem.sigma[:n_runs], sigma_slip_angle=problem.sigma[n_runs:2 * n_runs],
        curve_slip=curve[0], curve_slip_angle=curve[1])
    diagnostics = FitDiagnostics(
        iterations=iterations, starts=starts, loss_history=np.array(history),
        loss=float(run.value[best]), chi2=unc.chi2, dof=unc.dof,
        chi2_per_dof=unc.chi2 / unc.dof, p_value=unc.p_value, misfit=unc.misfit,
        information_eigenvalues=unc.information_eigenvalues, covariance_kind=unc.kind,
        profile_found_lower_loss=bool(profiled is not None and profiled.lower_loss),
        weights=_WEIGHTS_LABEL[weights] if components is not None else "pooled",
        sigma_replicate=problem.sigma_replicate,
        soil_variation=(math.sqrt(components["rover"].soil2)
                        if components is not None and "rover" in components else None),
        testbed_soil_variation=problem.bed_variation if n_bed else None,
        variance=variance_report(components, problem), sigma_dof=unc.sigma_dof,
        lack_of_fit=unc.lack_of_fit, misfit_kind=unc.misfit_kind,
        chi2_parts={kind: (float(np.sum(res[rows] ** 2)), int(np.sum(present[rows])))
                    for kind, rows in (("rover", slice(0, 2 * n_runs)),
                                       ("testbed", slice(2 * n_runs, None)))
                    if len(res[rows])})
    return FitResult(
        params=params, estimate={p: float(theta[i]) for i, p in enumerate(params)},
        stderr={p: float(unc.stderr[i]) for i, p in enumerate(params)},
        covariance=unc.covariance, correlation=unc.correlation,
        interval95=found.wald if profiled is None else profiled.interval,
        wald_interval95=found.wald,
        interval_kind="profile likelihood" if profiled is not None else "Wald",
        profile=None if profiled is None else profiled.values,
        soil=with_fields(problem.soil, params, [float(v) for v in theta]),
        verdict=found.verdict, reason=found.reason, code=_CODES[found.code],
        diagnostics=diagnostics, rover_runs=rover, testbed_runs=bed,
        inseparable=inseparable_pairs(params, unc), failure=found.failure)


def _progress_callbacks(progress, profile_progress):
    """(the printed line or None, the descent's callback, the profiles' callback) of `fit`'s
    `progress` and `profile_progress`."""
    if progress is True:
        from ._progress import IterationLine, fit_progress_lines

        line = IterationLine()
        progress, printed = fit_progress_lines(line)
        return line, progress, printed if profile_progress is None else profile_progress
    return None, None if progress is False else progress, profile_progress


def _curves(problem: Problem, u_best, campaign, run_rover, runs, rolls, width):
    """The model's (s, β) at the fitted soil for each (run's rover, mass, slope; roll), by the
    fit's own compiled evaluation (`_in_condition_slots`), so nothing new is compiled."""
    conditions = (np.asarray(campaign.mass[runs], float), np.asarray(campaign.slope[runs], float),
                  np.asarray(rolls, float), np.asarray(run_rover)[runs])
    x, _, _ = _in_condition_slots(problem, u_best, conditions, width)
    return x[:, 2], x[:, 3]


def _in_condition_slots(problem: Problem, u, conditions, width):
    """(solver unknowns (M, 4), ∂(s, β)/∂u (M, 2, p), ∂(s, β)/∂(log k, log kφ) (M, 2, 2)) at
    M conditions (mass [kg] (M,), slope [rad], roll [rad], rover index (M,)) for the descent
    coordinates `u` (p,), by the fit's own compiled evaluation: the conditions go into its
    n_conditions slots (the last batch padded with its first), and its runs are set to
    measure nothing (σ = 1) at slots 0, 1, ..., so that the first n_conditions rows of each
    channel's Jacobian are the slots' sensitivities. NaN where a condition has no
    equilibrium. A call reads as many slots as there are runs at most (fewer runs than
    slots: `condition_slots` beyond the campaign's runs)."""
    n, n_runs = problem.n_conditions, problem.n_runs
    per_call = min(n, n_runs)
    total = len(conditions[0])
    x_all, jac_all, soil_all = (np.full((total, 4), np.nan), np.full((total, 2, len(u)), np.nan),
                                np.full((total, 2, 2), np.nan))
    index = np.arange(n_runs) % n
    zeros, ones = np.zeros(n_runs), np.ones(n_runs)
    u_rows = np.repeat(np.asarray(u, float)[None, :], width, axis=0)
    cold = cold_state(problem, width)
    for start in range(0, total, per_call):
        picked = np.arange(start, min(start + per_call, total))
        fill = np.concatenate([picked, np.full(n - len(picked), picked[0])])
        mass, slope, roll, rover_index = (np.asarray(c)[fill] for c in conditions)
        # the descent's compiled rover-runs program, without the test bed's
        data = (np.asarray(mass, float), np.asarray(slope, float), np.asarray(roll, float),
                index, zeros, zeros, ones, ones, np.asarray(rover_index, int))
        out = evaluate_starts(u_rows, problem.soil, problem.rover, data, None,
                              problem.params, problem.kinds, problem.robust,
                              problem.quadrature, cold, np.arange(width) == 0)
        m = len(picked)
        jac, soil_jac = np.asarray(out[3])[0], np.asarray(out[4])[0]
        x_all[picked] = np.asarray(out[5])[0][:4 * n].reshape(n, 4)[:m]
        jac_all[picked] = np.stack([jac[:m], jac[n_runs:n_runs + m]], axis=1)
        soil_all[picked] = np.stack([soil_jac[:m, :2], soil_jac[n_runs:n_runs + m, :2]], axis=1)
    return x_all, jac_all, soil_all


def fitted_sensitivities(campaign: Campaign, soil: Soil, params, rover: Rover | None,
                         estimate: dict, conditions) -> tuple[np.ndarray, np.ndarray]:
    """(∂(s, β)/∂params (M, 2, p) in their natural units, ∂(s, β)/∂(log k, log kφ)
    (M, 2, 2)) at `conditions` (M, 3) = (mass [kg], slope [rad], roll [rad]) for the soil
    `estimate` (name → value) of `fit(campaign, soil, params, rover=rover)`, through that
    fit's compiled evaluation (nothing new is compiled); NaN where a condition has no
    equilibrium. `rover`: one rover (None: El-Dorado-II-A)."""
    params = tuple(params)
    _, problem, _, _ = _problem_of(campaign, soil, params, rover, False, DEFAULT_QUADRATURE,
                                   None, None)
    u = np.array([to_unconstrained(k, estimate[p], problem.soil)
                  for p, k in zip(params, problem.kinds, strict=True)])
    slope_du = np.array([natural_and_slope(k, u[i], problem.soil)[1]
                         for i, k in enumerate(problem.kinds)])
    conditions = np.asarray(conditions, float).reshape(-1, 3)
    _, jac, soil_jac = _in_condition_slots(
        problem, u, (conditions[:, 0], conditions[:, 1], conditions[:, 2],
                     np.zeros(len(conditions), int)), 2)
    return jac / slope_du, soil_jac


def _check_arguments(campaign, soil, params, solver, weights, starts, testbed=None):
    """`fit`'s arguments checked before any work; returns `params` as a tuple."""
    if testbed is not None and not isinstance(testbed, TestbedCampaign):
        raise InputError("testbed must be a terrajax TestbedCampaign (from read_testbed).")
    if campaign is None and testbed is None:
        raise InputError("fit needs rover runs (campaign), test-bed runs (testbed), or both.")
    if campaign is not None and not isinstance(campaign, Campaign):
        raise InputError("campaign must be a terrajax Campaign (from read_campaign).")
    if not isinstance(soil, Soil):
        raise InputError(f"soil must be a terrajax.Soil, got {type(soil).__name__}.")
    params = tuple(params)
    if not params:
        raise InputError("params must name at least one Soil field to fit.")
    for name in params:
        if name not in FITTABLE:
            raise InputError(f"cannot fit '{name}': fittable fields are "
                             f"{', '.join(FITTABLE)}.")
    if len(set(params)) != len(params):
        raise InputError("params lists a field twice.")
    for name in params:
        if name.startswith("lam") and int(name[3:]) >= soil.lam.shape[-1]:
            count = soil.lam.shape[-1]
            raise InputError(f"cannot fit '{name}': the soil's λ(s) has {count} "
                             f"coefficient{'s' if count > 1 else ''} (lam0 to lam{count - 1}).")
    if not isinstance(solver, (LevenbergMarquardt, LBFGS)):
        raise InputError("solver must be terrajax.LevenbergMarquardt(...) or "
                         f"terrajax.LBFGS(...), got {type(solver).__name__}.")
    if weights not in WEIGHTS:
        raise InputError(f"weights must be one of {', '.join(map(repr, WEIGHTS))}, got "
                         f"{weights!r}.")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise InputError("starts must be a positive integer.")
    batched = [f.name for f in dataclasses.fields(soil)
               if f.name != "lam" and np.ndim(getattr(soil, f.name)) > 0]
    if batched or np.ndim(soil.lam) != 1:
        raise InputError("soil must be one soil (scalar fields, lam a 1-D sequence), not a "
                         "batch: fit each soil on its own.")
    return params


def _check_options(campaign, testbed, outliers, progress, profile_progress,
                   condition_slots=None, on_estimate=None):
    """`fit`'s `outliers`, progress and `condition_slots` arguments checked, and the outliers
    refused, before any work."""
    if condition_slots is not None and (isinstance(condition_slots, bool)
                                        or not isinstance(condition_slots, int)
                                        or condition_slots < 1):
        raise InputError(f"condition_slots must be a positive integer or None, got "
                         f"{condition_slots!r}.")
    if outliers not in ("refuse", "keep"):
        raise InputError(f"outliers must be 'refuse' or 'keep', got {outliers!r}.")
    for name, value in (("progress", progress), ("profile_progress", profile_progress)):
        if not (value is None or isinstance(value, bool) or callable(value)):
            raise InputError(f"{name} must be True, False, None or a callback, got "
                             f"{type(value).__name__}.")
    if on_estimate is not None and not callable(on_estimate):
        raise InputError(f"on_estimate must be a callback or None, got "
                         f"{type(on_estimate).__name__}.")
    if outliers == "refuse":
        found = find_outliers(campaign, testbed)
        if found:
            raise InputError(f"{found[0].describe()}; leave it out "
                             "(terrajax.without_outliers) or fit with outliers='keep'.")


def _check_curves(curves, n_runs):
    """`fit`'s `curves` as (run indices (M,) int, rolls (M,) [rad]), checked."""
    runs, rolls = (np.asarray(v).reshape(-1) for v in curves)
    if runs.shape != rolls.shape or not runs.size or not np.issubdtype(runs.dtype, np.integer) \
            or np.any((runs < 0) | (runs >= n_runs)) or not np.all(np.abs(rolls) < np.pi / 2):
        raise InputError("curves must be (run indices, rolls [rad]) of one length, each "
                         "index a run of the campaign and each roll within ±90°.")
    return runs, rolls


def _two_passes(problem, campaign, starts, width, seed, weights, solver, progress):
    """The descent from every start with the pooled weights, then (with `weights`
    "components" or "soil-variation" and replicates to estimate the variance model from)
    again from where each start ended with the per-run weights (`component_weights`).
    Returns (the problem as last weighted, the last `Descent`, the best start, loss history,
    iterations, the variance components per data set (None: pooled weights))."""
    u0 = start_points(problem, starts, seed)
    u0 = np.concatenate([u0, np.repeat(u0[:1], width - starts, axis=0)])
    cold = cold_state(problem, width)
    padding = np.arange(width) >= starts  # rows that only fill the batch
    run = descend(problem, u0, cold, solver, progress=progress, rows=~padding)
    best = _best_start(run, starts)
    history, iterations, components = list(run.history), run.iterations, None
    reweighted = (component_weights(problem, campaign, run.soil_jacobian[best],
                                    run.residuals[best], weights)
                  if weights != "pooled" else None)
    if reweighted is not None:
        problem, components = reweighted

        def second_progress(it, total, loss):
            progress(iterations + it, iterations + total, loss)

        run = descend(problem, run.u, run.warm_state, solver,
                      progress=None if progress is None else second_progress, rows=~padding)
        best = _best_start(run, starts)
        history += run.history
        iterations += run.iterations
    return problem, run, best, history, iterations, components


def _distinct_rovers(rover, n_runs):
    """(the distinct rovers, each run's index into them) from one rover or one per run."""
    if rover is None:
        rover = Rover.el_dorado_2a()
    if isinstance(rover, Rover):
        return [rover], np.zeros(n_runs, int)
    run_rovers = list(rover)
    if len(run_rovers) != n_runs or not all(isinstance(r, Rover) for r in run_rovers):
        raise InputError(f"rover must be a terrajax.Rover or a sequence of one per run "
                         f"({n_runs}), got {len(run_rovers)} items.")
    distinct, index = [], []
    for r in run_rovers:
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(r)]
        for j, d in enumerate(distinct):
            if all(np.array_equal(a, np.asarray(b))
                   for a, b in zip(leaves, jax.tree_util.tree_leaves(d), strict=True)):
                index.append(j)
                break
        else:
            distinct.append(r)
            index.append(len(distinct) - 1)
    return distinct, np.array(index)


def _best_start(run: Descent, starts):
    """Index of the start (among the first `starts` rows) with the lowest finite loss."""
    value = run.value[:starts]
    return int(np.nanargmin(np.where(np.isfinite(value), value, np.inf)))


def _failure(code, iterations, unc: Uncertainty):
    """Why a fit is not a result (None if it is one): not converged, or no finite covariance."""
    if code != CONVERGED:
        return f"the fit ended with code '{_CODES[code]}' after {iterations} iterations"
    if not np.all(np.isfinite(unc.covariance)) or not np.all(
            (unc.stderr > 0) & np.isfinite(unc.stderr)):
        return "the covariance is singular or not finite (a parameter the data cannot move)"
    return None
