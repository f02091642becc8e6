"""Optimal roll, experiment design and gain tuning."""

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj
from terrajax._design import information, soil_jacobian
from terrajax._params import FITTABLE
from terrajax._tuning import _from_gains, _to_gains

DEG = math.pi / 180.0
ROVER = tj.Rover.el_dorado_2b()
SOIL = tj.Soil.toyoura()


def test_configured_rover_moves_the_cog_with_the_legs():
    same = tj.configured_rover(ROVER, 0.0)
    for f in ("lu", "ld", "lh"):
        assert float(getattr(same, f)) == pytest.approx(float(getattr(ROVER, f)), abs=1e-15)
    roll = 20 * DEG
    body = float(ROVER.lh) - float(ROVER.wheel.radius)
    r = tj.configured_rover(ROVER, roll)
    assert float(r.lu) == pytest.approx(float(ROVER.lu) - body * math.sin(roll))
    assert float(r.ld) == pytest.approx(float(ROVER.ld) + body * math.sin(roll))
    assert float(r.lh) == pytest.approx(float(ROVER.wheel.radius) + body * math.cos(roll))
    # levelled on a 20° slope, the COG is above the wheel-centre midpoint: only the wheel
    # radius offsets it from the contact midpoint
    up, down = r.wheel_loads(roll)
    expected = (float(ROVER.ld) * math.cos(roll) - float(ROVER.wheel.radius) *
                math.sin(roll)) / (2 * 0.55 * math.cos(roll)) * float(ROVER.mass) * 9.81
    assert float(up) == pytest.approx(expected, rel=1e-12)


def test_rollover_risk_limits():
    assert float(tj.rollover_risk(ROVER, 0.0)) == pytest.approx(0.0, abs=1e-15)
    # the uphill wheels lift where Ld·cosα = Lh·sinα
    tip = math.atan(float(ROVER.ld) / float(ROVER.lh))
    assert float(tj.rollover_risk(ROVER, tip)) == pytest.approx(1.0, rel=1e-12)
    risks = [float(tj.rollover_risk(tj.configured_rover(ROVER, p * DEG), 20 * DEG))
             for p in (0, 10, 20, 30)]
    assert all(b < a for a, b in itertools.pairwise(risks))


@pytest.mark.slow
def test_optimal_roll_matches_a_dense_grid_and_beats_the_heuristics():
    slopes = jnp.radians(jnp.array([10.0, 25.0]))
    opt = tj.optimal_roll(ROVER, SOIL, slopes, 35.0)
    assert np.all(np.asarray(opt.converged)) and not np.any(np.asarray(opt.at_bound))
    for i, a in enumerate(np.asarray(slopes)):
        # every 0.13° from α − 1° to α + 7° (the optimum lies 2–4.3° past α, where the slip is
        # slightly negative), then every 0.01° within 0.3° of the coarse grid's best; both
        # grids of 61 points, so that evaluate_roll compiles once
        coarse = a + np.radians(np.linspace(-1.0, 7.0, 61))
        found = coarse[int(np.nanargmin(np.asarray(
            tj.evaluate_roll(ROVER, SOIL, a, coarse, 35.0).cost)))]
        grid = found + np.radians(np.linspace(-0.3, 0.3, 61))
        values = np.asarray(tj.evaluate_roll(ROVER, SOIL, a, grid, 35.0).cost)
        best = grid[int(np.nanargmin(values))]
        assert abs(math.degrees(float(opt.roll[i]) - best)) < 0.02
        assert float(opt.cost[i]) <= np.nanmin(values) + 1e-12
        assert abs(float(opt.gradient[i])) < 1e-6  # stationary inside the range
        level = tj.evaluate_roll(ROVER, SOIL, a, np.full(61, a), 35.0)
        assert float(opt.cost[i]) < float(level.cost[0])


def test_optimal_roll_rejects_bad_range():
    with pytest.raises(ValueError, match="roll range"):
        tj.optimal_roll(ROVER, SOIL, 0.2, roll_range=(0.3, 0.1))


