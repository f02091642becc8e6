"""Survival functions and the misfit test's reference distribution, in plain Python (host
arithmetic: a compiled special function would cost a compilation per run)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["chi2_survival", "f_survival", "misfit_reference", "estimated_variance"]


def estimated_variance(parts):
    """`_fit._Problem.estimated_variance` from [(share of each residual's σ² that one replicate
    estimate makes (its rows,), that estimate's degrees of freedom), ...]: the same pairs,
    the shares as floats in [0, 1] (a σ of 0 shares nothing)."""
    return tuple((np.clip(np.nan_to_num(np.asarray(sh, dtype=float), nan=0.0), 0.0, 1.0),
                  float(nu)) for sh, nu in parts)


def misfit_reference(dof, estimated_variance, rows=None):
    """(ν, b): the misfit test refers χ²/dof / b to F(dof, ν)·ν/(ν − 2), where part of the
    residuals' σ² was estimated from the replicates; (inf, 1), the χ²(dof) reference, where
    none was. ν: the effective degrees of freedom of the estimated σ (`FitDiagnostics.sigma_dof`).
    `rows`: how many residuals there are (default: the estimates' rows added up; give it where
    several estimates share a residual's σ², or some residuals have none).

    A σ² of which the part `share` is a replicate estimate with ν_g degrees of freedom
    carries that estimate's relative error (variance 2/ν_g) into every residual of its group
    g. That adds Σ_g (S_g/dof)²·2/ν_g to the variance 2/dof of χ²/dof (S_g the sum of group
    g's shares), and ν = 1 / Σ_g (S_g/dof)²/ν_g gives F(dof, ν) that variance
    (Satterthwaite's approximation); it raises χ²/dof's mean by the factor
    b = mean over the residuals of 1 + 2·share²/(ν_g − 2) (1/σ̂² overestimates 1/σ²), which
    the test divides out, F's own mean ν/(ν − 2) put back. Where one estimate makes all of
    σ² this is the F test. Matching both moments keeps the false-alarm rate within
    0.85–1.2 % of the nominal 1 % over the cases of `tests/test_fit.py` (the variance alone:
    up to 1.4 %). Without it, a test bed whose σ are mostly the replicates' (ν_g = 192 per
    channel) raised the misfit flag in 3 of 20 campaigns of its own model
    (`benchmarks/README.md`)."""
    if estimated_variance is None:
        return math.inf, 1.0
    inverse = sum((float(np.sum(share)) / dof) ** 2 / nu
                  for share, nu in estimated_variance if nu > 0)
    if rows is None:  # the estimates' rows cover every residual once
        rows = sum(len(share) for share, _ in estimated_variance)
    inflation = 1.0 + sum(float(np.sum(2 * share**2 / (nu - 2)))
                          for share, nu in estimated_variance if nu > 2) / max(rows, 1)
    return (1.0 / inverse if inverse > 0 else math.inf), inflation


def f_survival(ratio, dof1, dof2):
    """P(F(dof1, dof2) > ratio) in plain Python (the regularised incomplete beta
    I_{dof2/(dof2 + dof1·ratio)}(dof2/2, dof1/2) by its continued fraction); χ²(dof1)/dof1's
    where dof2 is inf."""
    if math.isinf(dof2):
        return chi2_survival(ratio * dof1, dof1)
    if not (dof1 > 0 and dof2 > 0) or math.isnan(ratio):
        return math.nan
    if ratio <= 0:
        return 1.0
    if math.isinf(ratio):
        return 0.0
    return _incomplete_beta(0.5 * dof2, 0.5 * dof1, dof2 / (dof2 + dof1 * ratio))


def _incomplete_beta(a, b, x):
    """The regularised incomplete beta I_x(a, b), 0 ≤ x ≤ 1 (Lentz's continued fraction, on
    the side of x where it converges fast; relative error ~1e-14)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    if x > (a + 1) / (a + b + 2):
        return 1.0 - _incomplete_beta(b, a, 1.0 - x)
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (tiny if abs(d) < tiny else d)
    h = d
    for m in range(1, 10_000):
        for numerator in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                          -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + numerator * d
            d = 1.0 / (tiny if abs(d) < tiny else d)
            c = 1.0 + numerator / c
            c = tiny if abs(c) < tiny else c
            h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    return math.exp(log_front) * h / a


def chi2_survival(chi2, dof):
    """P(χ²(dof) > chi2), the regularised upper incomplete gamma Q(dof/2, chi2/2), in plain
    Python (a series below a + 1, Lentz's continued fraction above; relative error ~1e-15):
    host arithmetic, where a compiled special function would cost a compilation per run."""
    a, x = 0.5 * dof, 0.5 * chi2
    if x == math.inf:
        return 0.0
    if not (a > 0 and x >= 0 and math.isfinite(x)):
        return math.nan
    if x == 0:
        return 1.0
    log_prefix = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1:
        term = total = 1.0 / a
        for n in range(1, 10_000):
            term *= x / (a + n)
            total += term
            if abs(term) < abs(total) * 1e-17:
                break
        return max(0.0, 1.0 - math.exp(log_prefix) * total)
    tiny = 1e-300
    b = x + 1.0 - a
    c, d = 1.0 / tiny, 1.0 / b
    h = d
    for n in range(1, 10_000):
        an = -n * (n - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return math.exp(log_prefix) * h
