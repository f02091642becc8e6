"""A fit's weights from the variance model estimated from the replicates, and their report."""

from __future__ import annotations

import math

import numpy as np

from ._fit_problem import Problem, mark_absent, present_rows
from ._fit_testbed import bed_parts
from ._statistics import estimated_variance
from ._variance import replicate_dof, variance_components

__all__ = ["component_weights", "variance_report"]


def component_weights(problem: Problem, campaign, soil_jacobian, residuals, weights):
    """The problem re-weighted by the variance model estimated from the replicates
    (`_variance.variance_components`), and the components of each data set ({"rover": ...,
    "testbed": ...}); or None where they cannot be estimated (no replicates, or a condition
    without sensitivities).

    Each run's σ² = SE² + σ0²_j + v²·spread of its condition, per channel j: σ0² the scatter
    that is the same at every condition, v the run-to-run variation of k and kφ, its spread
    v²·(∂y/∂log k)² + v²·(∂y/∂log kφ)² (the model `design` uses: a rover sliding far downhill
    scatters more than a levelled one), from the fit's own Jacobian (`soil_jacobian`,
    whitened, (rows, 4)) at the first estimate, and e = measured − model there (`residuals`,
    whitened, (rows,)). `weights` "components" estimates both kinds for the rover runs,
    "soil-variation" v alone; the test-bed runs always have both (σ0² their sensors'
    run-to-run offsets), and their known variance adds the measured slip's and load's errors
    carried through the model. Diagonal weights: the s–β correlation within a run is left to
    the cluster-robust covariance, which does not rely on the model for it."""
    present = present_rows(problem)
    scale = np.where(present, problem.sigma, 0.0)  # the rows without a measurement: 0
    spread = np.sum((soil_jacobian[:, :2] * scale[:, None]) ** 2, axis=1)
    errors = residuals * scale  # measured − model, unwhitened (sign aside)
    if not (np.all(np.isfinite(spread[present])) and np.all(np.isfinite(errors[present]))):
        return None
    spread, errors = np.where(present, spread, 0.0), np.where(present, errors, 0.0)
    sigma = problem.sigma.copy()
    estimated = []  # the replicate estimates' shares of σ² (`misfit_reference`)
    components = {}
    parts = _data_sets(problem, campaign, soil_jacobian, scale, present, weights)
    if parts is None:
        return None
    total = len(sigma)
    # a table's condition means: n runs whose SD the table gives (`se_estimates`)
    averaged, sd2 = np.ones(total), np.full(total, np.nan)
    for row, se2, nu in problem.se_estimates:
        averaged[row], sd2[row] = nu + 1, se2 * (nu + 1)
    for name, rows, index, se2, inputs2, channels, fixed in parts:
        here = present[rows]
        single = here & (averaged[rows] == 1)
        # a run's known variance: its SE² and its inputs' errors carried through the model; a
        # condition mean's SD holds its instrument's variance, and its inputs' errors (of the
        # mean) are added to σ² alone (they move the model, not the measured scatter)
        known2 = np.where(single, se2 + inputs2, 0.0)
        found = variance_components(index, errors[rows], spread[rows], known2, channels,
                                    fixed=fixed, present=here,
                                    summaries=(averaged[rows], sd2[rows]))
        if found is None:
            return None
        runs = len(index)
        extra = (np.repeat(found.fixed2, runs) + found.soil2 * spread[rows]) / averaged[rows]
        own = np.where(single, known2, inputs2)
        sigma[rows] = np.where(here, np.sqrt(own + extra), np.inf)
        components[name] = found
        first = slice(0, runs)  # the first channel's rows: the replicates' degrees of freedom
        one_run = averaged[rows][first] == 1
        dof = replicate_dof(index[one_run & here[first]]) + int(
            np.sum(averaged[rows][first][~one_run & here[first]] - 1))
        channel = [slice(j * runs, (j + 1) * runs) for j in range(channels)]
        if name == "rover":  # one v² for both channels (the same runs' soils), σ0² each
            estimated.append((found.soil2 * spread[rows] / sigma[rows] ** 2, dof))
            estimated += [(found.fixed2[j] / sigma[rows][channel[j]] ** 2, dof)
                          for j in range(channels) if found.fixed2[j] > 0]
        else:  # per channel: its offset and v² from that channel's replicate scatter
            share = extra / sigma[rows] ** 2
            estimated += [(share[channel[j]], dof) for j in range(channels)]
    if not np.all(sigma > 0):
        return None
    return _reweighted(problem, sigma, components, estimated), components


