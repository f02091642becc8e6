"""Identification: recovery of known parameters, uncertainty, validation, CLI outputs."""

import json
import math
import subprocess
import sys
from pathlib import Path

import jax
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


def test_fit_recovers_k_and_delta_within_intervals(subset, capsys):
    early = []

    def on_estimate(r):
        early.append(r)
        print("on_estimate", file=sys.stderr)

    result = tj.fit(subset, tj.Soil.toyoura(ca=TRUE["ca"]), ("k", "delta"), starts=1,
                    on_estimate=on_estimate)
    assert result.code == "converged"
    # by default a line per descent iteration on stderr, then the profiles' progress; the
    # result before the profiles in between
    lines = capsys.readouterr().err.splitlines()
    descent = [x for x in lines if x.startswith("fit: descent iteration")]
    assert len(descent) == result.diagnostics.iterations > 0
    assert lines.index("on_estimate") > lines.index(descent[-1])
    assert any(x.startswith("fit: profile intervals")
               for x in lines[lines.index("on_estimate"):])
    # the early result: Wald intervals, and the final result's estimate and predictions
    (first,) = early
    assert first.interval_kind == "Wald" and result.interval_kind == "profile likelihood"
    assert first.interval95 == result.wald_interval95 and first.estimate == result.estimate
    assert first.stderr == result.stderr
    for name in ("predicted_slip", "predicted_slip_angle", "sigma_slip", "sigma_slip_angle"):
        assert np.array_equal(getattr(first.rover_runs, name), getattr(result.rover_runs, name))
    for p in ("k", "delta"):
        lo, hi = result.interval95[p]
        assert lo <= TRUE[p] <= hi, (p, result.estimate[p], result.interval95[p])
        assert result.verdict[p] == "determined"
    # the loss decreased and the predictions are close to the data
    assert result.diagnostics.loss_history[-1] < result.diagnostics.loss_history[0]
    assert np.max(np.abs(result.rover_runs.predicted_slip - subset.slip)) < 0.02
    assert result.covariance.shape == (2, 2)
    assert np.allclose(np.diag(result.correlation), 1.0)
    assert 0.3 < result.diagnostics.chi2_per_dof < 3.0
    # the JSON form carries the same numbers, strictly (no NaN tokens), with the runs
    payload = json.loads(result.to_json(subset))
    assert payload["estimate"] == result.estimate and len(payload["runs"]) == len(subset.runs)
    assert payload["runs"][0]["sigma_slip"] == pytest.approx(float(result.rover_runs.sigma_slip[0]))


def test_a_finished_or_padding_start_is_not_evaluated(subset, monkeypatch):
    """One start fills a batch of two: the padding row is never evaluated, and a row left out
    of an evaluation comes back NaN while the others are what evaluating every row gives."""
    from terrajax import _fit, _fit_descent

    evaluate, calls = _fit_descent.evaluate_starts, []

    def recorded(*args):
        calls.append(args)
        return evaluate(*args)

    monkeypatch.setattr(_fit_descent, "evaluate_starts", recorded)
    monkeypatch.setattr(_fit, "evaluate_starts", recorded)
    early = []
    result = tj.fit(subset, tj.Soil.toyoura(ca=TRUE["ca"]), ("k", "delta"), starts=1,
                    profile=False, progress=False, on_estimate=early.append)
    assert result.code == "converged" and calls
    assert len(early) == 1 and early[0] is result  # without a profile: the final result
    assert all(np.array_equal(c[10], [True, False]) for c in calls)
    args = calls[-1][:10]
    both = evaluate(*args, np.array([True, True]))
    first = evaluate(*args, np.array([True, False]))
    for a, b in zip(both, first, strict=True):
        np.testing.assert_array_equal(np.asarray(a)[0], np.asarray(b)[0])
        assert np.all(np.isnan(np.asarray(b)[1]))


