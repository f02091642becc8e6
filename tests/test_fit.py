"""Identification: recovery of known parameters, uncertainty, validation, CLI outputs."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import terrajax as tj

DATA = Path(__file__).parents[1] / "data" / "sandbox"
TRUE = {"k": 0.025, "delta": math.radians(15.0), "ca": 250.0}  # data/README.md


@pytest.fixture(scope="module")
def subset():
    """Two panels of the shipped campaign (10 conditions x 3 runs): a quicker fit."""
    campaign = tj.read_campaign(DATA)
    runs = tuple(r for r in campaign.runs if round(math.degrees(r.slope)) in (10, 20)
                 and r.mass < 30)
    return tj.Campaign(runs=runs)


def test_fit_recovers_k_and_delta_within_intervals(subset):
    result = tj.fit(subset, tj.Soil.toyoura(ca=TRUE["ca"]), ("k", "delta"), starts=1)
    assert result.code == "converged"
    for p in ("k", "delta"):
        lo, hi = result.interval95[p]
        assert lo <= TRUE[p] <= hi, (p, result.estimate[p], result.interval95[p])
        assert result.verdict[p] == "determined"
    # the loss decreased and the predictions are close to the data
    assert result.loss_history[-1] < result.loss_history[0]
    assert np.max(np.abs(result.predicted_slip - subset.slip)) < 0.02
    assert result.covariance.shape == (2, 2)
    assert np.allclose(np.diag(result.correlation), 1.0)
    assert 0.3 < result.chi2_per_dof < 3.0


def test_fit_validation(subset):
    with pytest.raises(ValueError, match="cannot fit 'colour'"):
        tj.fit(subset, tj.Soil.toyoura(), ("colour",))
    with pytest.raises(ValueError, match="twice"):
        tj.fit(subset, tj.Soil.toyoura(), ("k", "k"))
    with pytest.raises(ValueError, match="Campaign"):
        tj.fit([1, 2], tj.Soil.toyoura(), ("k",))


def test_cli_fit_writes_json_and_plot(tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    for f in sorted(DATA.glob("m23.8_a20_*.csv")):
        (folder / f.name).write_text(f.read_text())
    (folder / "broken.csv").write_text("# mass_kg: 23.8\nnot,a,log\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "terrajax.cli", "fit", str(folder),
                           "--params", "k", "--starts", "1", "--skip-bad", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "skipped" in proc.stderr and "broken.csv" in proc.stderr
    payload = json.loads((out / "fit.json").read_text())
    assert payload["params"] == ["k"]
    assert len(payload["runs"]) == 15
    assert payload["skipped"][0]["path"].endswith("broken.csv")
    assert (out / "fit.png").stat().st_size > 10_000
    assert "determined" in proc.stdout
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries


PANELS = [(23.8, 10.0, r) for r in (0.0, 5.0, 10.0, 15.0, 20.0)] + \
    [(23.8, 20.0, r) for r in (0.0, 5.0, 10.0, 15.0, 20.0)]


def simulated(tmp_path, seed, truth):
    """A two-panel synthetic campaign (10 conditions x 3 runs) on the soil `truth`."""
    from terrajax._synthetic import simulate_campaign

    folder = tmp_path / f"campaign_{seed}"
    simulate_campaign(seed, folder, conditions=PANELS, truth=truth)
    return tj.read_campaign(folder)


def test_misfit_is_flagged_for_a_different_model_and_not_for_the_same(tmp_path):
    """A campaign whose soil has a constant exit-angle coefficient (λ = 0.82 at every slip;
    the fitted model keeps MODEL.md's λ(s)) cannot be described by any k, δ, c_a: the fit says
    so and widens its covariance. A campaign of the same model raises no flag."""
    from terrajax._synthetic import true_soil

    same = tj.fit(simulated(tmp_path, 7, true_soil()), tj.Soil.toyoura(), ("k", "delta", "ca"),
                  starts=1, profile=False)
    assert same.code == "converged"
    assert not same.misfit and same.p_value > 0.01, (same.chi2_per_dof, same.p_value)
    assert "misfit" not in same.covariance_kind

    other = tj.fit(simulated(tmp_path, 7, true_soil().replace(lam=(0.82,))), tj.Soil.toyoura(),
                   ("k", "delta", "ca"), starts=1, profile=False)
    assert other.code == "converged"
    assert other.misfit and other.p_value < 0.01, (other.chi2_per_dof, other.p_value)
    assert "widened" in other.covariance_kind
    # the reported covariance is the unwidened one times chi2/dof
    assert other.chi2_per_dof > 1.5


def test_profile_interval_of_a_boundary_estimate_covers_the_bound(tmp_path):
    """With no adhesion at all (true c_a = 0) the estimate sits at its bound: the profile
    interval starts at 0 and is finite above, and the Wald interval is reported beside it."""
    from terrajax._synthetic import true_soil

    campaign = simulated(tmp_path, 11, true_soil().replace(ca=0.0))
    # the misfit test's parameters: one compiled evaluation serves both tests
    result = tj.fit(campaign, tj.Soil.toyoura(), ("k", "delta", "ca"), starts=1)
    assert result.code == "converged"
    assert result.interval_kind == "profile likelihood"
    lo, hi = result.interval95["ca"]
    assert lo == 0.0 and 0.0 < hi < math.inf
    assert result.wald_interval95["ca"][0] == 0.0
    grid, d = result.profile["ca"]
    assert np.all(d >= 0.0) and grid[0] == 0.0
    # the interior parameters' profile intervals cover the truth
    for p in ("k", "delta"):
        lo, hi = result.interval95[p]
        assert lo <= TRUE[p] <= hi, (p, result.estimate[p], result.interval95[p])


@pytest.mark.parametrize("options", [{"method": "lbfgs"}, {"robust": True}])
def test_other_descents_recover_k_and_delta(subset, options):
    """The L-BFGS directions reach the default's estimates; the Cauchy loss (a different
    estimator) lands near them, and both cover the truth."""
    soil = tj.Soil.toyoura(ca=TRUE["ca"])
    base = tj.fit(subset, soil, ("k", "delta"), starts=1, profile=False)
    other = tj.fit(subset, soil, ("k", "delta"), starts=1, profile=False, **options)
    assert other.code == "converged"
    for p in ("k", "delta"):
        lo, hi = other.interval95[p]
        assert lo <= TRUE[p] <= hi, (p, other.estimate[p], other.interval95[p])
        assert other.estimate[p] == pytest.approx(base.estimate[p], rel=0.02 if
                                                  options.get("robust") else 1e-4)


def test_profile_grid_may_reach_the_open_bound_of_a_positive_field():
    """A wide profile of k or kφ can place a grid point at the domain's bound 0: its
    coordinate is finite (the smallest normal number), not a math domain error."""
    from terrajax._fit import _to_natural, _to_unconstrained

    u = _to_unconstrained("positive", 0.0, tj.Soil.toyoura())
    assert math.isfinite(u)
    assert 0.0 < float(_to_natural("positive", u, tj.Soil.toyoura())) < 1e-300
