"""The run-to-run variance model of a fit, estimated from the replicates, and the tests that
replicates make possible.

A run's residual (measured − model) scatters for three reasons: its own measurement error
(the log's standard error, known), a scatter of the rig that is the same at every condition
(motion-capture alignment, start-up, the operator; a force sensor's zero drift) and the soil,
whose k and kφ differ from run to run by a relative v and move a condition's outputs by its
sensitivity to them. So each run i of condition c has, per channel j,

    σ²_i = SE²_i + σ0²_j + v²·spread_c,j,      spread_c,j = (∂y/∂log k)² + (∂y/∂log kφ)²,

with every component ≥ 0 (`variance_components`). The replicates estimate σ0² and v² by the
method of moments: each condition with n_c > 1 runs gives, per channel,

    (Σ_i (e_i − ē_c)² − (1 − 1/n_c)·Σ_i SE²_i) / (n_c − 1) = σ0²_j + v²·spread_c,j,

e the residuals at a first estimate. The equations are solved by non-negative least squares,
each weighted by the inverse standard deviation of its left side, √((n_c − 1)/2) / its
predicted variance, iterated (`REWEIGHTINGS`); the same weights give the components'
covariance. Where the spreads barely differ between conditions the two kinds of scatter
cannot be told apart (`SEPARABLE_CORRELATION`); the model then says so, and the weights,
which are what matter for the fit, are still the best the replicates support.

`lack_of_fit` is the classical test that replicates allow: the scatter of the condition means
about the model against the replicates' own scatter, an F ratio that does not depend on how
the weights were scaled.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._statistics import f_survival

__all__ = ["VarianceComponents", "variance_components", "lack_of_fit", "replicate_sigma",
           "replicate_dof", "nonnegative_lstsq", "gross_outliers", "REWEIGHTINGS",
           "SEPARABLE_CORRELATION", "OUTLIER_SCALES"]

#: Reweightings of the moment equations' least squares (the estimate settles within three).
REWEIGHTINGS = 4
#: |correlation| of two components' estimates above which the replicates cannot separate them.
SEPARABLE_CORRELATION = 0.95


class VarianceComponents(NamedTuple):
    """The variance model of one data set, estimated from its replicates.

    - `soil2`: v², the squared relative run-to-run variation of k and kφ [-].
    - `fixed2`: (channels,) σ0², each channel's scatter that is the same at every condition
      [the channel's unit²].
    - `covariance`: (1 + channels, 1 + channels) covariance of (v², σ0²_1, ...) (the
      components a weighting leaves out have zero rows).
    - `correlation`: the largest |correlation| between the estimate of v² and one of σ0²
      (NaN where only one kind is estimated).
    - `separable`: whether the replicates tell the soil's variation from the fixed scatter
      (False where `correlation` exceeds `SEPARABLE_CORRELATION` or the equations are
      singular; True where only one kind is estimated).
    """

    soil2: float
    fixed2: np.ndarray
    covariance: np.ndarray
    correlation: float
    separable: bool


def variance_components(index, errors, spread, known2, channels, *, soil=True, fixed=True,
                        present=None, summaries=None):
    """The variance components of a data set from its replicates, or None (no condition has
    two runs, or no solution).

    Args:
        index: (m,) each run's condition (replicate group).
        errors: (channels·m,) each run's residual measured − model (channel-major), the model
            at the run's own inputs.
        spread: (channels·m,) each run's sensitivity to the soil (its condition's).
        known2: (channels·m,) each run's known variance (its standard error², and its inputs'
            errors carried through the model).
        channels: how many channels the rows hold.
        soil, fixed: which components to estimate (the others are held at 0).
        present: (channels·m,) which rows hold a measurement (default all): the others are
            left out of their condition's scatter.
        summaries: optional ((channels·m,) replicates n a row averages, (channels·m,) their
            SD² [unit²]): a row with n > 1 (a table's condition mean) gives its own equation,
            SD² = σ0²_j + v²·spread, with n − 1 degrees of freedom (its instrument's variance
            is part of the SD), and joins no group.
    """
    index = np.asarray(index, dtype=int)
    m = len(index)
    present = np.ones(channels * m, bool) if present is None else np.asarray(present, bool)
    if not (soil or fixed):
        return None
    n_rows, sd2 = ((np.ones(channels * m), np.full(channels * m, np.nan)) if summaries is None
                   else (np.asarray(summaries[0], float), np.asarray(summaries[1], float)))
    rows, target, floor, dof, scale, equations = [], [], [], [], [], []
    for j in range(channels):
        part = slice(j * m, (j + 1) * m)
        yj, kj, spj, here = errors[part], known2[part], spread[part], present[part]
        summary = here & (n_rows[part] > 1) & np.isfinite(sd2[part])
        single = here & ~summary
        counts = np.bincount(index[single], minlength=int(index.max()) + 1 if m else 0)
        unit = [1.0 if k == j else 0.0 for k in range(channels)]
        lhs = []
        for c in np.flatnonzero(counts > 1):
            runs = (index == c) & single
            lhs.append((np.sum((yj[runs] - yj[runs].mean()) ** 2)
                        - (1 - 1 / counts[c]) * kj[runs].sum()) / (counts[c] - 1))
            rows.append([spj[runs][0]] + unit)
            floor.append(kj[runs].mean())
            dof.append(counts[c] - 1)
        first = len(lhs)
        for i in np.flatnonzero(summary):
            lhs.append(sd2[part][i])
            rows.append([spj[i]] + unit)
            dof.append(n_rows[part][i] - 1)
        # a summary's SD holds its instrument's variance, unknown apart: a small floor keeps
        # the reweighting finite where the components predict no scatter
        if len(lhs) > first:
            floor += [1e-3 * float(np.mean(lhs[first:]))] * (len(lhs) - first)
        target += lhs
        scale += [1.0 / max(float(np.mean(np.abs(lhs))), 1e-300) if lhs else 1.0] * len(lhs)
        equations.append(len(lhs))
    if not rows:
        return None
    a, b = np.array(rows), np.array(target)
    floor, root_dof = np.array(floor), np.sqrt(0.5 * np.array(dof, dtype=float))
    # a channel without replicates has no equation: its fixed scatter is not estimated
    allowed = np.array([soil] + [fixed and count > 0 for count in equations])
    a = a * allowed[None, :]
    weight = np.array(scale) * root_dof
    found = None
    # A replicate variance's error is proportional to the variance itself: iteratively
    # reweighted (each equation by 1 / its predicted standard deviation).
    for _ in range(REWEIGHTINGS):
        found = nonnegative_lstsq(a * weight[:, None], b * weight)
        if found is None:
            return None
        weight = root_dof / np.maximum(floor + a @ found, 1e-300)
    covariance, correlation, separable = _component_covariance(a * weight[:, None], allowed)
    return VarianceComponents(soil2=float(found[0]), fixed2=found[1:], covariance=covariance,
                              correlation=correlation, separable=separable)


def _component_covariance(weighted, allowed):
    """((components, components) covariance, largest |corr(v², σ0²_j)|, separable) of the
    components' estimates from the weighted moment equations (the weights are the inverse
    standard deviations of their left sides, so (AᵀA)⁻¹ is the covariance)."""
    k = len(allowed)
    free = np.flatnonzero(allowed)
    cov = np.zeros((k, k))
    info = weighted[:, free].T @ weighted[:, free]
    if np.linalg.matrix_rank(info) < len(free):
        return np.full((k, k), np.nan), math.nan, False
    cov[np.ix_(free, free)] = np.linalg.inv(info)
    if not (allowed[0] and allowed[1:].any()):
        return cov, math.nan, True
    se = np.sqrt(np.diag(cov))
    corr = [abs(cov[0, j]) / (se[0] * se[j]) for j in range(1, k)
            if allowed[j] and se[0] > 0 and se[j] > 0]
    correlation = max(corr) if corr else math.nan
    return cov, correlation, bool(not corr or correlation <= SEPARABLE_CORRELATION)


def lack_of_fit(residuals, groups, n_params, pure_error=(0.0, 0)):
    """(F, dof of the lack of fit, dof of the pure error, p-value) of the whitened
    `residuals` (rows,) grouped by `groups` (rows,) (a channel of one condition's replicates),
    or None where there is no pure error or no lack-of-fit degree of freedom.

    χ² splits into the pure error Σ (r_i − r̄_g)² (Σ (n_g − 1) dof: the replicates' scatter)
    and the lack of fit Σ n_g·r̄²_g (groups − `n_params` dof: how far the condition means sit
    from the model). Their mean squares' ratio is F-distributed when the model describes the
    condition means, whatever the scale of the weights. `pure_error`: (sum of squares,
    degrees of freedom) of replicates summarised elsewhere (a table's condition means: Σ
    (n − 1)·SD²/(n·σ²) of their whitened scatter), added to the pure error."""
    residuals = np.asarray(residuals, dtype=float)
    _, label, counts = np.unique(np.asarray(groups), return_inverse=True, return_counts=True)
    means = np.bincount(label, residuals) / counts
    pure = float(np.sum((residuals - means[label]) ** 2)) + float(pure_error[0])
    dof_pure = int(np.sum(counts - 1)) + int(pure_error[1])
    dof_lack = len(counts) - n_params
    if dof_pure <= 0 or dof_lack <= 0 or not pure > 0:
        return None
    lack = float(np.sum(counts * means**2))
    ratio = (lack / dof_lack) / (pure / dof_pure)
    return ratio, dof_lack, dof_pure, f_survival(ratio, dof_lack, dof_pure)


def replicate_sigma(keys, values):
    """Pooled within-condition standard deviation of `values` grouped by `keys` (a missing
    value, NaN, left out)."""
    groups = {}
    for k, v in zip(keys, values, strict=True):
        if math.isfinite(v):
            groups.setdefault(k, []).append(v)
    ss, dof = 0.0, 0
    for vs in groups.values():
        if len(vs) > 1:
            ss += float(np.sum((np.asarray(vs) - np.mean(vs)) ** 2))
            dof += len(vs) - 1
    return math.sqrt(ss / dof) if dof > 0 else 0.0


def replicate_dof(index):
    """Σ_c (n_c − 1) over the conditions (`index`: each run's) with replicates: the degrees
    of freedom of a variance estimated from the replicates' scatter."""
    counts = np.bincount(np.asarray(index, dtype=int))
    return int(np.sum(counts[counts > 1] - 1))


def nonnegative_lstsq(a, b):
    """argmin ‖a x − b‖ over x ≥ 0 (a few unknowns: the best of the non-negative solutions on
    every active set), or None."""
    best = None
    unknowns = a.shape[1]
    for mask in range(1, 2**unknowns):
        free = [k for k in range(unknowns) if mask >> k & 1]
        coef, *_ = np.linalg.lstsq(a[:, free], b, rcond=None)
        if np.any(coef < 0):
            continue
        full = np.zeros(unknowns)
        full[free] = coef
        cost = float(np.sum((a @ full - b) ** 2))
        if best is None or cost < best[0]:
            best = (cost, full)
    return None if best is None else best[1]


#: A run's value further than this many robust scatters (`gross_outliers`) from the median of
#: its condition is a gross error (a unit mistake, a failed run), not scatter: the shipped
#: campaigns' largest deviation is 4.9 of them (data/second_rover), a wheel speed logged in rpm
#: as rad/s hundreds (`tests/test_variance.py`).
OUTLIER_SCALES = 20.0


def gross_outliers(index, values):
    """[(run, channel, value, its condition's median, deviation in robust scatters)] of the
    runs whose value lies more than `OUTLIER_SCALES` robust scatters from the median of its
    condition, in conditions of at least three runs.

    `index` (m,): each run's condition; `values` (channels, m) (NaN: not measured). A
    channel's robust scatter is 1.4826 × the largest, over its conditions, median absolute
    deviation from the condition's median: one wild run of three cannot move its condition's
    median or MAD, and the largest of them covers the conditions that scatter most (the
    scatter differs between conditions by an order of magnitude)."""
    index = np.asarray(index, dtype=int)
    values = np.asarray(values, dtype=float)
    found = []
    for j, y in enumerate(values):
        groups = []
        for c in np.unique(index):
            runs = np.flatnonzero((index == c) & np.isfinite(y))
            if len(runs) >= 3:
                median = float(np.median(y[runs]))
                groups.append((runs, median, float(np.median(np.abs(y[runs] - median)))))
        scale = 1.4826 * max((mad for _, _, mad in groups), default=0.0)
        if not scale > 0:
            continue
        for runs, median, _ in groups:
            for i in runs:
                deviation = abs(y[i] - median) / scale
                if deviation > OUTLIER_SCALES:
                    found.append((int(i), j, float(y[i]), median, float(deviation)))
    return found