def test_condition_slots_share_one_program_and_change_no_result(subset, monkeypatch):
    """A campaign of 5 conditions padded to the subset's 10 is evaluated with the subset's
    program (the same shapes), and its fit is the one without padding."""
    from terrajax import _fit_descent

    evaluate, shapes = _fit_descent.evaluate_starts, []

    def recorded(*args):
        shapes.append([np.shape(a) for a in jax.tree_util.tree_leaves(args[3])])
        return evaluate(*args)

    monkeypatch.setattr(_fit_descent, "evaluate_starts", recorded)
    soil, params = tj.Soil.toyoura(ca=TRUE["ca"]), ("k", "delta")
    five = tuple(r for r in subset.runs if round(math.degrees(r.slope)) == 10)
    five = tj.Campaign(runs=five + five)  # 30 runs, like the subset's
    assert len(five.runs) == len(subset.runs)
    options = dict(starts=1, profile=False, progress=False)
    tj.fit(subset, soil, params, **options)
    subset_shapes, shapes[:] = shapes[0], []
    padded = tj.fit(five, soil, params, condition_slots=10, **options)
    assert shapes and all(s == subset_shapes for s in shapes)
    plain = tj.fit(five, soil, params, **options)
    assert padded.code == plain.code == "converged"
    for p in params:
        assert padded.estimate[p] == pytest.approx(plain.estimate[p], rel=1e-10, abs=0)
        assert padded.stderr[p] == pytest.approx(plain.stderr[p], rel=1e-8, abs=0)
    np.testing.assert_allclose(padded.rover_runs.predicted_slip, plain.rover_runs.predicted_slip,
                               rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="fewer than the campaign's 5 distinct conditions"):
        tj.fit(five, soil, params, condition_slots=4, **options)
    with pytest.raises(ValueError, match="condition_slots must be a positive integer"):
        tj.fit(five, soil, params, condition_slots=True, **options)


def test_fitted_sensitivities_are_the_batch_solvers(subset):
    """The sensitivities through the fit's compiled evaluation (12 conditions in its 10 slots:
    two batches; in the descent coordinates, chained to natural units) are the batch
    solver's own in the natural parameters (`solve_many_sensitivity` at θ = the values)."""
    import jax.numpy as jnp

    from terrajax._design import _jacobians
    from terrajax._fit import fitted_sensitivities
    from terrajax._wheel import DEFAULT_QUADRATURE

    soil = tj.Soil.toyoura(ca=TRUE["ca"])
    estimate = {"k": 0.027, "delta": math.radians(14.0)}
    conditions = np.array([(m, math.radians(a), math.radians(p)) for m in (23.8, 33.8)
                           for a in (10.0, 20.0, 25.0) for p in (0.0, 15.0)])
    jac, soil_jac = fitted_sensitivities(subset, soil, ("k", "delta"), None, estimate,
                                         conditions)
    at = soil.replace(**estimate)
    columns = tuple(jnp.asarray(c) for c in conditions.T)
    ref = np.asarray(_jacobians(tj.Rover.el_dorado_2a(), at, ("k", "delta", "kphi"), *columns,
                                DEFAULT_QUADRATURE))
    ref_soil = ref[..., [0, 2]] * np.array([at.k, at.kphi])  # ∂/∂log k, ∂/∂log kφ
    assert np.all(np.isfinite(jac)) and np.all(np.isfinite(soil_jac))
    for ours, theirs in ((jac, ref[..., :2]), (soil_jac, ref_soil)):
        scale = np.max(np.abs(theirs), axis=2, keepdims=True)
        assert np.all(np.abs(ours - theirs) <= 1e-8 * scale + 1e-300)


def test_the_profile_stops_where_its_intervals_no_longer_move(subset, monkeypatch):
    """The profile's constrained fits stop once a step would gain less than
    `PROFILE_GAIN_FLOOR`·c: the interval ends are those of fits run down to the loss's noise
    within 1e-4 standard errors."""
    from terrajax import _fit_profile

    soil = tj.Soil.toyoura(ca=TRUE["ca"])
    quick = tj.fit(subset, soil, ("k", "delta"), starts=1, progress=False)
    monkeypatch.setattr(_fit_profile, "PROFILE_GAIN_FLOOR", 0.0)
    tight = tj.fit(subset, soil, ("k", "delta"), starts=1, progress=False)
    for p in ("k", "delta"):
        moved = np.abs(np.subtract(quick.interval95[p], tight.interval95[p])) / quick.stderr[p]
        assert np.all(moved < 1e-4), (p, moved)


