"""The variance model from the replicates and the lack-of-fit test: pure arithmetic on
replicates drawn with known components (no model)."""

import math

import numpy as np
import pytest

from terrajax._variance import lack_of_fit, variance_components


def _replicates(seed, n_cond=200, reps=4, offsets2=(0.2, 0.1, 1e-8, 4e-4), v2=0.03**2,
                spread_range=(0.1, 3.0)):
    """Replicate residuals with σ² = known + o_j² + v²·spread (channels = len(offsets2), the
    soil's share v²·spread between `spread_range` times the channel's o_j²), in
    `variance_components`' layout: (index, errors, spread, known, v², offsets²)."""
    rng = np.random.default_rng(seed)
    offsets2 = np.asarray(offsets2)
    index = np.repeat(np.arange(n_cond), reps)
    m = len(index)
    spread = np.concatenate([np.repeat(rng.uniform(*spread_range, n_cond) * o / v2, reps)
                             for o in offsets2])
    known = np.concatenate([np.full(m, 0.1 * o) for o in offsets2])
    var = known + np.repeat(offsets2, m) + v2 * spread
    y = np.concatenate([np.repeat(rng.normal(0, 10, n_cond), reps) for _ in offsets2])
    y = y + rng.normal(0, 1, len(y)) * np.sqrt(var)
    return index, y, spread, known, v2, offsets2


def test_the_variance_components_are_unbiased_with_honest_standard_errors():
    """Over 100 synthetic replicate sets (200 conditions × 4 runs, 4 channels), v² and each
    channel's fixed scatter σ0² are unbiased (the mean ratio to the truth within three of its
    standard errors of 1), each within 50 % in every set, and the standard errors the
    estimate reports match the scatter of the estimates between sets within 25 % (100 sets:
    a standard deviation's own error is about 7 %; 200 sets give ratios 0.99–1.06)."""
    found, reported = [], []
    for seed in range(100):
        index, y, spread, known, v2, offsets2 = _replicates(seed)
        est = variance_components(index, y, spread, known, len(offsets2))
        truth = np.concatenate([[v2], offsets2])
        found.append(np.concatenate([[est.soil2], est.fixed2]) / truth)
        reported.append(np.sqrt(np.diag(est.covariance)) / truth)
        assert est.separable
    found, reported = np.array(found), np.array(reported)
    error = found.std(axis=0, ddof=1) / np.sqrt(len(found))
    assert np.all(np.abs(found.mean(axis=0) - 1) < 3 * error), (found.mean(axis=0), error)
    assert np.all(np.abs(found - 1) < 0.5), found
    ratio = reported.mean(axis=0) / found.std(axis=0, ddof=1)
    assert np.all((ratio > 0.75) & (ratio < 1.25)), ratio
    # no replicates, no estimate
    assert variance_components(np.arange(len(index)), y, spread, known, 4) is None


def test_components_the_replicates_cannot_separate_are_called_so():
    """Where every condition has nearly the same sensitivity to the soil, the soil's variation
    and a fixed scatter move the replicates alike: the estimate says they are not separable.
    Estimating one kind alone is always separable, and the weighting's left-out kind is 0."""
    index, y, spread, known, *_ = _replicates(3, offsets2=(0.2, 0.1), spread_range=(1.0, 1.02))
    both = variance_components(index, y, spread, known, 2)
    assert not both.separable and both.correlation > 0.95
    alone = variance_components(index, y, spread, known, 2, fixed=False)
    assert alone.separable and np.all(alone.fixed2 == 0)
    assert np.all(alone.covariance[1:] == 0)
    varied = variance_components(*_replicates(3, offsets2=(0.2, 0.1))[:4], 2)
    assert varied.separable and varied.correlation < 0.95


def test_lack_of_fit_false_alarms_at_the_nominal_rate_and_catches_a_shift():
    """The F test of the condition means against the replicates' scatter: on residuals of a
    model that fits (whitened by a σ that is 3× too small, which a χ² test would flag every
    time), p < 0.01 in 0.4–1.8 % of 4000 sets (20 conditions × 3 runs, 2 fitted parameters);
    a shift of the means by 2 σ/√3 · (condition − mean)/std (non-centrality 80) is caught in
    over 95 %."""
    rng = np.random.default_rng(11)
    n_cond, reps, sets = 20, 3, 4000
    groups = np.repeat(np.arange(n_cond), reps)
    shift = np.linspace(-1, 1, n_cond) / np.linspace(-1, 1, n_cond).std() * 2.0 / math.sqrt(reps)
    null, caught = 0, 0
    for _ in range(sets):
        noise = rng.normal(0, 3.0, n_cond * reps)
        null += lack_of_fit(noise, groups, 2)[3] < 0.01
        caught += lack_of_fit(noise / 3.0 + shift[groups], groups, 2)[3] < 0.01
    assert 0.004 < null / sets < 0.018, null / sets
    assert caught / sets > 0.95, caught / sets
    # no replicates: no pure error, no test
    assert lack_of_fit(rng.normal(size=10), np.arange(10), 2) is None


def test_lack_of_fit_splits_chi2():
    """The lack of fit and the pure error add up to χ², with their degrees of freedom."""
    rng = np.random.default_rng(2)
    groups = np.repeat(np.arange(5), [2, 3, 4, 2, 3])
    r = rng.normal(size=len(groups))
    f, dof_lack, dof_pure, p = lack_of_fit(r, groups, 1)
    means = np.array([r[groups == g].mean() for g in range(5)])
    pure = sum(np.sum((r[groups == g] - means[g]) ** 2) for g in range(5))
    lack = sum(np.sum(groups == g) * means[g] ** 2 for g in range(5))
    assert pure + lack == pytest.approx(np.sum(r**2), rel=1e-12)
    assert (dof_lack, dof_pure) == (4, 9)
    assert f == pytest.approx((lack / 4) / (pure / 9), rel=1e-12) and 0 < p < 1
