"""What `fit` returns (`FitResult`) and its JSON."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._logs import Campaign
from ._params import Soil
from ._testbed import TestbedCampaign

__all__ = ["FitResult", "FitDiagnostics", "RoverPredictions", "TestbedPredictions"]


@dataclasses.dataclass(frozen=True)
class FitDiagnostics:
    """How a fit went, and how well the model describes the data (`FitResult.diagnostics`).

    - `iterations`: descent iterations (both passes); `starts`: starting points.
    - `loss_history`: loss (½χ²) per iteration of the best start; `loss`: its final value.
    - `chi2`, `dof` (residuals − p: 2 per rover run, 3 or 4 per test-bed run), `chi2_per_dof`,
      `p_value` and `misfit`: True where p < `MISFIT_P_VALUE` or the lack-of-fit test fails:
      the model does not describe the data, the covariance is widened and the estimates may
      be biased. The p-value is χ²/dof's against F(dof, `sigma_dof`) (`misfit_reference`).
    - `sigma_dof`: the effective degrees of freedom of the σ the replicates estimated (inf,
      and the χ²(dof) reference, where none was; JSON: null).
    - `lack_of_fit`: (F, dof of the lack of fit, dof of the pure error, p) of the condition
      means against the replicates' scatter, or None without replicates; `misfit_kind`:
      "lack of fit", "scatter", "unknown" (no replicates to tell) or None.
    - `chi2_parts`: dict data set ("rover", "testbed") → (χ², residuals) of its runs at the
      estimate (whether each data set is consistent with the joint fit).
    - `information_eigenvalues`: eigenvalues of the scaled information matrix DJᵀJD, D the
      typical scales of `FITTABLE`.
    - `covariance_kind`: which estimate `FitResult.covariance` is (see `_fit_uncertainty`).
    - `profile_found_lower_loss`: a profile fit found a lower loss than the fit (a sign that
      the fit stopped short of the minimum).
    - `weights`: "variance components", "soil variation" (each run's σ from the variance
      model estimated from the replicates, see `fit`'s `weights`) or "pooled";
      `soil_variation`: the rover runs' estimated relative variation v of k and kφ [-];
      `testbed_soil_variation`: the test bed's (None with pooled weights or without such
      runs); `variance`: the estimated components per data set with their uncertainty and
      whether the replicates separate them (`variance_report`).
    - `sigma_replicate`: the replicates' pooled run-to-run scatter of (slip, slip angle).
    """

    iterations: int
    starts: int
    loss_history: np.ndarray
    loss: float
    chi2: float
    dof: int
    chi2_per_dof: float
    p_value: float
    misfit: bool
    information_eigenvalues: np.ndarray
    covariance_kind: str
    profile_found_lower_loss: bool
    weights: str
    sigma_replicate: tuple
    soil_variation: float | None = None
    testbed_soil_variation: float | None = None
    variance: dict = dataclasses.field(default_factory=dict)
    sigma_dof: float = math.inf
    lack_of_fit: tuple | None = None
    misfit_kind: str | None = None
    chi2_parts: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class RoverPredictions:
    """The fitted model at each rover run, and the runs' σ in the residuals, shape (n_runs,)
    (`FitResult.rover_runs`).

    - `predicted_slip` [-], `predicted_slip_angle` [rad]; NaN where a run has no measurement.
    - `sigma_slip` [-], `sigma_slip_angle` [rad]: each run's σ.
    - `curve_slip` [-], `curve_slip_angle` [rad]: the model at the conditions `fit`'s
      `curves` asked for (NaN where no equilibrium), shape (M,); None without them.
    """

    predicted_slip: np.ndarray
    predicted_slip_angle: np.ndarray
    sigma_slip: np.ndarray
    sigma_slip_angle: np.ndarray
    curve_slip: np.ndarray | None = None
    curve_slip_angle: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class TestbedPredictions:
    """The fitted model at each single-wheel test-bed run, and the runs' σ in the residuals,
    shape (n_bed,) (`FitResult.testbed_runs`).

    - `predicted_drawbar_pull`, `predicted_side_force` [N], `predicted_sinkage` [m], and their
      `sigma_drawbar_pull`, `sigma_side_force`, `sigma_sinkage`.
    - `predicted_torque` [N·m] and `sigma_torque` where the logs have the torque (it is then
      fitted too), else None.
    """

    __test__ = False  # not a pytest test class

    predicted_drawbar_pull: np.ndarray
    predicted_side_force: np.ndarray
    predicted_sinkage: np.ndarray
    sigma_drawbar_pull: np.ndarray
    sigma_side_force: np.ndarray
    sigma_sinkage: np.ndarray
    predicted_torque: np.ndarray | None = None
    sigma_torque: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, repr=False)
class FitResult:
    """The result of `fit`, in three parts: the estimate and its uncertainty (here), how the
    fit went (`diagnostics`), and the model at each run (`rover_runs`, `testbed_runs`).

    - `params`: names of the fitted fields, tuple.
    - `estimate`: dict name → value (SI units, radians); `stderr`: dict name → standard error.
    - `covariance`: (p, p) array, `correlation`: (p, p) array.
    - `interval95`: dict name → (low, high), the 95 % interval of `interval_kind`: the profile
      likelihood (default; ±inf on a side the data do not bound) or, with `profile=False`,
      Wald. `wald_interval95`: estimate ± 1.96·stderr cut to the admissible range (c_a ≥ 0,
      0 ≤ δ ≤ φ, ...). `profile`: dict name → (grid values, Δχ²/c) of the profile, or None.
    - `soil`: the fitted `Soil`.
    - `verdict`: dict name → 'determined', 'weakly determined', 'not determined', 'at bound'
      (the estimate on a bound of its domain) or 'failed' (see `failure`); `reason`: dict
      name → a sentence.
    - `inseparable`: ((name, name, correlation), ...) the pairs of fitted parameters the data
      cannot separate (|correlation| > `INSEPARABLE_CORRELATION`, or the two largest
      components of an information eigenvector near zero when the covariance is singular).
    - `code`: convergence code (`FIT_RESULTS`: `converged`, `max_steps`, `model_failed`).
    - `failure`: why the fit is not a result (not converged, or no finite covariance), or
      None; every verdict is then "failed".
    - `diagnostics`: a `FitDiagnostics` (χ², misfit tests, iterations, the variance model).
    - `rover_runs`: a `RoverPredictions`, or None without rover runs.
    - `testbed_runs`: a `TestbedPredictions`, or None without test-bed runs.
    """

    params: tuple
    estimate: dict
    stderr: dict
    covariance: np.ndarray
    correlation: np.ndarray
    interval95: dict
    wald_interval95: dict
    interval_kind: str
    profile: dict | None
    soil: Soil
    verdict: dict
    reason: dict
    code: str
    diagnostics: FitDiagnostics
    rover_runs: RoverPredictions | None = None
    testbed_runs: TestbedPredictions | None = None
    inseparable: tuple = ()
    failure: str | None = None

    def to_dict(self, campaign: Campaign | None = None,
                testbed: TestbedCampaign | None = None) -> dict:
        """The result as JSON-ready values (lists, floats, strings; SI units and radians;
        the `soil` as its fitted fields only). With the `campaign` (and `testbed`) it was
        fitted to, each run's measurement, prediction and σ, and the logs left out, are
        added."""
        def arr(v):
            return np.asarray(v).tolist()

        d, rover, bed = self.diagnostics, self.rover_runs, self.testbed_runs

        out = {
            "params": list(self.params), "estimate": self.estimate, "stderr": self.stderr,
            "interval95": {p: list(v) for p, v in self.interval95.items()},
            "interval_kind": self.interval_kind,
            "wald_interval95": {p: list(v) for p, v in self.wald_interval95.items()},
            "profile": None if self.profile is None else {
                p: {"value": arr(g), "delta_chi2_scaled": arr(d)}
                for p, (g, d) in self.profile.items()},
            "covariance": arr(self.covariance), "covariance_kind": d.covariance_kind,
            "correlation": arr(self.correlation),
            "verdict": self.verdict, "reason": self.reason,
            "information_eigenvalues": arr(d.information_eigenvalues),
            "loss": d.loss, "loss_history": arr(d.loss_history),
            "chi2_per_dof": d.chi2_per_dof, "chi2": d.chi2, "dof": d.dof,
            "p_value": d.p_value,
            "sigma_dof": d.sigma_dof if math.isfinite(d.sigma_dof) else None,
            "misfit": d.misfit,
            "profile_found_lower_loss": d.profile_found_lower_loss, "code": self.code,
            "iterations": d.iterations, "starts": d.starts,
            "sigma_replicate": {"slip": d.sigma_replicate[0],
                                "slip_angle_rad": d.sigma_replicate[1]},
            "weights": d.weights, "soil_variation": d.soil_variation,
            "testbed_soil_variation": d.testbed_soil_variation,
            "inseparable": [list(pair) for pair in self.inseparable],
            "chi2_parts": {k: {"chi2": c, "residuals": n}
                           for k, (c, n) in d.chi2_parts.items()},
            "failure": self.failure, "variance": d.variance,
            "lack_of_fit": None if d.lack_of_fit is None else dict(zip(
                ("f", "dof_lack_of_fit", "dof_pure_error", "p_value"), d.lack_of_fit,
                strict=True)),
            "misfit_kind": d.misfit_kind,
        }
        if testbed is not None and bed is not None:
            out["testbed_runs"] = [
                {"run_id": r.run_id, "path": r.path, "slip": r.slip, "load_n": r.load,
                 "slip_angle_rad": r.slip_angle, "contact_angle_rad": r.contact_angle,
                 "drawbar_pull_n": r.drawbar_pull, "side_force_n": r.side_force,
                 "sinkage_m": r.sinkage, "predicted_drawbar_pull_n": float(px),
                 "predicted_side_force_n": float(py), "predicted_sinkage_m": float(ph),
                 "sigma_drawbar_pull_n": float(sx), "sigma_side_force_n": float(sy),
                 "sigma_sinkage_m": float(sh), "torque_nm": r.torque,
                 "predicted_torque_nm": None if pt is None else float(pt),
                 "sigma_torque_nm": None if st is None else float(st)}
                for r, px, py, ph, sx, sy, sh, pt, st in zip(  # type: ignore[misc]
                    testbed.runs, bed.predicted_drawbar_pull, bed.predicted_side_force,
                    bed.predicted_sinkage, bed.sigma_drawbar_pull, bed.sigma_side_force,
                    bed.sigma_sinkage, *(([None] * len(testbed.runs),) * 2
                                          if bed.predicted_torque is None else
                                          (bed.predicted_torque, bed.sigma_torque)),
                    strict=True)]
            out["testbed_skipped"] = [{"path": p, "reason": why} for p, why in testbed.skipped]
        if campaign is not None and campaign.runs and rover is not None:
            out["runs"] = [
                {"run_id": r.run_id, "path": r.path, "slip": r.slip, "slip_se": r.slip_se,
                 "slip_angle_rad": r.slip_angle, "slip_angle_se_rad": r.slip_angle_se,
                 "predicted_slip": float(ps), "predicted_slip_angle_rad": float(pb),
                 "sigma_slip": float(ss), "sigma_slip_angle_rad": float(sb)}
                for r, ps, pb, ss, sb in zip(campaign.runs, rover.predicted_slip,
                                             rover.predicted_slip_angle, rover.sigma_slip,
                                             rover.sigma_slip_angle, strict=True)]
            out["skipped"] = [{"path": p, "reason": why} for p, why in campaign.skipped]
        return out

    def summary(self) -> str:
        """The fit as `terrajax fit` prints it: code, iterations, χ²/dof with its p-value,
        the weights' variance components, a misfit warning, and the parameter table
        (estimate, standard error, profile and Wald intervals, verdict, and why)."""
        from ._fit_summary import summary_text

        return summary_text(self)

    def __repr__(self) -> str:
        estimates = ", ".join(f"{p}={self.estimate[p]:.6g}±{self.stderr[p]:.2g}"
                              for p in self.params)
        d = self.diagnostics
        return (f"FitResult({self.code}, {estimates}, chi2/dof={d.chi2_per_dof:.3g}, "
                f"misfit={d.misfit}; .summary() for the table)")

    def to_json(self, campaign: Campaign | None = None, indent: int | None = 2,
                testbed: TestbedCampaign | None = None) -> str:
        """`to_dict` as strict JSON: a value that is not finite is null (an interval's null
        end is one the data do not bound)."""
        from ._io import json_text

        return json_text(self.to_dict(campaign, testbed), indent)
