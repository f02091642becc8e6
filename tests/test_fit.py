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