def test_fit_validation(subset):
    with pytest.raises(ValueError, match="cannot fit 'colour'"):
        tj.fit(subset, tj.Soil.toyoura(), ("colour",))
    with pytest.raises(ValueError, match="twice"):
        tj.fit(subset, tj.Soil.toyoura(), ("k", "k"))
    with pytest.raises(ValueError, match="Campaign"):
        tj.fit([1, 2], tj.Soil.toyoura(), ("k",))
    with pytest.raises(ValueError, match="progress must be True, False, None or a callback"):
        tj.fit(subset, tj.Soil.toyoura(), ("k",), progress="yes")


@pytest.mark.slow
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


@pytest.mark.slow
def test_misfit_is_flagged_for_a_different_model_and_not_for_the_same(tmp_path):
    """A campaign whose soil has a constant exit-angle coefficient (λ = 0.82 at every slip;
    the fitted model keeps docs/model.md's λ(s)) cannot be described by any k, δ, c_a: the fit says
    so and widens its covariance. A campaign of the same model raises no flag."""
    from terrajax._synthetic import VARIATION, true_soil

    campaign = simulated(tmp_path, 7, true_soil())
    same = tj.fit(campaign, tj.Soil.toyoura(), ("k", "delta", "ca"), starts=1, profile=False)
    assert same.code == "converged"
    d = same.diagnostics
    assert not d.misfit and d.p_value > 0.01, (d.chi2_per_dof, d.p_value)
    assert "misfit" not in same.diagnostics.covariance_kind
    # The default weights estimate the 3 % run-to-run variation of k and kφ within 50 % (10
    # conditions x 3 runs: seeds 7, 8, 9 give 2.1, 2.4, 3.8 %; the estimator itself is checked
    # on known scatter above); a run's σ is at least its standard error and differs between
    # conditions. The pooled weights, the other option, estimate none and land nearby.
    assert same.diagnostics.weights == "variance components"
    assert 0.5 * VARIATION < same.diagnostics.soil_variation < 1.5 * VARIATION
    assert np.all(same.rover_runs.sigma_slip >= campaign.slip_se)
    assert np.ptp(same.rover_runs.sigma_slip) > 0.5 * np.min(same.rover_runs.sigma_slip)
    pooled = tj.fit(campaign, tj.Soil.toyoura(), ("k", "delta", "ca"), starts=1,
                    profile=False, weights="pooled")
    assert pooled.diagnostics.weights == "pooled" and pooled.diagnostics.soil_variation is None
    assert pooled.estimate["k"] == pytest.approx(same.estimate["k"], rel=0.02)

    other = tj.fit(simulated(tmp_path, 7, true_soil().replace(lam=(0.82,))), tj.Soil.toyoura(),
                   ("k", "delta", "ca"), starts=1, profile=False)
    assert other.code == "converged"
    d = other.diagnostics
    assert d.misfit and d.p_value < 0.01, (d.chi2_per_dof, d.p_value)
    assert "widened" in other.diagnostics.covariance_kind
    # the reported covariance is the unwidened one times chi2/dof
    assert other.diagnostics.chi2_per_dof > 1.5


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


@pytest.mark.parametrize("options", [{"solver": tj.LBFGS()}, {"robust": True}])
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
    from terrajax._fit_problem import to_natural, to_unconstrained

    u = to_unconstrained("positive", 0.0, tj.Soil.toyoura())
    assert math.isfinite(u)
    assert 0.0 < float(to_natural("positive", u, tj.Soil.toyoura())) < 1e-300


