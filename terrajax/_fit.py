"""Identification of soil parameters from measured slip (weighted least squares).

Residuals per run i: (s_model − s_i)/σ_s,i and (β_model − β_i)/σ_β,i, the model being the
rover equilibrium at the run's (mass, slope, roll). The weights combine each run's standard
error with the run-to-run scatter the replicates show: σ² = SE² + σ0² + v²·spread of the run's
condition, σ0 a scatter that is the same at every condition and v the relative variation of
k and kφ, whose spread is how far it moves the condition's (s, β), both estimated from the
replicates (`_component_weights`, `_variance`), or one pooled scatter for every condition
(`weights="pooled"`), so intervals are honest when replicates exist. Bounds are kept by the
coordinates (log for positive fields) or by projection (c, c_a ≥ 0 and 0 ≤ δ ≤ φ,
`_U_BOUNDS`); several starts run batched under `vmap`; gradients come through the implicit
equilibrium; the descent is Levenberg–Marquardt by default (or optax's L-BFGS,
`method="lbfgs"`) with a backtracking line search. Uncertainty: the Gauss–Newton covariance
(JᵀJ)⁻¹ of the whitened residuals or, with enough runs, the cluster-robust sandwich (a run's
slip and slip angle share its soil, so their errors are correlated), widened where χ² says
the model misfits; 95 % intervals from the profile of the loss.

Steps: `_prepare` (conditions, pooled weights), `_start_points`, `_descend` (the batched
descent; it runs again with `_component_weights` from the first estimate, and re-fits
the others at fixed values of one for the profile), `_uncertainty` (covariance, misfit test),
`_profile` (profile-likelihood intervals), `_verdicts`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._equilibrium import solve_many_sensitivity, unknowns_of
from ._errors import InputError
from ._export import exported
from ._logs import Campaign
from ._params import Rover, Soil, Wheel
from ._statistics import estimated_variance, f_survival, misfit_reference
from ._testbed import TestbedCampaign, replicate_groups
from ._variance import (
    lack_of_fit,
    replicate_dof,
    replicate_sigma,
    variance_components,
)
from ._wheel import DEFAULT_QUADRATURE, contact_scalar, sinkage_scalar

__all__ = ["fit", "FitResult", "FITTABLE", "WEIGHTS", "CONVERGED", "MAX_STEPS_REACHED",
           "MODEL_FAILED", "MISFIT_P_VALUE"]

#: Fields that can be fitted, their bound transform and a typical scale for the verdict.
FITTABLE = {
    "k": ("positive", 0.01),
    "kphi": ("positive", 50.0),
    "n": ("positive", 0.5),
    "rho": ("positive", 500.0),
    "c": ("nonnegative", 100.0),
    "ca": ("nonnegative", 100.0),
    "kc": ("free", 10.0),
    "a0": ("free", 0.1),
    "a1": ("free", 0.1),
    "phi": ("angle", 0.1),
    "delta": ("delta", 0.1),
    # the exit-angle polynomial's coefficients λ(s) = lam[0] + lam[1]·s + lam[2]·s²
    "lam0": ("free", 0.5),
    "lam1": ("free", 0.5),
    "lam2": ("free", 0.5),
}


def field_value(soil: Soil, name):
    """A fittable field's value: a `Soil` field, or `lamK` the K-th λ coefficient."""
    if name.startswith("lam"):
        return soil.lam[int(name[3:])]
    return getattr(soil, name)


def with_fields(soil: Soil, names, values):
    """`soil` with the fittable fields `names` set to `values` (traceable)."""
    scalar = [(n, v) for n, v in zip(names, values, strict=True) if not n.startswith("lam")]
    if scalar:
        soil = eqx.tree_at(lambda s: tuple(getattr(s, n) for n, _ in scalar), soil,
                           tuple(v for _, v in scalar))
    lam = soil.lam
    for n, v in zip(names, values, strict=True):
        if n.startswith("lam"):
            lam = lam.at[int(n[3:])].set(v)
    return soil if lam is soil.lam else eqx.tree_at(lambda s: s.lam, soil, lam)

#: `fit`'s weightings: the variance model estimated from the replicates (default), its
#: soil-variation part alone, or one pooled replicate scatter per channel.
WEIGHTS = ("components", "soil-variation", "pooled")
#: The `weights` each weighting reports in `FitResult.weights`.
_WEIGHTS_LABEL = {"components": "variance components", "soil-variation": "soil variation",
                  "pooled": "pooled"}

