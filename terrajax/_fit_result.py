"""What `fit` returns (`FitResult`) and its JSON."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._logs import Campaign
from ._params import Soil
from ._testbed import TestbedCampaign

__all__ = ["FitResult"]


@dataclasses.dataclass(frozen=True, repr=False)
class FitResult:
    """The result of `fit`.

    - `params`: names of the fitted fields, tuple.
    - `estimate`: dict name → value (SI units, radians); `stderr`: dict name → standard error.
    - `covariance`: (p, p) array, `correlation`: (p, p) array.
    - `interval95`: dict name → (low, high), the 95 % interval of `interval_kind`: the profile
      likelihood (default; ±inf on a side the data do not bound) or, with `profile=False`,
      Wald. `wald_interval95`: estimate ± 1.96·stderr cut to the admissible range (c_a ≥ 0,
      0 ≤ δ ≤ φ, ...). `profile`: dict name → (grid values, Δχ²/c) of the profile, or None.
    - `soil`: the fitted `Soil`.
    - `loss_history`: loss (½χ²) per iteration of the best start; `loss`: its final value.
    - `chi2`, `dof` (residuals − p: 2 per rover run, 3 or 4 per test-bed run), `chi2_per_dof`,
      `p_value` and `misfit`: True where p < `MISFIT_P_VALUE`: the model does not describe
      the data, the covariance is widened by χ²/dof and the estimates may be biased. The
      p-value is χ²/dof's against F(dof, `sigma_dof`) (`misfit_reference`).
    - `sigma_dof`: the effective degrees of freedom of the σ the replicates estimated (inf,
      and the χ²(dof) reference, where none was; JSON: null).
    - `profile_found_lower_loss`: a profile fit found a lower loss than the fit (a sign that
      the fit stopped short of the minimum).
    - `predicted_slip`, `predicted_slip_angle`: model at each run [-, rad], shape (n_runs,).
    - `code`: convergence code (`converged`, `max_steps`, `model_failed`); `iterations`.
    - `failure`: why the fit is not a result (not converged, or no finite covariance), or
      None; every verdict is then "failed".
    - `information_eigenvalues`: eigenvalues of the scaled information matrix DJᵀJD, with
      D the typical scales of FITTABLE; `verdict`: dict name → 'determined', 'weakly
      determined', 'not determined', 'at bound' (the estimate on a bound of its domain) or
      'failed' (see `failure`); `reason`: dict name → a sentence.
    - `sigma_replicate`: the replicates' pooled run-to-run scatter of (slip, slip angle).
    - `covariance_kind`: which estimate `covariance` is (see `uncertainty`).
    - `weights`: "variance components", "soil variation" (each run's σ from the variance
      model estimated from the replicates, see `fit`'s `weights`) or "pooled";
      `soil_variation`: the rover runs' estimated relative variation v of k and kφ [-] (None
      with pooled weights); `variance`: the estimated components per data set with their
      uncertainty and whether the replicates separate them (`variance_report`);
      `sigma_slip` [-], `sigma_slip_angle` [rad]: each run's σ in the residuals, shape
      (n_runs,).
    - `curve_slip` [-], `curve_slip_angle` [rad]: the fitted model at the conditions asked
      for by `fit`'s `curves` (NaN where no equilibrium), shape (M,); None without them.
    - With test-bed runs (`fit`'s `testbed`): `predicted_drawbar_pull`, `predicted_side_force`
      [N], `predicted_sinkage` [m], the model at each test-bed run, shape (n_bed,), and
      `sigma_drawbar_pull`, `sigma_side_force`, `sigma_sinkage` their σ in the residuals;
      `predicted_torque` [N·m] and `sigma_torque` where every test-bed log has the torque
      (it is then fitted too), else None;
      `testbed_soil_variation`: the test bed's run-to-run variation v of k and kφ [-] (None
      with pooled weights). None without test-bed runs.
    - `chi2_parts`: dict data set ("rover", "testbed") → (χ², residuals) of its runs at the
      estimate (whether each data set is consistent with the joint fit).
    - `inseparable`: ((name, name, correlation), ...) the pairs of fitted parameters the data
      cannot separate (|correlation| > `INSEPARABLE_CORRELATION`, or the two largest
      components of an information eigenvector near zero when the covariance is singular).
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
    loss_history: np.ndarray
    loss: float
    chi2_per_dof: float
    chi2: float
    dof: int
    p_value: float
    misfit: bool
    profile_found_lower_loss: bool
    predicted_slip: np.ndarray
    predicted_slip_angle: np.ndarray
    code: str
    iterations: int
    information_eigenvalues: np.ndarray
    verdict: dict
    reason: dict
    sigma_replicate: tuple
    starts: int
    covariance_kind: str
    weights: str
    soil_variation: float | None
    sigma_slip: np.ndarray
    sigma_slip_angle: np.ndarray
    curve_slip: np.ndarray | None = None
    curve_slip_angle: np.ndarray | None = None
    predicted_drawbar_pull: np.ndarray | None = None
    predicted_side_force: np.ndarray | None = None
    predicted_sinkage: np.ndarray | None = None
    sigma_drawbar_pull: np.ndarray | None = None
    sigma_side_force: np.ndarray | None = None
    sigma_sinkage: np.ndarray | None = None
    predicted_torque: np.ndarray | None = None
    sigma_torque: np.ndarray | None = None
    testbed_soil_variation: float | None = None
    inseparable: tuple = ()
    chi2_parts: dict = dataclasses.field(default_factory=dict)
    sigma_dof: float = math.inf
    failure: str | None = None
    variance: dict = dataclasses.field(default_factory=dict)
    lack_of_fit: tuple | None = None
    misfit_kind: str | None = None

    def to_dict(self, campaign: Campaign | None = None,
                testbed: TestbedCampaign | None = None) -> dict:
        """The result as JSON-ready values (lists, floats, strings; SI units and radians;
        the `soil` as its fitted fields only). With the `campaign` (and `testbed`) it was
        fitted to, each run's measurement, prediction and σ, and the logs left out, are
        added."""
        def arr(v):
            return np.asarray(v).tolist()

        out = {
            "params": list(self.params), "estimate": self.estimate, "stderr": self.stderr,
            "interval95": {p: list(v) for p, v in self.interval95.items()},
            "interval_kind": self.interval_kind,
            "wald_interval95": {p: list(v) for p, v in self.wald_interval95.items()},
            "profile": None if self.profile is None else {
                p: {"value": arr(g), "delta_chi2_scaled": arr(d)}
                for p, (g, d) in self.profile.items()},
            "covariance": arr(self.covariance), "covariance_kind": self.covariance_kind,
            "correlation": arr(self.correlation),
            "verdict": self.verdict, "reason": self.reason,
            "information_eigenvalues": arr(self.information_eigenvalues),
            "loss": self.loss, "loss_history": arr(self.loss_history),
            "chi2_per_dof": self.chi2_per_dof, "chi2": self.chi2, "dof": self.dof,
            "p_value": self.p_value,
            "sigma_dof": self.sigma_dof if math.isfinite(self.sigma_dof) else None,
            "misfit": self.misfit,
            "profile_found_lower_loss": self.profile_found_lower_loss, "code": self.code,
            "iterations": self.iterations, "starts": self.starts,
            "sigma_replicate": {"slip": self.sigma_replicate[0],
                                "slip_angle_rad": self.sigma_replicate[1]},
            "weights": self.weights, "soil_variation": self.soil_variation,
            "testbed_soil_variation": self.testbed_soil_variation,
            "inseparable": [list(pair) for pair in self.inseparable],
            "chi2_parts": {k: {"chi2": c, "residuals": n}
                           for k, (c, n) in self.chi2_parts.items()},
            "failure": self.failure, "variance": self.variance,
            "lack_of_fit": None if self.lack_of_fit is None else dict(zip(
                ("f", "dof_lack_of_fit", "dof_pure_error", "p_value"), self.lack_of_fit,
                strict=True)),
            "misfit_kind": self.misfit_kind,
        }
        if testbed is not None:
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
                    testbed.runs, self.predicted_drawbar_pull, self.predicted_side_force,
                    self.predicted_sinkage, self.sigma_drawbar_pull, self.sigma_side_force,
                    self.sigma_sinkage, *(([None] * len(testbed.runs),) * 2
                                          if self.predicted_torque is None else
                                          (self.predicted_torque, self.sigma_torque)),
                    strict=True)]
            out["testbed_skipped"] = [{"path": p, "reason": why} for p, why in testbed.skipped]
        if campaign is not None and campaign.runs:
            out["runs"] = [
                {"run_id": r.run_id, "path": r.path, "slip": r.slip, "slip_se": r.slip_se,
                 "slip_angle_rad": r.slip_angle, "slip_angle_se_rad": r.slip_angle_se,
                 "predicted_slip": float(ps), "predicted_slip_angle_rad": float(pb),
                 "sigma_slip": float(ss), "sigma_slip_angle_rad": float(sb)}
                for r, ps, pb, ss, sb in zip(campaign.runs, self.predicted_slip,
                                             self.predicted_slip_angle, self.sigma_slip,
                                             self.sigma_slip_angle, strict=True)]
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
        return (f"FitResult({self.code}, {estimates}, chi2/dof={self.chi2_per_dof:.3g}, "
                f"misfit={self.misfit}; .summary() for the table)")

    def to_json(self, campaign: Campaign | None = None, indent: int | None = 2,
                testbed: TestbedCampaign | None = None) -> str:
        """`to_dict` as strict JSON: a value that is not finite is null (an interval's null
        end is one the data do not bound)."""
        from ._io import json_text

        return json_text(self.to_dict(campaign, testbed), indent)