def test_variance_components_are_recovered_on_known_scatter():
    """The variance model on replicates drawn with σ² = SE² + σ0²_j + v²·spread (40
    conditions × 5 runs, spreads over two decades, a fixed scatter σ0 as large as the median
    soil term): v and both σ0 come back within 20 %, each run's σ is the model's at the
    estimate, and the soil-variation weighting alone (σ0 = 0) estimates a larger v to make up
    for the fixed scatter. Pure arithmetic: no equilibrium."""
    from types import SimpleNamespace

    import jax.numpy as jnp

    from terrajax._fit_problem import Problem
    from terrajax._fit_weights import component_weights

    rng = np.random.default_rng(5)
    n_cond, reps, v = 40, 5, 0.05
    fixed = np.array([0.02, 0.03])
    index = np.repeat(np.arange(n_cond), reps)
    n = len(index)
    # sensitivities ∂(s, β)/∂(log k, log kφ) per condition, repeated per run
    g = np.concatenate([rng.normal(0, 1, (n_cond, 2)) * np.logspace(-2, 0, n_cond)[:, None],
                        rng.normal(0, 1, (n_cond, 2)) * 0.3])[np.concatenate([index,
                                                                               index + n_cond])]
    se = np.concatenate([rng.uniform(0.5e-3, 2e-3, n), rng.uniform(0.5e-3, 2e-3, n)])
    spread = np.sum(g**2, axis=1)
    variance = se**2 + np.repeat(fixed**2, n) + v**2 * spread
    y = np.concatenate([rng.normal(0, 1, n_cond)[index], rng.normal(0, 1, n_cond)[index]]) + \
        rng.normal(0, 1, 2 * n) * np.sqrt(variance)
    pooled = np.full(2 * n, 0.1)  # the first pass's σ, which the Jacobian is whitened by
    problem = Problem(soil=None, rover=None, params=("k",), kinds=("positive",),
                       scales=np.ones(1), data=(None,) * 3 + (jnp.asarray(index),) + (None,) * 5,
                       sigma=pooled, measured=y, n_conditions=n_cond, n_runs=n,
                       sigma_replicate=(0.1, 0.1), robust=False, quadrature=None)
    campaign = SimpleNamespace(slip=y[:n], slip_se=se[:n], slip_angle=y[n:], slip_angle_se=se[n:])
    soil_jacobian = np.concatenate([g, np.zeros((2 * n, 2))], axis=1) / pooled[:, None]
    residuals = y / pooled  # the model 0 at every condition: the residuals are the data
    reweighted, found = component_weights(problem, campaign, soil_jacobian, residuals,
                                           "components")
    rover = found["rover"]
    assert math.sqrt(rover.soil2) == pytest.approx(v, rel=0.2)
    assert np.sqrt(rover.fixed2) == pytest.approx(fixed, rel=0.2)
    assert rover.separable
    assert np.allclose(reweighted.sigma, np.sqrt(se**2 + np.repeat(rover.fixed2, n)
                                                 + rover.soil2 * spread), rtol=1e-12)
    _, soil_only = component_weights(problem, campaign, soil_jacobian, residuals,
                                      "soil-variation")
    assert np.all(soil_only["rover"].fixed2 == 0) and soil_only["rover"].soil2 > rover.soil2
    # without replicates there is nothing to estimate it from
    single = problem._replace(data=(None,) * 3 + (jnp.arange(n),) + (None,) * 5,
                              n_conditions=n)
    assert component_weights(single, campaign, soil_jacobian, residuals, "components") is None