CONVERGED, MAX_STEPS_REACHED, MODEL_FAILED = 0, 1, 2
_CODES = {CONVERGED: "converged", MAX_STEPS_REACHED: "max_steps", MODEL_FAILED: "model_failed"}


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
    - `covariance_kind`: which estimate `covariance` is (see `_uncertainty`).
    - `weights`: "variance components", "soil variation" (each run's σ from the variance
      model estimated from the replicates, see `fit`'s `weights`) or "pooled";
      `soil_variation`: the rover runs' estimated relative variation v of k and kφ [-] (None
      with pooled weights); `variance`: the estimated components per data set with their
      uncertainty and whether the replicates separate them (`_variance_report`);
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
                for r, px, py, ph, sx, sy, sh, pt, st in zip(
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

    def to_json(self, campaign: Campaign | None = None, indent=2,
                testbed: TestbedCampaign | None = None) -> str:
        """`to_dict` as strict JSON: a value that is not finite is null (an interval's null
        end is one the data do not bound)."""
        from ._io import json_text

        return json_text(self.to_dict(campaign, testbed), indent)


def _to_natural(kind, u, soil):
    """The natural value of a fitted field from its descent coordinate `u`: log for fields
    that are positive by nature (k, kφ, n, ρ), the value itself for those with a bound an
    estimate can sit at (c, c_a ≥ 0; δ = φ·u with u ∈ [0, 1]), which the descent keeps by
    projection (`_U_BOUNDS`). A sigmoid or softplus there would flatten the gradient toward the
    bound, and an estimate that reached it could not come back."""
    if kind == "positive":
        return jnp.exp(u)
    if kind == "angle":
        return 0.5 * math.pi * jax.nn.sigmoid(u)
    if kind == "delta":
        return soil.phi * u
    return u  # "nonnegative", "free"


def _natural_and_slope(kind, u, soil):
    """(`_to_natural`, its derivative in u) at a concrete u, in NumPy (the host's chain rule
    from the descent coordinates to the natural parameters)."""
    u = float(u)
    if kind == "positive":
        return math.exp(u), math.exp(u)
    if kind == "angle":
        sig = 1.0 / (1.0 + math.exp(-u))
        return 0.5 * math.pi * sig, 0.5 * math.pi * sig * (1.0 - sig)
    if kind == "delta":
        return float(soil.phi) * u, float(soil.phi)
    return u, 1.0


#: Bounds of the descent coordinates (projected): c, c_a ≥ 0; δ/φ ∈ [0, 1]; φ's sigmoid
#: within ±30 (beyond, it saturates and its derivative underflows).
_U_BOUNDS = {"nonnegative": (0.0, math.inf), "delta": (0.0, 1.0), "angle": (-30.0, 30.0),
             "positive": (-math.inf, math.inf), "free": (-math.inf, math.inf)}


def _u_bounds(kinds):
    """(lower (p,), upper (p,)) bounds of the descent coordinates."""
    return tuple(np.array([_U_BOUNDS[k][i] for k in kinds]) for i in (0, 1))


def _to_unconstrained(kind, value, soil):
    value = float(value)
    if kind == "positive":
        # a profile grid can reach the domain's open bound 0: the smallest normal number
        return math.log(max(value, 2.2250738585072014e-308))
    if kind == "nonnegative":
        return max(value, 0.0)
    if kind == "angle":
        p = min(max(value / (0.5 * math.pi), 1e-6), 1 - 1e-6)
        return math.log(p / (1 - p))
    if kind == "delta":
        return min(max(value / float(soil.phi), 0.0), 1.0)
    return value


def _soil_of(u, soil, params, kinds):
    """The soil with `params` set from unconstrained coordinates `u` (shape (p,))."""
    values = tuple(_to_natural(k, u[i], soil) for i, k in enumerate(kinds))
    return with_fields(soil, params, values)


def _soil_with_multipliers(theta, soil, params, kinds):
    """`_soil_of` the descent coordinates `theta[:-2]`, with k and kφ then multiplied by
    exp(theta[-2]) and exp(theta[-1]) (zero in every call: their derivatives are the
    soil-variation model's sensitivities)."""
    s = _soil_of(theta[:-2], soil, params, kinds)
    return eqx.tree_at(lambda z: (z.k, z.kphi), s,
                       (s.k * jnp.exp(theta[-2]), s.kphi * jnp.exp(theta[-1])))


def _residuals(u, soil, rover, data, params, kinds, quadrature, init_x, has_init):
    """Whitened residuals (slip, then slip angle) of every run, shape (2·n_runs,), their
    Jacobian in `u` (2·n_runs, p + 2), and each condition's solver unknowns (n_conditions, 4)
    to warm-start the next evaluation from (`init_x`, `has_init` (n_conditions,): the
    previous ones, and whether they are usable). `rover` holds the campaign's distinct
    rovers stacked (leading axis R); each condition names its own (`data`'s last entry).

    `u` (p + 2,) holds the descent coordinates, then two log-multipliers of the soil's k and
    kφ (zero in every call): their Jacobian columns are the sensitivities of the run-to-run
    soil-variation model (`_component_weights`), had in the same pass. The Jacobian is
    the implicit function's (`solve_many_sensitivity`): s and β are two of the solver's
    unknowns."""
    mass, slope, roll, index, slip, slip_angle, sigma_s, sigma_b, rover_index = data

    def make(shared, theta, b):
        rovers, so = shared
        mi, ai, pi, ri = b
        s = _soil_with_multipliers(theta, so, params, kinds)
        rv = jax.tree_util.tree_map(lambda leaf: leaf[ri], rovers)
        return eqx.tree_at(lambda r: r.mass, rv, mi), s, ai, pi, 0.0

    eq, dx = solve_many_sensitivity(make, (rover, soil), u, (mass, slope, roll, rover_index),
                                    init_x, has_init, quadrature, 40, 1e-10)
    per_condition = jax.tree_util.tree_map(lambda leaf: leaf[rover_index], rover)
    x = unknowns_of(eq, per_condition, roll)
    residuals = jnp.concatenate([(eq.slip[index] - slip) / sigma_s,
                                 (eq.slip_angle[index] - slip_angle) / sigma_b])
    jacobian = jnp.concatenate([dx[index, 2] / sigma_s[:, None],
                                dx[index, 3] / sigma_b[:, None]])
    return residuals, jacobian, x


#: Regula falsi (Illinois) steps of the test-bed sinkage: 16 reach 48 halvings' root to
#: 2e-16 m on data/testbed (`tests/test_testbed.py`), in 18 model calls instead of 48.
BED_SINKAGE_STEPS = 20


def _bed_parts(bed):
    """(the model's inputs (load, slip, slip angle, tilt, slope, wheel radius, width), the
    measurements, their σ) of `_Problem.bed`: 7 arrays, then one measurement per channel
    (Fx, Fy, sinkage, and the torque where logged), then one σ per channel, each (n_bed,)."""
    channels = (len(bed) - 7) // 2
    return bed[:7], bed[7:7 + channels], bed[7 + channels:]


def _bed_residuals(u, soil, bed, params, kinds, quadrature):
    """Whitened residuals of every test-bed run, (Fx, then Fy [N], then sinkage [m], then,
    where the logs have it, the torque [N·m]) shape (channels·n_bed,), and their Jacobian in
    `u` (channels·n_bed, p + 2) (`u` as in `_residuals`), and in the run's measured slip and
    load (channels·n_bed, 2) (the inputs' errors, which `_component_weights` adds to σ).

    A run's model: the central sinkage at which the wheel's Fz equals the measured load
    (`sinkage_scalar`, implicit gradients), then Fx, Fy and T there at the run's slip, slip
    angle, tilt and bin slope (Eq. 9–31; T = r²∫∫τt)."""
    (load, slip, slip_angle, contact, slope, radius, width), measured, sigma = _bed_parts(bed)
    channels = len(measured)
    template = Wheel(radius=1.0, width=1.0)

    def one(w, s, b, g, a, r, wd):
        def predict(z):  # z = (θ, the run's slip, its load): the inputs' errors count too
            theta, s, w = z[:-2], z[-2], z[-1]
            so = _soil_with_multipliers(theta, soil, params, kinds)
            wheel = eqx.tree_at(lambda z: (z.radius, z.width), template, (r, wd))
            sink = sinkage_scalar(so, wheel, w, s, b, g, a, quadrature, r, BED_SINKAGE_STEPS,
                                  "illinois")
            contact = contact_scalar(so, wheel, sink, s, b, g, a, quadrature)
            out = jnp.stack([contact.total[0], contact.total[1], sink, contact.torque][:channels])
            return out, out

        return jax.jacfwd(predict, has_aux=True)(jnp.concatenate([u, jnp.stack([s, w])]))

    jac, value = jax.vmap(one)(load, slip, slip_angle, contact, slope, radius, width)
    sigma = jnp.concatenate(sigma)
    residuals = (value.T.reshape(-1) - jnp.concatenate(measured)) / sigma
    jacobian = jnp.concatenate([jac[:, j] for j in range(channels)]) / sigma[:, None]
    return residuals, jacobian[:, :-2], jacobian[:, -2:]


def _objective(u, soil, rover, data, bed, params, kinds, robust, quadrature, init_x,
               has_init):
    """(loss, gradient, residuals, Jacobian of the residuals, their sensitivity to log k and
    log kφ and to a test-bed run's measured slip and load (residuals, 4; zero for the rover
    runs), solver unknowns) of one start, from one solve and one forward pass
    of the residual at its roots (`_residuals`); the Jacobian also gives the covariance. The
    equilibria start from `init_x` where `has_init` (a previous evaluation nearby: fewer
    Newton iterations, the same root)."""
    theta = jnp.concatenate([u, jnp.zeros(2, u.dtype)])
    parts, x = [], init_x
    if data[0].shape[0]:  # rover runs
        r, full, x = _residuals(theta, soil, rover, data, params, kinds, quadrature, init_x,
                                has_init)
        parts.append((r, full, jnp.zeros((r.shape[0], 2), r.dtype)))
    if bed is not None:  # test-bed runs
        parts.append(_bed_residuals(theta, soil, bed, params, kinds, quadrature))
    r = jnp.concatenate([q[0] for q in parts])
    full = jnp.concatenate([q[1] for q in parts])
    jac = full[:, :-2]
    soil_jac = jnp.concatenate([full[:, -2:], jnp.concatenate([q[2] for q in parts])], axis=1)
    # NaN residuals (a condition without equilibrium at these parameters) make the loss large
    # but finite, so the line search backs off instead of failing.
    finite = jnp.isfinite(r) & jnp.all(jnp.isfinite(full), axis=1)
    r = jnp.where(finite, r, 1e3)
    jac = jnp.where(finite[:, None], jac, 0.0)
    soil_jac = jnp.where(finite[:, None], soil_jac, jnp.nan)
    if robust:
        return (jnp.sum(jnp.log1p(r * r)), jac.T @ (2.0 * r / (1.0 + r * r)), r, jac, soil_jac,
                x)
    return 0.5 * jnp.sum(r * r), jac.T @ r, r, jac, soil_jac, x


def _evaluate_starts(u, soil, rover, data, bed, params, kinds, robust, quadrature, init_x):
    """`_objective` for every start (rows of `u`), warm-started from `init_x` (starts,
    n_conditions, 4) where finite; compiled once per problem shape, so repeated fits
    (coverage studies, design checks) reuse it, and kept across processes (`exported`)."""
    return exported("fit_evaluation", _evaluate_starts_traced,
                    (u, soil, rover, data, bed, params, kinds, robust, quadrature, init_x))


def _evaluate_starts_traced(u, soil, rover, data, bed, params, kinds, robust, quadrature,
                            init_x):
    has_init = jnp.all(jnp.isfinite(init_x), axis=-1)
    return jax.vmap(lambda v, x0, has: _objective(v, soil, rover, data, bed, params, kinds,
                                                  robust, quadrature, x0, has))(
        u, init_x, has_init)


#: p-value of χ² below which the fit reports that the model does not describe the data.
MISFIT_P_VALUE = 0.01
#: χ²(1) quantile of a 95 % interval.
CHI2_95 = 3.841458820694124
#: Profile grid offsets from the estimate, in standard errors (first round, then wider where
#: the profile has not crossed the threshold yet).
_PROFILE_OFFSETS = (np.array([1.0, 2.0, 3.0, 4.5]), np.array([7.0, 11.0, 17.0, 26.0]))


class _Problem(NamedTuple):
    """What every evaluation of a fit needs (built once by `_prepare`)."""

    soil: Soil
    rover: Rover
    params: tuple
    kinds: tuple
    scales: np.ndarray  # typical scale per parameter (FITTABLE)
    data: tuple  # condition masses, slopes, rolls; run → condition index; measurements, σ;
    # each condition's rover (an index into `rover`, the distinct rovers stacked)
    sigma: np.ndarray  # (2·n_runs,) the residuals' σ (slip, then slip angle)
    measured: np.ndarray  # (2·n_runs,) the measurements (slip, then slip angle [rad])
    n_conditions: int
    n_runs: int
    sigma_replicate: tuple
    robust: bool
    quadrature: object
    # test-bed runs (none: None, 0): their model inputs, measurements and σ (`_bed_parts`),
    # each run's condition (replicate group), the measurements' SE² (channels·n_bed,), and
    # the run-to-run soil variation estimated for them
    bed: tuple | None = None
    n_bed: int = 0
    bed_index: np.ndarray | None = None
    bed_se2: np.ndarray | None = None
    bed_variation: float | None = None
    bed_input_se: np.ndarray | None = None  # (2, n_bed) the measured slip's and load's SE
    # which part of each residual's σ² the replicates estimated (`misfit_reference`): one
    # (share of σ² (its rows,), replicate degrees of freedom) per estimate
    estimated_variance: tuple | None = None
    # the standard errors a table estimated from its replicates' SD (`_se_estimates`)
    se_estimates: tuple = ()


class _Descent(NamedTuple):
    """The end of a batch of descents (leading axis: the batch)."""

    u: np.ndarray  # unconstrained coordinates (B, p)
    value: np.ndarray  # loss (B,)
    residuals: np.ndarray  # whitened residuals (B, 2·n_runs)
    jacobian: np.ndarray  # ∂residuals/∂u (B, 2·n_runs, p)
    soil_jacobian: np.ndarray  # ∂residuals/∂(log k, log kφ, bed slip, bed load) (B, rows, 4)
    unknowns: np.ndarray  # the equilibria's solver unknowns (B, n_conditions, 4)
    history: list  # best loss per iteration
    iterations: int
    converged: bool


def _present(values, se):
    """(values, SE) with a value that is missing (NaN, a table's empty cell) as 0 and its SE
    as inf: its residual and its row of the Jacobian are then 0, and `_present_rows` leaves it
    out of every count."""
    values, se = np.asarray(values, dtype=float), np.asarray(se, dtype=float)
    absent = ~(np.isfinite(values) & np.isfinite(se))
    return np.where(absent, 0.0, values), np.where(absent, np.inf, se)


def _present_rows(problem: _Problem):
    """Which residual rows hold a measurement (rows,): the others' σ is inf (`_present`)."""
    return np.isfinite(problem.sigma)


def _se_estimates(runs, fields, offset):
    """[(residual row, SE² [unit²], degrees of freedom)] of the values whose standard error a
    table estimated from its replicates' SD (`se_dof`), the rows numbered from `offset`,
    channel-major over `fields`."""
    out = []
    for j, name in enumerate(fields):
        for i, run in enumerate(runs):
            nu = run.se_dof.get(name, math.inf)
            se = getattr(run, f"{name}_se")
            if math.isfinite(nu) and math.isfinite(se) and math.isfinite(getattr(run, name)):
                out.append((offset + j * len(runs) + i, se**2, float(nu)))
    return out


def _se_shares(problem: _Problem, sigma, first=0):
    """The table-estimated SEs' entries of `_Problem.estimated_variance` at the residuals'
    σ (rows,), for the rows from `first` on: each row its own estimate."""
    return [(np.array([se2 / sigma[row] ** 2]), nu) for row, se2, nu in problem.se_estimates
            if row >= first]


def _prepare(campaign, soil, params, rovers, run_rover, robust, quadrature,
             testbed=None) -> _Problem:
    """Conditions (a condition: rover, mass, slope, roll), the run → condition index, and
    the weights σ² = SE² + σ²_rep. `rovers`: the distinct rovers; `run_rover` (n_runs,) each
    run's index into them. With `testbed` (a `TestbedCampaign`), its runs too
    (`_prepare_bed`): the residuals are then the rover runs' (slip, slip angle) followed by
    the test-bed runs' (Fx, Fy, sinkage, and the torque where logged)."""
    campaign = Campaign(runs=()) if campaign is None else campaign
    mass, slope, roll = campaign.mass, campaign.slope, campaign.roll
    keys = list(zip(np.asarray(run_rover), np.round(mass, 6), np.round(slope, 8),
                    np.round(roll, 8), strict=True))
    unique = sorted(set(keys))
    index = np.array([unique.index(k) for k in keys])
    cond = np.array(unique, dtype=float).reshape(-1, 4)
    sig_rep = (replicate_sigma(keys, campaign.slip), replicate_sigma(keys, campaign.slip_angle))
    # a value a table leaves out: measured 0 with σ = inf, so its residual and Jacobian are 0
    slip, slip_se = _present(campaign.slip, campaign.slip_se)
    slip_angle, slip_angle_se = _present(campaign.slip_angle, campaign.slip_angle_se)
    sigma_s = np.sqrt(slip_se**2 + sig_rep[0] ** 2)
    sigma_b = np.sqrt(slip_angle_se**2 + sig_rep[1] ** 2)
    # NumPy arrays: the compiled evaluation takes them as they are (no transfer programs)
    data = (cond[:, 1], cond[:, 2], cond[:, 3], index, slip, slip_angle, sigma_s, sigma_b,
            cond[:, 0].astype(int))
    stacked = jax.tree_util.tree_map(lambda *leaves: np.stack([np.asarray(v) for v in leaves]),
                                     *rovers)
    runs = campaign.runs
    problem = _Problem(
        soil=soil, rover=stacked, params=params, kinds=tuple(FITTABLE[p][0] for p in params),
        scales=np.array([FITTABLE[p][1] for p in params]), data=data,
        sigma=np.concatenate([sigma_s, sigma_b]), measured=np.concatenate([slip, slip_angle]),
        n_conditions=len(cond), n_runs=len(runs), sigma_replicate=sig_rep,
        robust=robust, quadrature=quadrature,
        se_estimates=tuple(_se_estimates(runs, ("slip", "slip_angle"), 0)))
    problem = problem._replace(estimated_variance=estimated_variance(
        [(sig_rep[0] ** 2 / sigma_s**2, replicate_dof(index)),
         (sig_rep[1] ** 2 / sigma_b**2, replicate_dof(index))]
        + _se_shares(problem, problem.sigma)) if len(index) else ())
    return problem if testbed is None else _prepare_bed(problem, testbed)


#: The measurements of a test-bed run, in the residuals' order: (field, its SE's field);
#: the torque only where a test-bed run has it.
BED_MEASURED = (("drawbar_pull", "drawbar_pull_se"), ("side_force", "side_force_se"),
                ("sinkage", "sinkage_se"), ("torque", "torque_se"))


def bed_channels(testbed: TestbedCampaign):
    """The measured quantities of `testbed` that the fit uses: Fx, Fy, sinkage, and the
    torque where a run has it (a run without it leaves out its own torque only)."""
    torque = any(math.isfinite(r.torque) and math.isfinite(r.torque_se) for r in testbed.runs)
    return tuple(name for name, _ in BED_MEASURED[:4 if torque else 3])


def _prepare_bed(problem: _Problem, testbed: TestbedCampaign) -> _Problem:
    """`problem` with the test-bed runs appended: the model's inputs (measured load, slip;
    the metadata's slip angle, tilt, slope, wheel), the measurements (Fx, Fy, sinkage) and
    their σ² = SE² + the replicates' pooled scatter (`replicate_groups`); the torque too
    where a run has it (`bed_channels`)."""
    runs = testbed.runs
    labels = replicate_groups(runs)
    index = np.array(labels)
    used = bed_channels(testbed)
    # a value a table leaves out: measured 0 with σ = inf (`_present`)
    parts = [_present(testbed.array(name), testbed.array(se))
             for name, se in BED_MEASURED if name in used]
    measured = [value for value, _ in parts]
    se2 = [se**2 for _, se in parts]
    scatter2 = [replicate_sigma(labels, testbed.array(name)) ** 2 for name in used]
    sigma = [np.sqrt(e + r) for e, r in zip(se2, scatter2, strict=True)]
    # The load is applied (a dead weight, the same for a condition's replicates) and
    # measured by the force sensor, whose drift the mean's SE does not see: its error is the
    # replicates' pooled scatter where that is larger.
    load_error = np.maximum(testbed.array("load_se"),
                            replicate_sigma(labels, testbed.array("load")))
    bed = tuple(testbed.array(n) for n in ("load", "slip", "slip_angle", "contact_angle",
                                           "slope", "wheel_radius", "wheel_width"))
    bed += tuple(measured) + tuple(sigma)
    estimated = [(r / sg**2, replicate_dof(index)) for r, sg in zip(scatter2, sigma,
                                                                    strict=True)]
    offset = len(problem.sigma)
    problem = problem._replace(
        bed=bed, n_bed=len(runs), bed_index=index, bed_se2=np.concatenate(se2),
        bed_input_se=np.stack([testbed.array("slip_se"), load_error]),
        sigma=np.concatenate([problem.sigma, *sigma]),
        measured=np.concatenate([problem.measured, *measured]),
        se_estimates=problem.se_estimates + tuple(_se_estimates(runs, used, offset)))
    return problem._replace(estimated_variance=problem.estimated_variance + estimated_variance(
        estimated + _se_shares(problem, problem.sigma, offset)))


def _component_weights(problem: _Problem, campaign, soil_jacobian, residuals, weights):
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
    n, m = problem.n_runs, problem.n_bed
    present = _present_rows(problem)
    scale = np.where(present, problem.sigma, 0.0)  # the rows without a measurement: 0
    spread = np.sum((soil_jacobian[:, :2] * scale[:, None]) ** 2, axis=1)
    errors = residuals * scale  # measured − model, unwhitened (sign aside)
    if not (np.all(np.isfinite(spread[present])) and np.all(np.isfinite(errors[present]))):
        return None
    spread, errors = np.where(present, spread, 0.0), np.where(present, errors, 0.0)
    sigma = problem.sigma.copy()
    estimated = []  # the replicate estimates' shares of σ² (`misfit_reference`)
    components = {}
    parts = []
    if n:
        se = np.concatenate([_present(campaign.slip, campaign.slip_se)[1],
                             _present(campaign.slip_angle, campaign.slip_angle_se)[1]])
        parts.append(("rover", slice(0, 2 * n), np.asarray(problem.data[3]), se**2,
                      np.zeros(2 * n), 2, weights == "components"))
    if m:
        bed_rows = slice(2 * n, None)
        # the measured slip's and load's errors, carried through the model
        inputs2 = np.sum((soil_jacobian[bed_rows, 2:] * scale[bed_rows, None]
                          * np.tile(problem.bed_input_se.T, (len(problem.bed_se2) // m, 1)))
                         ** 2, axis=1)
        if not np.all(np.isfinite(inputs2[present[bed_rows]])):
            return None
        channels = len(problem.bed_se2) // m
        parts.append(("testbed", bed_rows, problem.bed_index, problem.bed_se2, inputs2,
                      channels, True))
    total = len(sigma)
    # a table's condition means: n runs whose SD the table gives (`_se_estimates`)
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
    data = problem.data[:6] + (sigma[:n], sigma[n:2 * n]) + problem.data[8:]
    bed = problem.bed
    if m:
        inputs, measured, _ = _bed_parts(bed)
        bed = inputs + measured + tuple(sigma[2 * n + j * m:2 * n + (j + 1) * m]
                                        for j in range(len(measured)))
    bed_variation = math.sqrt(components["testbed"].soil2) if m else None
    return problem._replace(data=data, sigma=sigma, bed=bed, bed_variation=bed_variation,
                            estimated_variance=estimated_variance(estimated)), components


def _start_points(problem: _Problem, starts, seed):
    """The unconstrained starts (starts, p): the soil's own values first, then perturbations by
    factors drawn in [1/3, 3], kept away from the bounds (where sigmoid and softplus flatten
    the gradient)."""
    soil, params, kinds = problem.soil, problem.params, problem.kinds
    rng = np.random.default_rng(seed)

    def start_value(p, value):
        kind, scale = FITTABLE[p]
        if kind == "delta":
            return min(max(value, 0.1 * float(soil.phi)), 0.9 * float(soil.phi))
        if kind == "nonnegative":
            return max(value, 0.2 * scale)
        return value

    points = [np.array([_to_unconstrained(k, start_value(p, float(field_value(soil, p))), soil)
                        for p, k in zip(params, kinds, strict=True)])]
    for _ in range(starts - 1):
        factors = np.exp(rng.uniform(math.log(1 / 3), math.log(3), len(params)))
        natural = [float(field_value(soil, p)) * f if FITTABLE[p][0] != "delta" else
                   min(float(field_value(soil, p)) * f + 0.05 * f, 0.95 * float(soil.phi))
                   for p, f in zip(params, factors, strict=True)]
        natural = [start_value(p, max(v, 1e-3 * FITTABLE[p][1]))
                   for v, p in zip(natural, params, strict=True)]
        points.append(np.array([_to_unconstrained(k, v, soil)
                                for v, k in zip(natural, kinds, strict=True)]))
    return np.stack(points)


def _descend(problem: _Problem, u, init_x, *, fixed=None, method="gauss-newton",
             max_steps=200, gtol=1e-6, xtol=1e-9, ftol=1e-10, progress=None) -> _Descent:
    """Minimise the loss from every row of `u` (B, p) at once, the equilibria warm-started from
    `init_x` (B, n_conditions, 4; NaN rows: cold). `fixed` (p,) bool marks coordinates held at
    their starting value (a profile).

    Directions: Levenberg–Marquardt (Gauss–Newton on the whitened residuals, damped) or optax's
    L-BFGS; the step length by backtracking on the loss, done here so that one compiled
    function (loss, gradient and Jacobian of every row: `_evaluate_starts`) serves the fit and
    its profiles. Stops when the gradient's max norm is below `gtol`, the step below `xtol`, or
    the decrease the quadratic model predicts below `ftol` times the loss (there the loss's
    own numerical noise, from the equilibrium's tolerance, is as large as the gain).
    """
    p = problem
    free = np.ones(u.shape[1], bool) if fixed is None else ~np.asarray(fixed)
    u_bounds = _u_bounds(p.kinds)

    def evaluate(v, x0):
        out = _evaluate_starts(np.asarray(v, float), p.soil, p.rover, p.data, p.bed, p.params,
                               p.kinds, p.robust, p.quadrature, np.asarray(x0, float))
        value, grad, r, jac, soil_jac, x = (np.array(a) for a in out)
        return value, grad * free, r, jac * free, soil_jac, x

    lbfgs = method == "lbfgs"  # optax and its state only then (imported, compiled on demand)
    state = direction = None
    if lbfgs:
        import optax

        optimizer = optax.lbfgs(learning_rate=1.0, linesearch=None)
        direction = jax.jit(jax.vmap(lambda g, st, x: optimizer.update(g, st, x)))
        state = jax.vmap(optimizer.init)(jnp.asarray(u))
    value, grad, r_now, j_now, sj_now, x_now = evaluate(u, init_x)
    u = np.array(u, dtype=float)
    damping = np.full(len(u), 1e-3)
    history, converged_all, it = [], False, 0
    active = np.isfinite(value)
    for it in range(1, max_steps + 1):
        # Coordinates held this iteration: those fixed by the caller, and those at a bound
        # that the gradient pushes against (projected descent; released once it turns).
        at_bound = ((u <= u_bounds[0]) & (grad > 0)) | ((u >= u_bounds[1]) & (grad < 0))
        moving = free[None, :] & ~at_bound
        grad = grad * moving
        if lbfgs:
            updates, new_state = direction(jnp.asarray(grad), state, jnp.asarray(u))
            updates = np.array(updates) * moving
        else:
            new_state = state
            updates = _marquardt_steps(j_now, r_now, grad, moving, damping, p.robust)
        slope_dir = np.sum(updates * grad, axis=1)
        # fall back to steepest descent where the direction is not a descent direction
        bad = ~(slope_dir < 0)
        updates[bad] = -grad[bad] / np.maximum(np.abs(grad[bad]).max(axis=1, keepdims=True), 1.0)
        slope_dir = np.sum(updates * grad, axis=1)
        predicted_gain = -0.5 * slope_dir  # of the quadratic model, at the full step
        # Where the model predicts less gain than the loss's noise, stop without searching.
        settled = active & (predicted_gain < ftol * np.maximum(np.abs(value), 1e-300))
        searching = active & ~settled
        now = (u, value, grad, r_now, j_now, sj_now, x_now)
        accepted, t, (cand, cand_value, cand_grad, cand_r, cand_j, cand_sj, cand_x) = \
            _line_search(evaluate, now, updates, slope_dir, searching, u_bounds)
        # Marquardt's rule: trust the Gauss–Newton model more after a full step, less after a cut.
        damping = np.where(accepted & (t == 1.0), np.maximum(damping / 3.0, 1e-9),
                           np.minimum(damping * 4.0, 1e6))
        step_size = np.max(np.abs(cand - u), axis=1)
        if lbfgs:
            state = jax.tree_util.tree_map(
                lambda new, old, keep=accepted: jnp.where(
                    keep.reshape((-1,) + (1,) * (new.ndim - 1)), new, old), new_state, state)
        u, value, grad, r_now, j_now, x_now = cand, cand_value, cand_grad, cand_r, cand_j, cand_x
        sj_now = cand_sj
        history.append(float(np.nanmin(np.where(np.isfinite(value), value, np.inf))))
        if progress is not None:
            progress(it, max_steps, history[-1])
        # A failed line search raises the damping (a shorter, more gradient-like step) and
        # tries again; it ends the start only once the damping is at its ceiling.
        stuck = ~accepted & ((damping >= 1e6) | (method == "lbfgs"))
        done = (np.max(np.abs(grad), axis=1) < gtol) | (accepted & (step_size < xtol)) | \
            stuck | settled
        active &= ~done
        if not np.any(active):
            converged_all = True
            break
    return _Descent(u=u, value=value, residuals=r_now, jacobian=j_now, soil_jacobian=sj_now,
                    unknowns=x_now, history=history, iterations=it, converged=converged_all)


def _marquardt_steps(jacobian, residuals, grad, moving, damping, robust):
    """Levenberg–Marquardt steps of every row (B, p): (JᵀWJ + λ·diag)⁻¹ times the negative
    gradient, W the Cauchy loss's weights where `robust`; held coordinates (not `moving`) get
    a unit diagonal and no coupling, so their step is zero."""
    updates = np.zeros_like(grad)
    for i in range(len(grad)):
        weights = 2.0 / (1.0 + residuals[i] ** 2) if robust else np.ones_like(residuals[i])
        hess = jacobian[i].T @ (weights[:, None] * jacobian[i])
        held = ~moving[i]
        hess[held, :] = 0.0
        hess[:, held] = 0.0
        hess[held, held] = 1.0
        scale = np.diag(hess) + 1e-12 * max(np.max(np.diag(hess)), 1e-300)
        try:
            updates[i] = -np.linalg.solve(hess + damping[i] * np.diag(scale), grad[i])
        except np.linalg.LinAlgError:
            updates[i] = -grad[i]
    return updates


def _line_search(evaluate, now, updates, slope_dir, searching, u_bounds):
    """Backtracking (t = 1, ½, ... at most 12 times, Armijo's condition with 1e-4) of every
    `searching` row from `now` = (u, loss, gradient, residuals, Jacobian, soil Jacobian,
    unknowns), all rows evaluated together. Returns (accepted (B,), t (B,), the rows'
    new `now`: the accepted trial's, else the old)."""
    u, value = now[0], now[1]
    t = np.ones(len(u))
    accepted = np.zeros(len(u), bool)
    cand = tuple(a.copy() for a in now)
    for _ in range(12 if np.any(searching) else 0):
        trial = np.clip(u + t[:, None] * updates, *u_bounds)
        out = evaluate(trial, now[6])
        ok = np.isfinite(out[0]) & (out[0] <= value + 1e-4 * t * slope_dir) & ~accepted & \
            searching
        for c, new in zip(cand, (trial, *out), strict=True):
            c[ok] = new[ok]
        accepted |= ok
        if np.all(accepted | ~searching):
            break
        t = np.where(accepted, t, 0.5 * t)
    return accepted, t, cand


class _Uncertainty(NamedTuple):
    covariance: np.ndarray  # (p, p) in natural units
    model_covariance: np.ndarray  # (p, p): (JᵀJ)⁻¹, unscaled
    stderr: np.ndarray  # (p,)
    correlation: np.ndarray  # (p, p)
    kind: str
    chi2: float
    dof: int
    p_value: float
    misfit: bool
    information_eigenvalues: np.ndarray
    sigma_dof: float
    lack_of_fit: tuple | None  # (F, dof of the lack of fit, dof of the pure error, p)
    misfit_kind: str | None  # "lack of fit", "scatter", "unknown" (no replicates) or None


def _residual_groups(problem: _Problem):
    """Each residual row's replicate group (a channel of one condition), (rows,)."""
    n, m = problem.n_runs, problem.n_bed
    parts = []
    if n:
        index = np.asarray(problem.data[3])
        parts += [index, index + problem.n_conditions]
    if m:
        offset = 2 * problem.n_conditions
        groups = int(np.max(problem.bed_index)) + 1
        for j in range(len(problem.bed_se2) // m):
            parts.append(offset + j * groups + np.asarray(problem.bed_index))
    return np.concatenate(parts)


def _model_meat(problem: _Problem, jacobian, soil_jacobian, components):
    """Σ_runs J_rᵀ C_r J_r: the whitened residuals' covariance C_r of each run under the
    variance model (1 on the diagonal by the weights' construction; off it the run's shared
    soil, v²·Σ_f ∂r_a/∂log f·∂r_b/∂log f, and for a test-bed run its measured slip's and
    load's errors), from the final evaluation's whitened sensitivities `soil_jacobian`
    (rows, 4: log k, log kφ, the run's slip, its load)."""
    n, m = problem.n_runs, problem.n_bed
    present = _present_rows(problem)
    jac = np.where(present[:, None], jacobian, 0.0)
    sens = np.where(present[:, None], np.nan_to_num(soil_jacobian), 0.0)
    averaged = np.ones(len(present))
    for row, _, nu in problem.se_estimates:
        averaged[row] = nu + 1
    meat = np.zeros((jac.shape[1], jac.shape[1]))
    blocks = []
    if n:
        v2 = components["rover"].soil2 if "rover" in components else 0.0
        blocks += [(np.array([i, n + i]), v2, None) for i in range(n)]
    if m:
        v2 = components["testbed"].soil2 if "testbed" in components else 0.0
        channels = (len(present) - 2 * n) // m
        blocks += [(2 * n + j + m * np.arange(channels), v2, problem.bed_input_se[:, j])
                   for j in range(m)]
    for rows, v2, inputs in blocks:
        g = sens[rows, :2]
        cov = v2 * (g @ g.T) / averaged[rows][0]
        if inputs is not None:
            h = sens[rows, 2:] * inputs[None, :]
            cov = cov + h @ h.T
        cov[np.diag_indices(len(rows))] = 1.0
        meat += jac[rows].T @ cov @ jac[rows]
    return meat


def _uncertainty(problem: _Problem, residuals, jacobian, correlated=None) -> _Uncertainty:
    """Covariance of the estimate from the whitened residuals (2·n_runs,) and their Jacobian
    in the natural parameters (2·n_runs, p), and the misfit test.

    The cluster-robust sandwich with one cluster per run (a run's slip and slip angle share
    that run's soil, so their errors are correlated, which (JᵀJ)⁻¹ ignores: it came out 1.5×
    too narrow over repeated synthetic campaigns) where there are at least 5 runs per
    parameter, else Gauss–Newton (JᵀJ)⁻¹ scaled by max(1, χ²/dof). **Misfit**, two tests at
    p < `MISFIT_P_VALUE`: the condition means do not fit (`lack_of_fit`: their scatter about
    the model against the replicates' own scatter, kind "lack of fit": the model does not
    describe these data), or χ² is improbably large (χ²/dof against F(dof, ν), ν the effective
    degrees of freedom of the σ estimated from the replicates, `misfit_reference`) while the
    condition means fit (kind "scatter": the runs scatter otherwise than the weights assumed;
    "unknown" without replicates to tell). A misfit cannot be told from noise by the
    covariance alone, so the covariance is then also multiplied by the larger of χ²/dof and
    the lack of fit's F (deliberately conservative, since part of a misfit is bias).
    """
    n_par = len(problem.params)
    present = _present_rows(problem)
    dof = max(int(np.sum(present)) - n_par, 1)
    chi2 = float(np.sum(residuals[present] ** 2))
    reference, inflation = misfit_reference(dof, problem.estimated_variance,
                                            int(np.sum(present)))
    f_mean = reference / (reference - 2) if 2 < reference < math.inf else 1.0  # F's mean
    p_value = f_survival(chi2 / dof / inflation * f_mean, dof, reference)
    # a table's condition means: their replicates' SDs are pure error of their own
    summarised = (sum(nu * se2 / problem.sigma[row] ** 2 for row, se2, nu in
                      problem.se_estimates), int(sum(nu for _, _, nu in problem.se_estimates)))
    lof = lack_of_fit(residuals[present], _residual_groups(problem)[present], n_par,
                      summarised)
    lof_flagged = lof is not None and lof[3] < MISFIT_P_VALUE
    misfit = bool(p_value < MISFIT_P_VALUE or lof_flagged)
    misfit_kind = None
    if misfit:
        misfit_kind = "lack of fit" if lof_flagged else ("scatter" if lof is not None
                                                         else "unknown")
    info = jacobian.T @ jacobian
    bread = np.linalg.pinv(info)
    scores = _cluster_scores(problem, jacobian * residuals[:, None])
    clusters = len(scores)
    meat = scores.T @ scores * clusters / max(clusters - n_par, 1)
    if correlated is not None:
        # the variance model's own covariance of each run's residuals (its channels share
        # the run's soil and inputs): no residual-based meat, whose few clusters that move
        # a parameter make it noisy and low
        cov = bread @ _model_meat(problem, jacobian, *correlated) @ bread
        kind = "model-based sandwich (the variance model's covariance per run)"
        cov, kind = cov * max(1.0, chi2 / dof), kind + ", scaled by chi2/dof when above 1"
    elif clusters >= 5 * n_par:
        cov, kind = bread @ meat @ bread, "cluster-robust sandwich (per run)"
    else:
        cov, kind = bread * max(1.0, chi2 / dof), "Gauss-Newton (J'J)^-1, scaled by chi2/dof " \
            "when above 1"
    widen = max(chi2 / dof, lof[0] if lof_flagged else 1.0, 1.0)
    if misfit:
        cov = cov * widen
        kind += (", widened by the lack of fit's F" if widen > chi2 / dof else
                 ", widened by chi2/dof") + " for the misfit"
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    corr = cov / np.outer(se, se) if np.all(se > 0) else np.full_like(cov, np.nan)
    scaled = np.diag(problem.scales) @ info @ np.diag(problem.scales)
    return _Uncertainty(covariance=cov, model_covariance=bread, stderr=se, correlation=corr,
                        kind=kind, chi2=chi2, dof=dof, p_value=p_value, misfit=misfit,
                        information_eigenvalues=np.linalg.eigvalsh(scaled),
                        sigma_dof=reference, lack_of_fit=lof, misfit_kind=misfit_kind)


def _cluster_scores(problem: _Problem, rows):
    """Per-row scores (residuals × Jacobian rows, (residuals, p)) summed per run (a cluster:
    a rover run's slip and slip angle; a test-bed run's channels), (runs, p)."""
    n, m = problem.n_runs, problem.n_bed
    parts = []
    if n:
        parts.append(rows[:n] + rows[n:2 * n])
    if m:
        bed = rows[2 * n:]
        parts.append(bed.reshape(-1, m, bed.shape[1]).sum(axis=0))
    return np.concatenate(parts)


class _Profile(NamedTuple):
    interval: dict  # name → (low, high), ±inf where the profile never crossed the threshold
    values: dict  # name → (grid values, Δχ²/c) with the estimate included
    lower_loss: bool  # a profile point found a lower loss than the fit: not the minimum


def _domain(name, soil):
    """(lowest, highest) admissible value of a fittable field."""
    kind = FITTABLE[name][0]
    if kind in ("positive", "nonnegative"):
        return 0.0, math.inf
    if kind == "delta":
        return 0.0, float(soil.phi)
    if kind == "angle":
        return 0.0, 0.5 * math.pi
    return -math.inf, math.inf


def _profile(problem: _Problem, u_best, x_best, theta, stderr, threshold_scale, loss_best,
             width, ftol, progress=None, u_jacobian=None):
    """95 % profile-likelihood intervals: for each parameter, the loss minimised over the
    others at a grid of fixed values; the interval is where Δχ²/c ≤ χ²₁(0.95), c the ratio
    of the reported variance to the model-based one (so a sandwich or misfit-widened variance
    widens the profile's threshold alike). The grid runs ±1–4.5 standard errors, then
    7–26 on a side not yet crossed, clipped to the domain (a bound is itself a grid point);
    crossings by linear interpolation of the signed root √(Δχ²/c). A side never crossed
    within the domain extends to the domain's bound (a boundary estimate such as c_a = 0 then
    gets [0, high]); one never crossed within 26 standard errors is open (±inf). The grid's
    fits are independent: they run batched, `width` at a time, warm-started at the estimate
    moved along the profile's linear prediction (the others' conditional optimum under the
    Gauss–Newton model of `u_jacobian`, the whitened residuals' Jacobian in the descent
    coordinates (2·n_runs, p)): the same minima, reached in fewer iterations."""
    soil, params = problem.soil, problem.params
    intervals, values, lower = {}, {}, False
    planned = 2 * len(_PROFILE_OFFSETS[0]) * len(params)  # the first round's points
    done = 0
    for i, name in enumerate(params):
        low_bound, high_bound = _domain(name, soil)
        spread = stderr[i] if np.isfinite(stderr[i]) and stderr[i] > 0 else \
            0.1 * max(abs(theta[i]), FITTABLE[name][1])
        grid_values, grid_d = [theta[i]], [0.0]
        ends = {}
        for offsets in _PROFILE_OFFSETS:
            sides = [sd for sd in (-1.0, 1.0) if sd not in ends]
            if not sides:
                break
            points = []
            for sd in sides:
                bound = low_bound if sd < 0 else high_bound
                for off in offsets:
                    v = theta[i] + sd * off * spread
                    if (sd < 0 and v <= bound) or (sd > 0 and v >= bound):
                        points.append(bound)
                        break
                    points.append(v)
            points = np.array(points)
            d = _profile_points(problem, i, points, u_best, x_best, threshold_scale[i],
                                loss_best, width, ftol, u_jacobian)
            done += len(points)
            planned = max(planned, done)
            if progress is not None:
                progress(done, planned)
            lower |= bool(np.any(d < -1e-6 * max(loss_best, 1.0)))
            grid_values += points.tolist()
            grid_d += np.maximum(d, 0.0).tolist()
            order = np.argsort(grid_values)
            gv, gd = np.array(grid_values)[order], np.array(grid_d)[order]
            values[name] = (gv, gd)
            for sd in sides:
                ends_here = _crossing(gv, gd, theta[i], sd)
                if ends_here is not None:
                    ends[sd] = ends_here
                else:
                    reached = np.any(gv == (low_bound if sd < 0 else high_bound))
                    if reached:
                        ends[sd] = low_bound if sd < 0 else high_bound
        intervals[name] = (ends.get(-1.0, -math.inf), ends.get(1.0, math.inf))
    if progress is not None:
        progress(done, done)  # the grids' true size (a bound cuts a side short)
    return _Profile(interval=intervals, values=values, lower_loss=lower)


def _crossing(grid, d, centre, side):
    """Where the signed root √d crosses 1.96 on `side` of `centre`, or None (not crossed)."""
    level = math.sqrt(CHI2_95)
    if side > 0:
        idx = np.nonzero(grid > centre)[0]
    else:
        idx = np.nonzero(grid < centre)[0][::-1]
    prev_v, prev_r = centre, 0.0
    for j in idx:
        if not np.isfinite(d[j]):
            continue
        r = math.sqrt(d[j])
        if r >= level:
            return prev_v + (level - prev_r) / (r - prev_r) * (grid[j] - prev_v)
        prev_v, prev_r = grid[j], r
    return None


def _profile_points(problem, i, points, u_best, x_best, scale, loss_best, width, ftol,
                    u_jacobian=None):
    """Δχ²/c at fixed values `points` of parameter i (the others re-fitted), batched."""
    kind = problem.kinds[i]
    fixed = np.zeros(len(problem.params), bool)
    fixed[i] = True
    out = np.full(len(points), np.nan)
    follow = np.zeros(len(problem.params))  # ∂u_others/∂u_i along the profile (linear model)
    if u_jacobian is not None and np.all(np.isfinite(u_jacobian)):
        cov = np.linalg.pinv(u_jacobian.T @ u_jacobian)
        if cov[i, i] > 0:
            follow = cov[:, i] / cov[i, i]
    follow[i] = 0.0
    low, high = _u_bounds(problem.kinds)
    for start in range(0, len(points), width):
        chunk = points[start:start + width]
        natural = np.concatenate([chunk, np.full(width - len(chunk), chunk[0])])
        moved = np.array([_to_unconstrained(kind, v, problem.soil) for v in natural])
        u = np.clip(u_best[None, :] + np.outer(moved - u_best[i], follow), low, high)
        u[:, i] = moved
        x0 = np.repeat(x_best[None], width, axis=0)
        run = _descend(problem, u, x0, fixed=fixed, ftol=ftol)
        # 2ΔL is Δχ² for the squared loss (for the Cauchy loss, its analogue)
        out[start:start + len(chunk)] = 2.0 * (run.value[:len(chunk)] - loss_best) / scale
    return out


def fit(campaign: Campaign, soil: Soil, params=("k", "delta", "ca"), rover: Rover | None = None,
        *, robust: bool = False, starts: int = 3, method: str = "gauss-newton",
        max_steps: int = 200, gtol: float = 1e-6,
        xtol: float = 1e-9, ftol: float = 1e-10, seed: int = 0, quadrature=DEFAULT_QUADRATURE,
        profile: bool = True, weights: str = "components", curves=None, progress=True,
        profile_progress=None, testbed: TestbedCampaign | None = None,
        outliers: str = "refuse") -> FitResult:
    """Fit `params` (fields of `soil`) to the measured slip ratio and slip angle of `campaign`,
    and/or the measured forces and sinkage of single-wheel `testbed` runs.

    Args:
        campaign: runs from `read_campaign` (or a `Campaign` built by hand); None for a fit of
            test-bed runs alone.
        soil: the starting soil; fields not in `params` stay fixed at its values.
        params: names of scalar `Soil` fields to fit (see `FITTABLE`).
        rover: the rover (default El-Dorado-II-A), or a sequence of one per run (a campaign
            of several rovers); each run's mass replaces the rover's.
        robust: use a Cauchy loss (ρ(r) = log(1 + r²)) instead of squares, against outliers.
        starts: number of starting points, batched with `vmap` (the first is `soil` itself,
            the others perturb it by factors drawn in [1/3, 3] in the natural scale).
        method: "gauss-newton" (Levenberg–Marquardt on the whitened residuals, the Jacobian
            coming through the implicit equilibrium) or "lbfgs" (optax's L-BFGS directions).
            Both use a backtracking line search on the loss.
        max_steps: iterations at most; stops when the gradient's max norm (in the
            unconstrained coordinates) is below `gtol`, the step below `xtol`, or the decrease
            the step's quadratic model predicts below `ftol` times the loss.
        profile: compute profile-likelihood intervals (`interval95`; without it they are the
            Wald intervals).
        weights: "components" (default): each run's σ² = SE² + σ0² + v²·spread of its
            condition, σ0² a scatter per channel that is the same at every condition and v
            the run-to-run variation of k and kφ, both estimated from the replicates
            (`_component_weights`; the descent runs twice, the second time from the first's
            end with these weights); "soil-variation": the same with σ0 = 0 for the rover
            runs; "pooled": σ² = SE² + the replicates' pooled scatter, the same at every
            condition. Without replicates all three are SE² alone.
        curves: optional (run index (M,), roll [rad] (M,)): the fitted model is also
            evaluated at each run's rover, mass and slope with these rolls (a plot's curves;
            `FitResult.curve_slip`), with the fit's own compiled evaluation, so a plot adds
            no compilation.
        progress: True (default): a line on stderr per descent iteration and per batch of
            the profiles' constrained fits; False or None: silent; or a callback(iteration,
            max_steps, best_loss) of the descent.
        profile_progress: optional callback(points done, points planned) of the profiles
            (with `progress=True`, the printed lines').
        testbed: optional test-bed runs from `read_testbed`: their residuals (Fx, Fy,
            sinkage, each whitened by its σ) join the rover runs' in one weighted least-squares
            problem (one soil for both; the test bed's run-to-run soil variation is
            estimated apart from the sandbox's).
        outliers: "refuse" (default): a run whose measurement sits far from its replicates
            (`find_outliers`: a unit mistake, a failed run) stops the fit with an
            `InputError` naming it, before it can inflate the variance model that would hide
            it; leave such runs out with `without_outliers`, or "keep" them.

    Returns:
        A `FitResult`.
    """
    params = _check_arguments(campaign, soil, params, method, weights, starts, testbed)
    _check_tolerances(max_steps, gtol, xtol, ftol)
    if outliers not in ("refuse", "keep"):
        raise InputError(f"outliers must be 'refuse' or 'keep', got {outliers!r}.")
    for name, value in (("progress", progress), ("profile_progress", profile_progress)):
        if not (value is None or isinstance(value, bool) or callable(value)):
            raise InputError(f"{name} must be True, False, None or a callback, got "
                             f"{type(value).__name__}.")
    if outliers == "refuse":
        from ._outliers import find_outliers

        found = find_outliers(campaign, testbed)
        if found:
            raise InputError(f"{found[0].describe()}; leave it out "
                             "(terrajax.without_outliers) or fit with outliers='keep'.")
    campaign = Campaign(runs=()) if campaign is None else campaign
    n_runs = len(campaign.runs)
    n_bed = 0 if testbed is None else len(testbed.runs)
    rovers, run_rover = _distinct_rovers(rover, n_runs)
    if 2 * n_runs + 3 * n_bed <= len(params):
        raise InputError(f"{n_runs + n_bed} runs cannot determine {len(params)} parameters.")
    curves = None if curves is None else _check_curves(curves, n_runs)

    problem = _prepare(campaign, soil, params, rovers, run_rover, robust, quadrature, testbed)
    if int(np.sum(_present_rows(problem))) <= len(params):
        raise InputError(f"{int(np.sum(_present_rows(problem)))} measured values cannot "
                         f"determine {len(params)} parameters.")
    line = None
    if progress is True:
        from ._progress import IterationLine, fit_progress_lines

        line = IterationLine()
        progress, printed = fit_progress_lines(line)
        profile_progress = printed if profile_progress is None else profile_progress
    elif progress is False:
        progress = None
    # One batch width for the starts and the profile's grid, so one compiled evaluation
    # serves both (the padding repeats the first start).
    width = max(starts, 2)
    descent = dict(method=method, max_steps=max_steps, gtol=gtol, xtol=xtol, ftol=ftol)
    problem, run, best, history, iterations, components = _two_passes(
        problem, campaign, starts, width, seed, weights, descent, progress)
    u_best = run.u[best]
    theta, dtheta_du = np.array([_natural_and_slope(k, u_best[i], soil)
                                 for i, k in enumerate(problem.kinds)]).T
    res = run.residuals[best]
    code = CONVERGED if run.converged else MAX_STEPS_REACHED
    if not np.all(np.isfinite(res)) or np.any(np.abs(res) >= 1e3):
        code = MODEL_FAILED
    # the Jacobian in the natural parameters: chain rule through the bound transforms
    unc = _uncertainty(problem, res, run.jacobian[best] / dtheta_du[None, :],
                       None if components is None else (run.soil_jacobian[best], components))
    se = unc.stderr
    wald = {p: _clip_to_domain(p, theta[i] - 1.96 * se[i], theta[i] + 1.96 * se[i], soil)
            for i, p in enumerate(params)}
    profiled = None
    if profile and code != MODEL_FAILED:
        model_var = np.diag(unc.model_covariance)
        scale = np.where(model_var > 0, se**2 / np.where(model_var > 0, model_var, 1.0), 1.0)
        profiled = _profile(problem, u_best, run.unknowns[best], theta, se,
                            np.maximum(scale, 1e-12), float(run.value[best]), width, ftol,
                            profile_progress, run.jacobian[best])
    interval = wald if profiled is None else profiled.interval
    failure = _failure(code, iterations, unc)
    verdict, reason = _verdicts(params, theta, se, interval, unc.correlation, problem.scales,
                                profiled is not None, soil, failure)
    present = _present_rows(problem)
    predicted = np.where(present, res * np.where(present, problem.sigma, 0.0)
                         + problem.measured, np.nan)  # NaN: no measurement to invert
    channels = 0 if testbed is None else len(bed_channels(testbed))
    bed_predicted = predicted[2 * n_runs:].reshape(channels, n_bed)
    bed_sigma = problem.sigma[2 * n_runs:].reshape(channels, n_bed)
    curve = (None, None) if curves is None else _curves(problem, u_best, campaign, run_rover,
                                                         *curves, width)
    if line is not None:
        line.end()
    return FitResult(
        params=params, estimate={p: float(theta[i]) for i, p in enumerate(params)},
        stderr={p: float(se[i]) for i, p in enumerate(params)}, covariance=unc.covariance,
        correlation=unc.correlation, interval95=interval, wald_interval95=wald,
        interval_kind="profile likelihood" if profiled is not None else "Wald",
        profile=None if profiled is None else profiled.values,
        soil=with_fields(soil, params, [float(v) for v in theta]),
        loss_history=np.array(history), loss=float(run.value[best]),
        chi2_per_dof=unc.chi2 / unc.dof, chi2=unc.chi2, dof=unc.dof, p_value=unc.p_value,
        sigma_dof=unc.sigma_dof,
        misfit=unc.misfit, profile_found_lower_loss=bool(profiled is not None and
                                                         profiled.lower_loss),
        predicted_slip=predicted[:n_runs], predicted_slip_angle=predicted[n_runs:2 * n_runs],
        code=_CODES[code], iterations=iterations, failure=failure,
        information_eigenvalues=unc.information_eigenvalues, verdict=verdict, reason=reason,
        sigma_replicate=problem.sigma_replicate, starts=starts, covariance_kind=unc.kind,
        weights=_WEIGHTS_LABEL[weights] if components is not None else "pooled",
        soil_variation=(math.sqrt(components["rover"].soil2)
                        if components is not None and "rover" in components else None),
        variance=_variance_report(components, problem),
        lack_of_fit=unc.lack_of_fit, misfit_kind=unc.misfit_kind,
        sigma_slip=problem.sigma[:n_runs],
        sigma_slip_angle=problem.sigma[n_runs:2 * n_runs], curve_slip=curve[0],
        curve_slip_angle=curve[1],
        **({} if not n_bed else dict(
            predicted_drawbar_pull=bed_predicted[0], predicted_side_force=bed_predicted[1],
            predicted_sinkage=bed_predicted[2], sigma_drawbar_pull=bed_sigma[0],
            sigma_side_force=bed_sigma[1], sigma_sinkage=bed_sigma[2],
            **({} if channels < 4 else dict(predicted_torque=bed_predicted[3],
                                            sigma_torque=bed_sigma[3])),
            testbed_soil_variation=problem.bed_variation)),
        inseparable=_inseparable(params, unc),
        chi2_parts={kind: (float(np.sum(res[rows] ** 2)), int(np.sum(present[rows])))
                    for kind, rows in (("rover", slice(0, 2 * n_runs)),
                                       ("testbed", slice(2 * n_runs, None)))
                    if len(res[rows])})


def _curves(problem: _Problem, u_best, campaign, run_rover, runs, rolls, width):
    """The model's (s, β) at the fitted soil for each (run's rover, mass, slope; roll), by the
    fit's own compiled evaluation: the conditions go into its condition slots (n_conditions
    at a time, the rest padded), so nothing new is compiled."""
    n = problem.n_conditions
    slip, slip_angle = np.full(len(runs), np.nan), np.full(len(runs), np.nan)
    u = np.repeat(u_best[None, :], width, axis=0)
    cold = np.full((width, n, 4), np.nan)
    for start in range(0, len(runs), n):
        picked = np.arange(start, min(start + n, len(runs)))
        fill = np.concatenate([picked, np.full(n - len(picked), picked[0])])
        r = runs[fill]
        # the descent's compiled program, test-bed part and all: evaluating that part too
        # (tens of ms a call with 288 runs) costs less than compiling a rover-only program
        data = (np.asarray(campaign.mass[r], float), np.asarray(campaign.slope[r], float),
                np.asarray(rolls[fill], float), *problem.data[3:8], np.asarray(run_rover)[r])
        out = _evaluate_starts(u, problem.soil, problem.rover, data, problem.bed,
                               problem.params, problem.kinds, problem.robust,
                               problem.quadrature, cold)
        x = np.asarray(out[5])[0]  # (n, 4) the solver's unknowns (NaN: no equilibrium)
        slip[picked], slip_angle[picked] = x[:len(picked), 2], x[:len(picked), 3]
    return slip, slip_angle


def _check_arguments(campaign, soil, params, method, weights, starts, testbed=None):
    """`fit`'s arguments checked before any work; returns `params` as a tuple."""
    if testbed is not None and not isinstance(testbed, TestbedCampaign):
        raise InputError("testbed must be a terrajax TestbedCampaign (from read_testbed).")
    if campaign is None and testbed is None:
        raise InputError("fit needs rover runs (campaign), test-bed runs (testbed), or both.")
    if campaign is not None and not isinstance(campaign, Campaign):
        raise InputError("campaign must be a terrajax Campaign (from read_campaign).")
    if not isinstance(soil, Soil):
        raise InputError(f"soil must be a terrajax.Soil, got {type(soil).__name__}.")
    params = tuple(params)
    if not params:
        raise InputError("params must name at least one Soil field to fit.")
    for name in params:
        if name not in FITTABLE:
            raise InputError(f"cannot fit '{name}': fittable fields are "
                             f"{', '.join(FITTABLE)}.")
    if len(set(params)) != len(params):
        raise InputError("params lists a field twice.")
    for name in params:
        if name.startswith("lam") and int(name[3:]) >= soil.lam.shape[-1]:
            count = soil.lam.shape[-1]
            raise InputError(f"cannot fit '{name}': the soil's λ(s) has {count} "
                             f"coefficient{'s' if count > 1 else ''} (lam0 to lam{count - 1}).")
    if method not in ("gauss-newton", "lbfgs"):
        raise InputError(f"method must be 'gauss-newton' or 'lbfgs', got {method!r}.")
    if weights not in WEIGHTS:
        raise InputError(f"weights must be one of {', '.join(map(repr, WEIGHTS))}, got "
                         f"{weights!r}.")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise InputError("starts must be a positive integer.")
    batched = [f.name for f in dataclasses.fields(soil)
               if f.name != "lam" and np.ndim(getattr(soil, f.name)) > 0]
    if batched or np.ndim(soil.lam) != 1:
        raise InputError("soil must be one soil (scalar fields, lam a 1-D sequence), not a "
                         "batch: fit each soil on its own.")
    return params


def _check_tolerances(max_steps, gtol, xtol, ftol):
    """`fit`'s stopping rules checked before any work."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}.")
    for name, value in (("gtol", gtol), ("xtol", xtol), ("ftol", ftol)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive number, got {value!r}.")


def _check_curves(curves, n_runs):
    """`fit`'s `curves` as (run indices (M,) int, rolls (M,) [rad]), checked."""
    runs, rolls = (np.asarray(v).reshape(-1) for v in curves)
    if runs.shape != rolls.shape or not runs.size or not np.issubdtype(runs.dtype, np.integer) \
            or np.any((runs < 0) | (runs >= n_runs)) or not np.all(np.abs(rolls) < np.pi / 2):
        raise InputError("curves must be (run indices, rolls [rad]) of one length, each "
                         "index a run of the campaign and each roll within ±90°.")
    return runs, rolls


def _two_passes(problem, campaign, starts, width, seed, weights, descent, progress):
    """The descent from every start with the pooled weights, then (with `weights`
    "components" or "soil-variation" and replicates to estimate the variance model from)
    again from where each start ended with the per-run weights (`_component_weights`).
    Returns (the problem as last weighted, the last `_Descent`, the best start, loss history,
    iterations, the variance components per data set (None: pooled weights))."""
    u0 = _start_points(problem, starts, seed)
    u0 = np.concatenate([u0, np.repeat(u0[:1], width - starts, axis=0)])
    cold = np.full((width, problem.n_conditions, 4), np.nan)
    run = _descend(problem, u0, cold, progress=progress, **descent)
    best = _best_start(run, starts)
    history, iterations, components = list(run.history), run.iterations, None
    reweighted = (_component_weights(problem, campaign, run.soil_jacobian[best],
                                     run.residuals[best], weights)
                  if weights != "pooled" else None)
    if reweighted is not None:
        problem, components = reweighted

        def second_progress(it, total, loss):
            progress(iterations + it, iterations + total, loss)

        run = _descend(problem, run.u, run.unknowns,
                       progress=None if progress is None else second_progress, **descent)
        best = _best_start(run, starts)
        history += run.history
        iterations += run.iterations
    return problem, run, best, history, iterations, components


def _distinct_rovers(rover, n_runs):
    """(the distinct rovers, each run's index into them) from one rover or one per run."""
    if rover is None:
        rover = Rover.el_dorado_2a()
    if isinstance(rover, Rover):
        return [rover], np.zeros(n_runs, int)
    run_rovers = list(rover)
    if len(run_rovers) != n_runs or not all(isinstance(r, Rover) for r in run_rovers):
        raise InputError(f"rover must be a terrajax.Rover or a sequence of one per run "
                         f"({n_runs}), got {len(run_rovers)} items.")
    distinct, index = [], []
    for r in run_rovers:
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(r)]
        for j, d in enumerate(distinct):
            if all(np.array_equal(a, np.asarray(b))
                   for a, b in zip(leaves, jax.tree_util.tree_leaves(d), strict=True)):
                index.append(j)
                break
        else:
            distinct.append(r)
            index.append(len(distinct) - 1)
    return distinct, np.array(index)


def _best_start(run: _Descent, starts):
    """Index of the start (among the first `starts` rows) with the lowest finite loss."""
    value = run.value[:starts]
    return int(np.nanargmin(np.where(np.isfinite(value), value, np.inf)))


def _failure(code, iterations, unc: _Uncertainty):
    """Why a fit is not a result (None if it is one): not converged, or no finite covariance."""
    if code != CONVERGED:
        return f"the fit ended with code '{_CODES[code]}' after {iterations} iterations"
    if not np.all(np.isfinite(unc.covariance)) or not np.all(
            (unc.stderr > 0) & np.isfinite(unc.stderr)):
        return "the covariance is singular or not finite (a parameter the data cannot move)"
    return None


#: Channel names of each data set's fixed scatter, with their SI unit (the report's keys).
_CHANNELS = {"rover": ("slip", "slip_angle_rad"),
             "testbed": ("drawbar_pull_n", "side_force_n", "sinkage_m", "torque_nm")}


def _variance_report(components, problem: _Problem):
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


#: How close (in units of its FITTABLE scale) an estimate must be to a bound of its domain to
#: be reported "at bound".
AT_BOUND = 1e-6


def _verdicts(params, theta, se, interval, corr, scales, profiled, soil, failure=None):
    """'failed' for every parameter of a fit that is not a result (`failure`: why); else
    'at bound' (the estimate on a bound of its domain, e.g. c_a = 0, δ = φ, n → 0: its
    interval is one-sided and its standard error means nothing), 'determined' (the
    interval's half-width below 1.96 × 10 % of the parameter's scale), 'weakly determined'
    (below 1.96 × 50 %) or 'not determined' (wider, or open), with a sentence each. With
    profile intervals the half-width is the profile's (it differs from the Wald one at a
    bound or in a curved valley such as δ–c_a)."""
    if failure is not None:
        return {p: "failed" for p in params}, {p: failure for p in params}
    verdict, reason = _quality_verdicts(params, theta, se, interval, corr, scales, profiled)
    for i, p in enumerate(params):
        lowest, highest = _domain(p, soil)
        tol = AT_BOUND * scales[i]
        side = ("lower" if math.isfinite(lowest) and theta[i] - lowest <= tol else
                "upper" if math.isfinite(highest) and highest - theta[i] <= tol else None)
        if side is not None:
            verdict[p] = "at bound"
            bound = lowest if side == "lower" else highest
            reason[p] = (f"the estimate sits at the {side} bound of its domain ({bound:.6g}); "
                         f"the data push it there, so read its interval as one-sided")
    return verdict, reason


def _quality_verdicts(params, theta, se, interval, corr, scales, profiled):
    """`_verdicts` of a fit that is a result and away from the bounds."""
    verdict, reason = {}, {}
    for i, p in enumerate(params):
        ref = max(abs(theta[i]), scales[i])
        lo, hi = interval[p]
        half = 0.5 * (hi - lo) if profiled else 1.96 * se[i]
        rel = half / 1.96 / ref
        partner = None
        if len(params) > 1:
            others = [j for j in range(len(params)) if j != i]
            j = max(others, key=lambda j: abs(corr[i, j]) if np.isfinite(corr[i, j]) else 0)
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.95:
                partner = (params[j], corr[i, j])
        what = "standard error (the 95 % interval's half-width / 1.96)" if profiled else \
            "standard error"
        if not np.isfinite(rel):
            verdict[p] = "not determined"
            reason[p] = ("the profile of the loss stays below the 95 % threshold on one side: "
                         "the data set no limit to it there")
        elif rel < 0.1:
            verdict[p] = "determined"
            reason[p] = f"{what} {100 * rel:.1f} % of its scale"
        elif rel < 0.5:
            verdict[p] = "weakly determined"
            reason[p] = f"{what} {100 * rel:.0f} % of its scale"
        else:
            verdict[p] = "not determined"
            reason[p] = (f"{what} {rel:.1f}× its scale: the measurements barely change with "
                         "it")
        if partner is not None and verdict[p] != "determined":
            reason[p] += f"; correlated with {partner[0]} (r = {partner[1]:+.2f})"
    return verdict, reason


#: |correlation| above which two fitted parameters are reported as not separable by the data.
INSEPARABLE_CORRELATION = 0.95


def _inseparable(params, unc: _Uncertainty):
    """The pairs of `params` that the data cannot separate: ((a, b, correlation), ...)."""
    corr, pairs = unc.correlation, []
    if np.all(np.isfinite(corr)):
        for i in range(len(params)):
            for j in range(i + 1, len(params)):
                if abs(corr[i, j]) > INSEPARABLE_CORRELATION:
                    pairs.append((params[i], params[j], float(corr[i, j])))
    elif len(params) > 1:  # a singular covariance: the flat direction's two largest parts
        info = np.linalg.pinv(unc.model_covariance)
        _, vectors = np.linalg.eigh(info)
        flat = np.abs(vectors[:, 0])
        i, j = np.argsort(flat)[-2:][::-1]
        if flat[j] >= 0.3 * flat[i]:  # else one parameter alone is unmoved (its verdict says)
            pairs.append((params[i], params[j], math.nan))
    return tuple(pairs)


def _clip_to_domain(name, low, high, soil):
    """The interval, cut to the parameter's admissible range (e.g. c_a ≥ 0, δ ≤ φ)."""
    lowest, highest = _domain(name, soil)
    return (max(low, lowest), min(high, highest))