def _data_sets(problem: Problem, campaign, soil_jacobian, scale, present, weights):
    """Per data set (rover runs, test-bed runs): (name, its residual rows, each run's
    replicate group, the measurements' SE², the inputs' errors carried through the model
    (rows,), channels, whether σ0 is estimated); None where the inputs' errors are not
    finite."""
    n, m = problem.n_runs, problem.n_bed
    parts = []
    if n:
        se = np.concatenate([mark_absent(campaign.slip, campaign.slip_se)[1],
                             mark_absent(campaign.slip_angle, campaign.slip_angle_se)[1]])
        parts.append(("rover", slice(0, 2 * n), np.asarray(problem.data[3]), se**2,
                      np.zeros(2 * n), 2, weights == "components"))
    if m:
        bed_rows = slice(2 * n, None)
        # the measured slip's and load's errors, carried through the model
        inputs_se = np.asarray(problem.bed_input_se).T
        inputs2 = np.sum((soil_jacobian[bed_rows, 2:] * scale[bed_rows, None]
                          * np.tile(inputs_se, (len(problem.bed_se2) // m, 1))) ** 2, axis=1)
        if not np.all(np.isfinite(inputs2[present[bed_rows]])):
            return None
        channels = len(problem.bed_se2) // m
        parts.append(("testbed", bed_rows, problem.bed_index, problem.bed_se2, inputs2,
                      channels, True))
    return parts


def _reweighted(problem: Problem, sigma, components, estimated) -> Problem:
    """`problem` with each residual's σ (rows,) in its data, its test-bed runs and its
    misfit reference."""
    n, m = problem.n_runs, problem.n_bed
    data = problem.data[:6] + (sigma[:n], sigma[n:2 * n]) + problem.data[8:]
    bed = problem.bed
    if m:
        inputs, measured, _ = bed_parts(bed)
        bed = inputs + measured + tuple(sigma[2 * n + j * m:2 * n + (j + 1) * m]
                                        for j in range(len(measured)))
    bed_variation = math.sqrt(components["testbed"].soil2) if m else None
    return problem._replace(data=data, sigma=sigma, bed=bed, bed_variation=bed_variation,
                            estimated_variance=estimated_variance(estimated))


#: Channel names of each data set's fixed scatter, with their SI unit (the report's keys).
_CHANNELS = {"rover": ("slip", "slip_angle_rad"),
             "testbed": ("drawbar_pull_n", "side_force_n", "sinkage_m", "torque_nm")}


def variance_report(components, problem: Problem):
    """{data set: {component: {"value", "stderr", "upper95"}, "separable", "correlation"}} of
    the variance components estimated from the replicates (standard deviations: v relative,
    σ0 in the channel's SI unit; stderr by the delta method, NaN where σ̂² is within 1.96 of
    its standard errors of 0; upper95 the one-sided 95 % bound √(σ̂² + 1.645·SE(σ̂²))), or {}
    with pooled weights."""
    if components is None:
        return {}
    out = {}
    for name, found in components.items():
        channels = _CHANNELS[name][:len(found.fixed2)]
        keys = ["soil_variation"] + [("fixed_" if name == "rover" else "offset_") + c
                                     for c in channels]
        values = np.concatenate([[found.soil2], found.fixed2])
        se2 = np.sqrt(np.clip(np.diag(found.covariance), 0, None))
        report = {}
        for key, value2, err2, row in zip(keys, values, se2, found.covariance, strict=True):
            if not np.any(row):  # a component this weighting leaves out
                continue
            sd = math.sqrt(max(value2, 0.0))
            # the delta method's standard error only where the estimate stands clear of 0
            clear = value2 > 1.96 * err2
            report[key] = {"value": sd, "stderr": err2 / (2 * sd) if clear else math.nan,
                           "upper95": math.sqrt(max(value2 + 1.645 * err2, 0.0))}
        report["separable"] = found.separable
        report["correlation"] = found.correlation
        out[name] = report
    return out