@pytest.mark.slow
def test_cli_fits_a_second_rover_from_its_toml_and_refuses_the_wrong_rover(
        tmp_path, capsys, monkeypatch):
    """data/second_rover (a made-up rover: 0.13 m wheels, 0.7 m tread, COG off centre;
    experiments/make_second_rover.py) is fitted with its own rover.toml and the fit's
    intervals cover the generator's truth; with El-Dorado-II-A it is refused in one line
    (exit 2, nothing written), and so are its logs without a rover line, whose 0.13 m wheel
    radius the default rover does not have. (The command line's `main`, in this process.)"""
    from terrajax.cli import main

    monkeypatch.setenv("TERRAJAX_CACHE_DIR", "")
    folder = DATA.parent / "second_rover"
    out = tmp_path / "out"
    assert main(["fit", str(folder), "--rover", str(folder / "rover.toml"), "--starts", "1",
                 "--out", str(out)]) == 0
    payload = json.loads((out / "fit.json").read_text())
    assert payload["code"] == "converged" and not payload["misfit"]
    for p in ("k", "delta", "ca"):
        lo, hi = payload["interval95"][p]
        assert lo <= TRUE[p] <= (math.inf if hi is None else hi), (p, payload["estimate"][p])
    assert "radius_m = 0.13" in payload["rover"]["toml"]
    capsys.readouterr()

    assert main(["fit", str(folder), "--rover", "el_dorado_2a", "--out",
                 str(tmp_path / "wrong")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "0.13 against 0.1" in err and not (tmp_path / "wrong").exists()

    unnamed = tmp_path / "unnamed"
    unnamed.mkdir()
    for f in sorted(folder.glob("m42_a10_*.csv")):
        (unnamed / f.name).write_text(f.read_text().replace("# rover: rover.toml\n", ""))
    assert main(["fit", str(unnamed), "--out", str(tmp_path / "unnamed_out")]) == 2
    err = capsys.readouterr().err
    assert "wheel_radius_m = 0.13 m" in err and "0.1 m wheels" in err


@pytest.mark.slow
def test_a_campaign_of_two_rovers_is_fitted_with_each_runs_own_rover(tmp_path):
    """Logs of El-Dorado-II-A (data/sandbox, `rover: el_dorado_2a`) and of the second rover
    (`rover: rover.toml`) in one folder: the command line gives the fit each run's own rover,
    and the fit's residuals are each run's own rover's equilibrium (its wheel radius, tread
    and COG), checked exactly against `solve_equilibrium` for a run of each, and their
    Jacobian against forward mode through `solve_equilibrium`'s implicit gradients. (The
    fit's residuals alone: the whole fit would compile for a minute.)"""
    from types import SimpleNamespace

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from terrajax import _fit, _fit_objective, _fit_problem, _fit_rover
    from terrajax.cli._rover_soil import rover_and_soil

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for f in sorted(DATA.glob("m23.8_a20_r05_*.csv")):
        (mixed / f.name).write_text(f.read_text())
    second = DATA.parent / "second_rover"
    (mixed / "rover.toml").write_text((second / "rover.toml").read_text())
    for f in sorted(second.glob("m42_a20_r05_*.csv")):
        (mixed / f"b_{f.name}").write_text(f.read_text())
    campaign = tj.read_campaign(mixed)
    rovers, label, soil, _ = rover_and_soil(SimpleNamespace(rover=None, soil=None), campaign,
                                            per_run=True)
    assert "each run its own" in label
    radii = [float(r.wheel.radius) for r in rovers]
    assert radii == [run.wheel_radius for run in campaign.runs] and set(radii) == {0.1, 0.13}

    params = ("k", "delta")
    distinct, run_rover = _fit._distinct_rovers(rovers, len(campaign.runs))
    assert len(distinct) == 2
    problem = _fit_objective.prepare(campaign, soil, params, distinct, run_rover, False,
                                     tj.Quadrature())
    u = jnp.log(jnp.array([0.025, 0.26]))
    u = u.at[1].set(0.26 / float(soil.phi))  # δ's coordinate is δ/φ
    cold = jnp.full((problem.n_conditions, 4), jnp.nan)
    residuals, jacobian, _ = eqx.filter_jit(_fit_rover.rover_residuals)(
        jnp.concatenate([u, jnp.zeros(2)]), soil, problem.rover, problem.data, params,
        problem.kinds, tj.Quadrature(), cold, jnp.zeros(problem.n_conditions, bool))
    predicted = np.asarray(residuals) * problem.sigma + problem.measured
    fitted = soil.replace(k=0.025, delta=0.26)
    for i in (0, len(campaign.runs) - 1):  # one run of each rover
        run = campaign.runs[i]
        eq = tj.solve_equilibrium(rovers[i].replace(mass=run.mass), fitted, run.slope, run.roll)
        assert predicted[i] == pytest.approx(float(eq.slip), abs=1e-8)
        assert predicted[len(campaign.runs) + i] == pytest.approx(float(eq.slip_angle),
                                                                  abs=1e-8)

        # The fit's Jacobian (implicit function theorem, assembled at the roots) is the one
        # forward mode gives through the public solve's custom_root rule.
        def slip_and_angle(v, i=i, run=run):
            so = _fit_problem.soil_of(v[:-2], soil, params, problem.kinds)
            so = so.replace(k=so.k * jnp.exp(v[-2]), kphi=so.kphi * jnp.exp(v[-1]))
            e = tj.solve_equilibrium(rovers[i].replace(mass=run.mass), so, run.slope, run.roll)
            return jnp.stack([e.slip, e.slip_angle])

        through_solve = jax.jacfwd(slip_and_angle)(jnp.concatenate([u, jnp.zeros(2)]))
        rows = np.asarray(jacobian)[[i, len(campaign.runs) + i]]
        rows = rows * problem.sigma[[i, len(campaign.runs) + i], None]
        np.testing.assert_allclose(rows, through_solve, rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="one per run"):
        tj.fit(campaign, soil, ("k",), rover=[tj.Rover.el_dorado_2a()])


def test_chi2_survival_matches_scipy():
    """The misfit test's p-value (plain Python, no compiled special function) against SciPy,
    across the series and continued-fraction branches."""
    from scipy.stats import chi2

    from terrajax._statistics import chi2_survival

    for dof in (1, 2, 3, 7, 57, 117, 500):
        for value in (1e-3, 0.5, 2.0, 9.0, 60.0, 85.0, 117.0, 160.0, 400.0, 900.0):
            expected = chi2.sf(value, dof)
            assert chi2_survival(value, dof) == pytest.approx(expected, rel=1e-12, abs=1e-300)
    assert chi2_survival(0.0, 4) == 1.0 and chi2_survival(math.inf, 4) == 0.0
    assert math.isnan(chi2_survival(math.nan, 4))


def test_f_survival_matches_scipy():
    """F's survival function (plain Python incomplete beta) against SciPy, both sides of
    the continued fraction's switch, and χ²'s where the second dof is inf."""
    from scipy.stats import f as f_dist

    from terrajax._statistics import chi2_survival, f_survival

    for d1 in (1, 3, 40.5, 117, 1147):
        for d2 in (2, 7.3, 45.2, 192, 520, 5000):
            for ratio in (1e-3, 0.3, 0.73, 1.0, 1.15, 1.6, 4.0, 30.0):
                expected = f_dist.sf(ratio, d1, d2)
                assert f_survival(ratio, d1, d2) == pytest.approx(expected, rel=1e-10,
                                                                  abs=1e-300), (d1, d2, ratio)
    assert f_survival(1.1, 117, math.inf) == chi2_survival(1.1 * 117, 117)
    assert f_survival(0.0, 3, 5) == 1.0 and f_survival(math.inf, 3, 5) == 0.0
    assert math.isnan(f_survival(math.nan, 3, 5))


@pytest.mark.parametrize("groups, size, nu, share", [
    (4, 288, 192, 0.9),  # a test bed's four channels: 96 conditions × 3 runs
    (1, 117, 40, 0.8),  # the sandbox: 20 conditions × 3 runs
    (2, 60, 40, 0.75),
    (4, 288, 192, 0.3),
    (1, 100, 10, 1.0),  # the F test itself
])
def test_misfit_reference_counts_the_sigma_estimated_from_replicates(groups, size, nu, share):
    """Residuals whitened by σ̂ of which `share` is a replicate estimate with `nu` degrees of
    freedom per group (`groups` of `size`): against the reference of `misfit_reference` the
    misfit test's false-alarm rate is its nominal 1 % (20,000 campaigns); treating σ as
    known (χ² for the residual count) it fires more often (up to 31 %)."""
    from terrajax._statistics import chi2_survival, estimated_variance, f_survival, misfit_reference

    dof = groups * size
    nu_eff, inflation = misfit_reference(
        dof, estimated_variance([(np.full(size, share), nu)] * groups))
    assert nu_eff == pytest.approx(groups * nu / share**2)
    rng = np.random.default_rng(0)
    draws = 20_000
    scale = 1 - share + share * rng.chisquare(nu, (draws, groups)) / nu  # σ̂² / σ²
    ratio = np.sum(rng.chisquare(size, (draws, groups)) / scale, axis=1) / dof
    with_f = np.array([f_survival(r / inflation * nu_eff / (nu_eff - 2), dof, nu_eff)
                       for r in ratio])
    as_known = np.array([chi2_survival(r * dof, dof) for r in ratio])
    rate = np.mean(with_f < 0.01)
    assert 0.0075 < rate < 0.0125, rate  # ±2.5 binomial standard errors of 1 %
    assert np.mean(as_known < 0.01) > 1.4 * rate


def test_misfit_reference_without_estimated_sigma_is_chi2():
    """Nothing estimated: (inf, 1), the χ² reference; one estimate making all of σ²: its own
    degrees of freedom and the F test's mean."""
    from terrajax._statistics import estimated_variance, misfit_reference

    assert misfit_reference(100, None) == (math.inf, 1.0)
    assert misfit_reference(100, estimated_variance([(np.zeros(100), 30)])) == (math.inf, 1.0)
    nu, inflation = misfit_reference(100, estimated_variance([(np.ones(100), 30)]))
    assert nu == pytest.approx(30) and inflation == pytest.approx(30 / 28)


def test_a_fit_that_is_not_a_result_has_no_determined_verdict(subset, capsys):
    """Stopped after one iteration (code max_steps), every verdict is 'failed' with the
    reason, in the API as on the command line; the JSON says so."""
    result = tj.fit(subset, tj.Soil.toyoura(ca=TRUE["ca"]), ("k", "delta"), starts=1,
                    solver=tj.LevenbergMarquardt(max_steps=1), profile=False, progress=False)
    assert capsys.readouterr().err == ""  # progress=False: silent
    assert result.code == "max_steps" and result.failure is not None
    assert set(result.verdict.values()) == {"failed"}
    assert all("max_steps" in reason for reason in result.reason.values())
    assert json.loads(result.to_json())["failure"] == result.failure


def test_an_estimate_on_a_bound_of_its_domain_is_called_at_bound():
    """c_a = 0 on the lower bound, δ = φ on the upper, n → 0 (a positive field): 'at bound',
    whatever the interval says; an interior estimate keeps its verdict."""
    from terrajax._fit_uncertainty import verdicts

    soil = tj.Soil.toyoura()
    params = ("ca", "delta", "n", "k")
    theta = np.array([0.0, float(soil.phi), 3.5e-127, 0.025])
    se = np.array([1.0, 1e-4, 1e-4, 1e-5])
    interval = {"ca": (0.0, 2.0), "delta": (0.6, float(soil.phi)), "n": (3.5e-127, 1e-4),
                "k": (0.02498, 0.02502)}
    verdict, reason = verdicts(params, theta, se, interval, np.eye(4),
                                np.array([100.0, 0.1, 0.5, 0.01]), True, soil)
    assert verdict == {"ca": "at bound", "delta": "at bound", "n": "at bound",
                       "k": "determined"}
    assert "lower bound" in reason["ca"] and "upper bound" in reason["delta"]


@pytest.mark.parametrize("shape", [lambda v: v, lambda v: v + 0.1 * v**2,
                                   lambda v: 2.0 * v - 0.15 * v**2])
def test_a_profile_crossing_is_exact_for_a_quadratic_signed_root(shape):
    """The interval's ends interpolate the signed root √Δχ² quadratically between the grid
    points (the estimate counts as one): exact for a signed root that is a parabola, whether
    the crossing lies between two grid points or between the estimate and the first."""
    from terrajax._fit_profile import CHI2_95, _crossing

    level = math.sqrt(CHI2_95)
    lo, hi = 0.0, 10.0
    for _ in range(200):  # the true crossing, by bisection
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if shape(mid) < level else (lo, mid)
    centre = 3.0
    grid = centre + np.array([-4.5, -3.0, -2.25, -1.75, 0.0, 1.75, 2.25, 3.0, 4.5])
    d = np.array([shape(abs(v - centre)) ** 2 for v in grid])
    assert _crossing(grid, d, centre, 1.0) == pytest.approx(centre + lo, abs=1e-12)
    assert _crossing(grid, d, centre, -1.0) == pytest.approx(centre - lo, abs=1e-12)
    assert _crossing(grid[:5], d[:5], centre, 1.0) is None  # never crossed on that side