@pytest.mark.slow
def test_design_information_and_exchange_finds_the_best_pair():
    soil = tj.Soil.toyoura(k=0.025, delta=15 * DEG, ca=250.0)
    rover = tj.Rover.el_dorado_2a()
    candidates = np.array([(m, a * DEG, p * DEG) for m in (23.8, 33.8)
                           for a in (10.0, 20.0) for p in (0.0, 15.0)])
    params = ("k", "kphi")  # as the scatter model's Jacobian: one compilation for both tests
    info = information(rover, soil, params, candidates, 0.004, 0.3 * DEG)
    # information is JᵀΣ⁻¹J: symmetric, positive semi-definite, rank ≤ 2 per condition
    for m in info:
        np.testing.assert_allclose(m, m.T, rtol=1e-12)
        assert np.all(np.linalg.eigvalsh(m) > -1e-9 * np.abs(m).max())
    # against the brute-force best pair (with replicates allowed) of the candidates
    design = tj.design_experiment(soil, params, candidates[:2], 0.004, 0.3 * DEG,
                                  rover=rover, runs=1, candidates=candidates)
    best = max(np.linalg.slogdet(info[i] + info[j])[1]
               for i, j in itertools.combinations_with_replacement(range(len(info)), 2))
    assert design.runs.sum() == 2
    scale = np.array([FITTABLE[p][1] for p in params])  # log det is of the scaled precision
    assert design.log_det_design == pytest.approx(best + np.log(np.prod(scale**2)), rel=1e-9)


def test_design_search_moves_all_runs_of_a_condition_at_once():
    """A criterion that rewards concentrating the runs (as the sandwich's log det can): the
    greedy start puts every run on candidate 0, where each one-slot swap loses, while all
    runs on candidate 3 score higher. The search must find that design."""
    from terrajax._design import _greedy_exchange

    gains = np.array([1.0, 0.1, 0.1, 1.2])
    bonus = np.array([0.5, 0.0, 0.0, 0.0])

    def scores(counts):  # one per row of trial designs
        return np.sum(gains * counts**2 + bonus * counts, axis=1)

    counts = _greedy_exchange(scores, 4, np.arange(4), 4, 5, None)
    assert counts.tolist() == [0, 0, 0, 4]


def test_design_sandwich_is_never_better_than_the_gls_bound():
    # With run-to-run soil scatter the fit's pooled diagonal weights are not the optimal
    # ones, so the predicted (sandwich) covariance must be at least the generalised least
    # squares bound (Σ n J_cᵀΣ_c⁻¹J_c)⁻¹ (Gauss–Markov), with Σ_c the full 2 × 2 covariance.
    soil = tj.Soil.toyoura(k=0.025, delta=15 * DEG, ca=250.0)
    rover = tj.Rover.el_dorado_2a()
    # the conditions and parameters of the test above (already compiled)
    conditions = np.array([(m, a * DEG, p * DEG) for m in (23.8, 33.8)
                           for a in (10.0, 20.0) for p in (0.0, 15.0)])
    params = ("k", "kphi")
    design = tj.design_experiment(soil, params, conditions, 0.004, 0.3 * DEG, rover=rover,
                                  runs=2, candidates=conditions, soil_variation=0.03)
    info = information(rover, soil, params, conditions, 0.004, 0.3 * DEG,
                       soil_variation=0.03)
    bound = np.linalg.inv(2 * info.sum(axis=0))  # 2 runs at each reference condition
    for i, p in enumerate(params):
        assert design.stderr_reference[p] ** 2 >= bound[i, i] * (1 - 1e-9)
    # and the scatter is correlated within a run: G Gᵀ has off-diagonal terms
    g = soil_jacobian(rover, soil, conditions)
    cov = np.einsum("nif,njf->nij", g, g)
    assert np.all(np.abs(cov[:, 0, 1]) > 1e-3 * np.sqrt(cov[:, 0, 0] * cov[:, 1, 1]))


@pytest.mark.slow
def test_tuning_coordinates_round_trip_and_one_step_is_finite():
    gains = dict(psi_d=-0.02, c_r=0.25, psi_eps=0.04, k_p=0.1, k_i=0.01, k_d=0.3)
    back = {k: float(v) for k, v in _to_gains(jnp.asarray(_from_gains(gains))).items()}
    for k in gains:
        assert back[k] == pytest.approx(gains[k], rel=1e-12)
    # examples/traverse_tuning.py's program (one dune, 30 steps, the default start): whichever
    # of the two runs second loads it from the tests' compilation cache
    result = tj.tune_gains(ROVER, tj.dunes(jnp.arange(1)), gains, steps=30, dt=1.0,
                           iterations=2, patience=5)
    assert result.iterations == 2 and np.all(np.isfinite(result.loss_history))
    assert set(result.gains) == set(tj.GAIN_NAMES)


def test_cli_design_rejects_zero_campaigns_before_any_work(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    data = Path(__file__).parents[1] / "data" / "sandbox"
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "terrajax.cli", "design", str(data),
                           "--campaigns", "0", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--campaigns" in proc.stderr and "at least 1" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not out.exists()
