"""Experiment design: the sandbox runs that most shrink the fitted parameters' uncertainty.

D-optimal design for the identification (`fit`): among candidate conditions (mass, slope,
roll within the rig's limits), choose N (a condition may be chosen more than once: more
replicates) that maximise log det of the fit's precision, the inverse of the covariance its
estimator will have. With J_c = ∂(s, β)/∂θ the Jacobian of the equilibrium's slip ratio and
slip angle with respect to the fitted parameters θ at the current estimates (the implicit
function theorem at the equilibrium's root, −(∂F/∂x)⁻¹ ∂F/∂θ):

- each run's true covariance at condition c is Σ_c = diag(σ_s², σ_β²) + v²·G_cG_cᵀ: the
  measurement's standard errors plus the run-to-run scatter that a relative variation v of
  the soil's k and kφ propagates there, G_c = ∂(s, β)/∂(log k, log kφ) (a rover sliding far
  downhill scatters more, and a run's s and β scatter together, since they share its soil);
- `fit` weights every run by the diagonal of its condition's Σ_c (its default
  `weights="soil-variation"`), W_c = diag(1/Σ_c,ss, 1/Σ_c,ββ);
- so its covariance is the sandwich A⁻¹BA⁻¹, A = Σ n_c J_cᵀW_cJ_c, B = Σ n_c J_cᵀW_cΣ_cW_cJ_c
  (the cluster-robust covariance `fit` reports estimates the same; with v = 0 this is the
  textbook (ΣJ_cᵀΣ⁻¹J_c)⁻¹). With `pooled_weights=True` W is one diagonal for every
  condition, Σ_c's diagonal averaged over the runs (`fit`'s `weights="pooled"`).

Greedy selection, then Fedorov exchange passes (a run swapped for another candidate, then
all of one condition's runs moved to another) until no move improves the criterion.
With `focus`, the criterion is the log det of that block of the covariance (Ds-optimality:
the other parameters are nuisances).
Predicted standard errors are √diag(A⁻¹BA⁻¹).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._equilibrium import solve_many_sensitivity
from ._errors import InputError
from ._export import exported
from ._fit import fit, fitted_sensitivities
from ._fit_result import FitResult
from ._logs import Campaign, read_campaign
from ._params import FITTABLE, Rover, Soil, field_value
from ._synthetic import simulate_campaigns, true_soil
from ._typing import ArrayLike, Callback
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["Design", "DesignCheck", "design_experiment", "check_design", "information",
           "soil_jacobian", "soil_scatter", "RIG_LIMITS", "candidate_grid", "candidate_conditions",
           "ReferenceCampaign", "reference_campaign", "CampaignPlan", "plan_campaign"]

#: Candidate grid within the sandbox rig's limits (assumed; the paper gives Table 2 only):
#: El-Dorado-II-A with 0–20 kg of payload, the sandbox tilted 5–30°, roll 0–20° (Table 2's).
RIG_LIMITS = dict(masses=(23.8, 28.8, 33.8, 38.8, 43.8),
                  slopes_deg=(5.0, 10.0, 15.0, 20.0, 25.0, 30.0),
                  rolls_deg=(0.0, 5.0, 10.0, 15.0, 20.0))
#: The payloads [kg] of the default candidate masses (on top of the rover's own mass).
PAYLOADS_KG = (0.0, 5.0, 10.0, 15.0, 20.0)
#: Fedorov exchange passes at most after the greedy start (`design_experiment`).
EXCHANGE_PASSES = 5


def candidate_grid(rover: Rover, masses: Sequence[float] | None = None,
                   slopes_deg: Sequence[float] | None = None,
                   rolls_deg: Sequence[float] | None = None) -> dict:
    """The candidate conditions' axes for `rover`: {"masses" [kg], "slopes_deg",
    "rolls_deg"}, each a tuple. Defaults: the rover's mass with `PAYLOADS_KG` on top, the
    sandbox's tilts of `RIG_LIMITS`, and five rolls spanning the rover's roll range
    (El-Dorado-II-A: `RIG_LIMITS`). Given axes must be within the rover's limits: positive
    masses, slopes in [0, 60)°, rolls within [`roll_min`, `roll_max`]."""
    mass = round(float(rover.mass), 6)
    low = round(math.degrees(float(rover.roll_min)), 6)
    high = round(math.degrees(float(rover.roll_max)), 6)
    grid = dict(
        masses=tuple(round(mass + p, 6) for p in PAYLOADS_KG) if masses is None else
        tuple(float(m) for m in masses),
        slopes_deg=RIG_LIMITS["slopes_deg"] if slopes_deg is None else
        tuple(float(a) for a in slopes_deg),
        rolls_deg=tuple(round(float(r), 6) for r in np.linspace(low, high, 5))
        if rolls_deg is None else tuple(float(r) for r in rolls_deg))
    if not grid["masses"] or any(not m > 0 for m in grid["masses"]):
        raise InputError("candidate masses must be positive.")
    if not grid["slopes_deg"] or any(not 0 <= a < 60 for a in grid["slopes_deg"]):
        raise InputError("candidate slopes must lie in [0, 60) degrees.")
    if not grid["rolls_deg"] or any(not low - 1e-6 <= r <= high + 1e-6
                                    for r in grid["rolls_deg"]):
        raise InputError(f"candidate rolls must lie within the rover's roll range [{low:g}, "
                         f"{high:g}] degrees.")
    return grid


def candidate_conditions(grid: dict):
    """(m, 3) conditions (mass [kg], slope [rad], roll [rad]) of a `candidate_grid`."""
    mesh = np.meshgrid(grid["masses"], np.radians(grid["slopes_deg"]),
                       np.radians(grid["rolls_deg"]), indexing="ij")
    return np.stack([g.ravel() for g in mesh], axis=1)


class ReferenceCampaign(NamedTuple):
    """A logged campaign as a design's reference (`reference_campaign`)."""

    conditions: np.ndarray  # (n, 3) its distinct (mass [kg], slope [rad], roll [rad])
    runs: int  # runs per condition (the campaign's runs over its conditions, rounded)
    sigma_slip: float  # a run's σ of the slip [-]
    sigma_slip_angle: float  # a run's σ of the slip angle [rad]
    soil_variation: float | None  # the run-to-run variation v of k and kφ, or None (pooled)


def reference_campaign(campaign: Campaign, result: FitResult) -> ReferenceCampaign:
    """The campaign that `design_experiment` compares its proposal with, and the noise it
    assumes, from the logged `campaign` and its fit `result` (`fit`, with weights
    "soil-variation" or "pooled"): the campaign's distinct conditions and runs per
    condition; each run's σ the RMS of the logs' standard errors, with the soil variation v
    the fit estimated (the replicates' scatter then comes from v), or, where the fit pooled,
    with the replicates' pooled scatter added."""
    keys = sorted({(round(float(m), 6), round(float(a), 8), round(float(p), 8))
                   for m, a, p in zip(campaign.mass, campaign.slope, campaign.roll, strict=True)})
    conditions = np.array(keys)
    runs = max(1, round(len(campaign.runs) / len(conditions)))
    se_s = math.sqrt(float(np.mean(campaign.slip_se**2)))
    se_b = math.sqrt(float(np.mean(campaign.slip_angle_se**2)))
    if result.diagnostics.soil_variation is not None:
        return ReferenceCampaign(conditions, runs, se_s, se_b, result.diagnostics.soil_variation)
    return ReferenceCampaign(conditions, runs,
                             math.sqrt(se_s**2 + result.diagnostics.sigma_replicate[0] ** 2),
                             math.sqrt(se_b**2 + result.diagnostics.sigma_replicate[1] ** 2), None)


class Design(eqx.Module):
    """A proposed campaign and its predicted uncertainty.

    - `params`: fitted parameter names (tuple).
    - `conditions`: (n, 3) array of distinct (mass [kg], slope [rad], roll [rad]).
    - `runs`: (n,) runs at each condition (replicates).
    - `stderr_reference`, `stderr_design`: dict name → predicted standard error (SI, rad) of
      the reference campaign and of the design.
    - `log_det_reference`, `log_det_design`: log det of the information matrices (in the
      parameters scaled by FITTABLE's typical scales).
    """

    params: tuple = eqx.field(static=True)
    conditions: np.ndarray
    runs: np.ndarray
    stderr_reference: dict
    stderr_design: dict
    log_det_reference: float
    log_det_design: float


def _jacobians(rover, soil, params, mass, slope, roll, quadrature):
    """∂(s, β)/∂params (n, 2, p) at each condition (mass [kg], slope, roll [rad], each (n,)),
    by the implicit function theorem at the batch's roots (NaN where a condition has none);
    compiled once per shape and `params`, and kept across processes where the command line
    keeps programs (`exported`)."""
    return exported("design_jacobians", _jacobians_traced,
                    (rover, soil, params, mass, slope, roll, quadrature))[0]


def _jacobians_traced(rover, soil, params, mass, slope, roll, quadrature):
    def make(shared, b):
        base_rover, base_soil = shared
        m, a, p = b
        return eqx.tree_at(lambda rv: rv.mass, base_rover, m), base_soil, a, p, 0.0

    theta = jnp.stack([field_value(soil, n) for n in params])
    n = mass.shape[0]
    # The batch solver's own sensitivities: the model compiled once, where forward mode
    # through a single solve's implicit rule compiled it once per stage and tangent.
    _, dx = solve_many_sensitivity(make, (rover, soil), tuple(params), theta,
                                   (mass, slope, roll), jnp.full((n, 4), jnp.nan, mass.dtype),
                                   jnp.zeros(n, bool), quadrature, 40, 1e-10)
    return (dx[:, 2:4, :],)  # the unknowns' s and β


def _columns(conditions):
    conditions = np.asarray(conditions, dtype=float)
    return tuple(jnp.asarray(conditions[:, i]) for i in range(3))


def soil_jacobian(rover: Rover, soil: Soil, conditions, *, quadrature=DEFAULT_QUADRATURE):
    """G_c = ∂(s, β)/∂(log k, log kφ) at each condition, shape (n, 2, 2): how a run's slip ratio
    and slip angle move with a relative change of the soil's k and kφ. A relative run-to-run
    variation v of both gives the run's (s, β) the covariance v²·G_cG_cᵀ (s and β of one run
    share its soil, so their scatter is correlated)."""
    jac = np.asarray(_jacobians(rover, soil, ("k", "kphi"), *_columns(conditions), quadrature))
    return _per_log_soil(jac, soil)


def _per_log_soil(jac, soil):
    """∂/∂(k, kφ) (n, 2, 2) → ∂/∂(log k, log kφ)."""
    return jac * np.array([float(soil.k), float(soil.kphi)])[None, None, :]


def soil_scatter(rover: Rover, soil: Soil, conditions, *, quadrature=DEFAULT_QUADRATURE):
    """Σ_f (∂y/∂ log f)² over f ∈ {k, kφ} for y = (s, β) at each condition, shape (n, 2):
    the run-to-run variance per unit relative soil variation squared (the diagonal of
    G_cG_cᵀ, `soil_jacobian`)."""
    return np.sum(soil_jacobian(rover, soil, conditions, quadrature=quadrature) ** 2, axis=2)


def _run_covariance(base_variance, soil_jac, soil_variation):
    """Each run's 2 × 2 covariance of (s, β), shape (n, 2, 2): diag(base) + v²·G_cG_cᵀ."""
    cov = np.einsum("nif,njf->nij", soil_jac, soil_jac) * float(soil_variation or 0.0) ** 2
    return cov + np.diag(base_variance)[None]


def information(rover: Rover, soil: Soil, params, conditions, sigma_slip, sigma_slip_angle, *,
                soil_variation=None, quadrature=DEFAULT_QUADRATURE):
    """Per-run information matrices J_cᵀΣ_c⁻¹J_c, shape (n, p, p), in the natural units of
    `params`, for `conditions` (n, 3) = (mass [kg], slope [rad], roll [rad]); NaN rows where
    the equilibrium does not converge. Σ_c = diag(σ_s², σ_β²), plus v²·G_cG_cᵀ with
    `soil_variation` v [-] (the run-to-run scatter, `soil_jacobian`)."""
    jac = np.asarray(_jacobians(rover, soil, tuple(params), *_columns(conditions), quadrature))
    base = np.array([sigma_slip, sigma_slip_angle]) ** 2
    soil_jac = (soil_jacobian(rover, soil, conditions, quadrature=quadrature)
                if soil_variation is not None else np.zeros((len(jac), 2, 2)))
    cov = _run_covariance(base, soil_jac, soil_variation)
    return np.einsum("nji,njk,nkl->nil", jac, np.linalg.inv(cov), jac)


def design_experiment(soil: Soil, params: tuple[str, ...] | list[str],
                      reference_conditions: ArrayLike, sigma_slip: float, sigma_slip_angle: float,
                      *, rover: Rover | None = None, n_conditions: int | None = None, runs: int = 3,
                      candidates: ArrayLike | None = None,
                      exchange_passes: int = EXCHANGE_PASSES,
                      soil_variation: float | None = None, pooled_weights: bool = False,
                      focus: tuple[str, ...] | None = None, progress: Callback = None) -> Design:
    """Propose `n_conditions` × `runs` sandbox runs (default: as many conditions as the
    reference) maximising the information about `params` at the estimates in `soil`.

    Args:
        soil: the current estimates (e.g. `fit(...).soil`).
        params: the fitted fields, e.g. ("k", "delta", "ca").
        reference_conditions: (n, 3) (mass [kg], slope [rad], roll [rad]) of the campaign to
            beat (e.g. Table 2), each with `runs` runs.
        sigma_slip, sigma_slip_angle: per-run standard deviations [-, rad] of the measured
            slip ratio and slip angle (the fit's weights).
        candidates: (m, 3) candidate conditions; default the rover's `candidate_grid`.
        exchange_passes: Fedorov exchange passes at most after the greedy start.
        soil_variation: relative run-to-run variation of k and kφ [-] (None: only the given
            sigmas, the same at every condition).
        pooled_weights: predict for a fit with `weights="pooled"` (one σ for every
            condition) instead of the default per-condition weights.
        focus: the parameters whose joint uncertainty matters (Ds-optimality: log det of
            their block of the covariance); default all of `params` (D-optimality).
        progress: optional callback(done, total) over the selection steps.

    Returns: a `Design`; its conditions are the distinct ones chosen, with their run counts.
    """
    params = tuple(params)
    rover = Rover.el_dorado_2a() if rover is None else rover
    candidates = _candidates_of(candidates, rover)
    with_soil = soil_variation is not None

    def jacobians(conditions):
        return _padded_jacobians(rover, soil, params, conditions, len(candidates), with_soil)

    return _design_experiment(jacobians, params, reference_conditions, sigma_slip,
                              sigma_slip_angle, n_conditions, runs, candidates, exchange_passes,
                              soil_variation, pooled_weights, focus, progress)


def _candidates_of(candidates, rover):
    """The candidate conditions (m, 3): as given, or the rover's `candidate_grid`."""
    if candidates is None:
        return candidate_conditions(candidate_grid(rover))
    return np.asarray(candidates, dtype=float).reshape(-1, 3)


def _design_experiment(jacobians, params, reference_conditions, sigma_slip, sigma_slip_angle,
                       n_conditions, runs, candidates, exchange_passes, soil_variation,
                       pooled_weights, focus, progress) -> Design:
    """`design_experiment` with the sensitivities from `jacobians(conditions (n, 3))` →
    (∂(s, β)/∂params (n, 2, p), ∂(s, β)/∂(log k, log kφ) (n, 2, 2), zeros without soil
    variation)."""
    _check_design(params, focus, sigma_slip, sigma_slip_angle)
    reference = np.asarray(reference_conditions, dtype=float).reshape(-1, 3)
    n_conditions = len(reference) if n_conditions is None else int(n_conditions)
    if n_conditions < 1 or runs < 1:
        raise InputError("n_conditions and runs must be positive.")
    jac_c, soil_jac_c = jacobians(candidates)
    usable = np.all(np.isfinite(jac_c.reshape(len(candidates), -1)), axis=1) & \
        np.all(np.isfinite(soil_jac_c.reshape(len(candidates), -1)), axis=1)
    jac_c = np.where(usable[:, None, None], jac_c, 0.0)
    soil_jac_c = np.where(usable[:, None, None], soil_jac_c, 0.0)
    jac_r, soil_jac_r = jacobians(reference)
    scale = np.array([FITTABLE[p][1] for p in params])
    noise = (np.array([sigma_slip, sigma_slip_angle]) ** 2, soil_variation, pooled_weights)
    focus_index = np.arange(len(params)) if focus is None else \
        np.array([params.index(f) for f in focus])

    covariances = _fit_covariances(jac_c, soil_jac_c, *noise, scale)
    scaled = np.outer(scale, scale)[np.ix_(focus_index, focus_index)]

    def scores(counts):
        """−log det of the focus block of the scaled covariance, one per row of counts."""
        cov = covariances(counts * runs)[:, focus_index][:, :, focus_index] / scaled
        sign, logdet = np.linalg.slogdet(cov)
        return np.where((sign > 0) & (counts.sum(axis=1) > 0), -logdet, -np.inf)

    counts = _greedy_exchange(scores, len(candidates), np.flatnonzero(usable), n_conditions,
                              exchange_passes, progress)
    unique = np.flatnonzero(counts)
    cov_design = covariances(counts * runs)[0]
    cov_reference = _fit_covariances(jac_r, soil_jac_r, *noise, scale)(
        np.ones(len(reference)) * runs)[0]

    def stderr(cov):
        return {p: float(math.sqrt(cov[i, i])) for i, p in enumerate(params)}

    def log_det_precision(cov):
        return float(-np.linalg.slogdet(cov / np.outer(scale, scale))[1])

    return Design(params=params, conditions=candidates[unique],
                  runs=(counts[unique] * runs).astype(int),
                  stderr_reference=stderr(cov_reference), stderr_design=stderr(cov_design),
                  log_det_reference=log_det_precision(cov_reference),
                  log_det_design=log_det_precision(cov_design))


def _check_design(params, focus, sigma_slip, sigma_slip_angle):
    """`design_experiment`'s arguments checked before any work."""
    for name in params:
        if name not in FITTABLE:
            raise InputError(f"cannot design for '{name}': fittable fields are "
                             f"{', '.join(FITTABLE)}.")
    if focus is not None and not set(focus) <= set(params):
        raise InputError(f"focus {tuple(focus)} must be among params {params}.")
    if not (sigma_slip > 0 and sigma_slip_angle > 0):
        raise InputError("sigma_slip and sigma_slip_angle must be positive.")


def _padded_jacobians(rover, soil, params, conditions, size, with_soil):
    """(∂(s, β)/∂params (n, 2, p), ∂(s, β)/∂(log k, log kφ) (n, 2, 2), zeros without
    `with_soil`) at `conditions` (n, 3), padded to `size` conditions (repeating the first), so
    that the reference reuses the candidates' compiled program. Both come from one program,
    differentiating in `params` and k, kφ together (a program compiles for several seconds)."""
    n = len(conditions)
    padded = np.concatenate([conditions, np.repeat(conditions[:1], max(size - n, 0), axis=0)])
    names = tuple(params)
    if with_soil:
        names += tuple(f for f in ("k", "kphi") if f not in names)
    jac = np.asarray(_jacobians(rover, soil, names, *_columns(padded), DEFAULT_QUADRATURE))[:n]
    if not with_soil:
        return jac[..., :len(params)], np.zeros((n, 2, 2))
    soil_jac = _per_log_soil(jac[..., [names.index("k"), names.index("kphi")]], soil)
    return jac[..., :len(params)], soil_jac


def _fit_covariances(jac, soil_jac, base, soil_variation, pooled_weights, scale):
    """The covariance of the fit (natural units) as a function of the runs at each condition:
    `counts` (K, conditions) → (K, p, p), one design per row. Diagonal weights as `fit` uses
    them (one pooled σ per channel with `pooled_weights`), each run's true 2 × 2 covariance
    (`base` σ² plus the soil variation's; the sandwich: `fit`'s is cluster-robust per run, so
    it sees the s–β correlation). The per-condition products are formed once, so a search
    scores all its trial designs in a few matrix products."""
    true = _run_covariance(base, soil_jac, soil_variation)  # (conditions, 2, 2)
    variances = np.einsum("cjj->cj", true)
    m, p = jac.shape[0], jac.shape[2]
    if pooled_weights:  # the weights depend on the design: per-channel pieces
        pieces_a = np.einsum("cip,ciq->icpq", jac, jac).reshape(2, m, p * p)
        pieces_b = np.einsum("cip,cij,cjq->ijcpq", jac, true, jac).reshape(2, 2, m, p * p)
    else:
        weighted = jac / variances[:, :, None]  # W_c J_c
        pieces_a = np.einsum("cip,ciq->cpq", weighted, jac).reshape(m, p * p)
        pieces_b = np.einsum("cip,cij,cjq->cpq", weighted, true, weighted).reshape(m, p * p)
    ridge = 1e-12 * np.diag(1.0 / np.asarray(scale, float) ** 2)

    def covariances(counts):
        counts = np.atleast_2d(np.asarray(counts, float))
        if pooled_weights:
            with np.errstate(invalid="ignore", divide="ignore"):  # no runs: no score
                inv_v = counts.sum(axis=1, keepdims=True) / (counts @ variances)  # (K, 2)
            a = np.einsum("ki,kix->kx", inv_v, np.tensordot(counts, pieces_a, ([1], [1])))
            b = np.einsum("ki,kj,kijx->kx", inv_v, inv_v,
                          np.tensordot(counts, pieces_b, ([1], [2])))
        else:
            a, b = counts @ pieces_a, counts @ pieces_b
        a_inv = np.linalg.inv(a.reshape(-1, p, p) + ridge)
        return a_inv @ b.reshape(-1, p, p) @ a_inv

    return covariances


def _greedy_exchange(scores, n_candidates, candidates_ok, n_conditions, exchange_passes,
                     progress):
    """Counts (n_candidates,) of `n_conditions` choices among `candidates_ok` maximising the
    score (`scores(counts (K, n_candidates))` → (K,), a batch of trial designs at a time):
    greedy additions, then Fedorov exchange passes (each slot swapped for the best
    replacement, then the best move of all of one condition's runs to another candidate)
    until a pass improves nothing. `progress(done, total)` per step."""
    counts = np.zeros(n_candidates)
    steps = n_conditions + exchange_passes

    def score(counts):
        return float(scores(counts[None])[0])

    def with_one_more(counts, targets, runs=1):
        trial = np.repeat(counts[None], len(targets), axis=0)
        trial[np.arange(len(targets)), targets] += runs
        return trial

    def best_addition(counts):
        values = scores(with_one_more(counts, candidates_ok))
        best = int(np.argmax(values))  # the first of equals, as a scan in order keeps it
        return int(candidates_ok[best]), float(values[best])

    chosen = []
    for step in range(n_conditions):
        best, _ = best_addition(counts)
        counts[best] += 1
        chosen.append(best)
        if progress is not None:
            progress(step + 1, steps)

    def best_block_move(counts):
        # All the runs of one chosen condition moved to another candidate at once: a swap
        # of one slot at a time cannot leave a design whose conditions are each worth
        # keeping on their own, while another pair of conditions is better.
        current, move = score(counts) + 1e-10, None
        for source in np.flatnonzero(counts):
            rest = counts.copy()
            rest[source] = 0
            targets = candidates_ok[candidates_ok != source]
            values = scores(with_one_more(rest, targets, counts[source]))
            best = int(np.argmax(values))
            if values[best] > current:
                current, move = float(values[best]), (int(source), int(targets[best]))
        return move

    for sweep in range(exchange_passes):
        improved = False
        for slot in range(n_conditions):
            current = score(counts)
            counts[chosen[slot]] -= 1
            best, value = best_addition(counts)
            if value > current + 1e-10:
                chosen[slot] = best
                improved = True
            counts[chosen[slot]] += 1
        move = best_block_move(counts)
        if move is not None:
            source, target = move
            chosen = [target if c == source else c for c in chosen]
            counts[target] += counts[source]
            counts[source] = 0
            improved = True
        if progress is not None:
            progress(n_conditions + sweep + 1, steps)
        if not improved:
            break
    if progress is not None:
        progress(steps, steps)
    return counts


class DesignCheck(eqx.Module):
    """`check_design`'s simulated campaigns, fitted, and what they say per parameter.

    - `params`: fitted fields (tuple); `campaigns`: campaigns of each kind.
    - `truth`: dict name → the generator's true value (SI, rad).
    - `fits`: dict "reference"/"design" → list of `FitResult`, one per simulated campaign.
    - `reported`: dict kind → dict name → mean standard error the fits reported.
    - `spread`: dict kind → dict name → SD of the estimates over the campaigns (NaN for one).
    - `covered`: dict kind → dict name → campaigns whose 95 % Wald interval covered the truth.
    """

    params: tuple = eqx.field(static=True)
    campaigns: int = eqx.field(static=True)
    truth: dict
    fits: dict
    reported: dict
    spread: dict
    covered: dict


def check_design(design: Design, reference_conditions: ArrayLike, runs: int, *, campaigns: int = 5,
                 seed: int = 7, start_soil: Soil | None = None, rover: Rover | None = None,
                 weights: str = "soil-variation", progress: Callback = None) -> DesignCheck:
    """Check a design by simulation: `campaigns` synthetic campaigns of the reference
    (`reference_conditions` (n, 3) = (mass [kg], slope [rad], roll [rad]), `runs` each) and
    as many of the design, from the generator of `data/sandbox` (`_synthetic`: fresh soil
    variation and noise, seeds `seed`, `seed` + 2, ... for the reference and `seed` + 1, ...
    for the design) with `rover` (default El-Dorado-II-A), each fitted from `start_soil`
    (default Toyoura) for `design.params` as
    `fit` does with `weights`. One campaign's standard error is itself uncertain: hence
    several. `progress(label, iteration, total, loss)` follows each fit."""
    if not isinstance(campaigns, int) or campaigns < 1:
        raise InputError(f"campaigns must be a positive integer, got {campaigns!r}.")
    params = design.params
    start_soil = Soil.toyoura() if start_soil is None else start_soil
    reference = np.asarray(reference_conditions, dtype=float).reshape(-1, 3)
    degrees = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in reference]
    proposed = [(float(m), math.degrees(a), math.degrees(p)) for m, a, p in design.conditions]
    truth_soil = true_soil()
    truth = {p: float(getattr(truth_soil, p)) for p in params}
    fits: dict[str, list] = {"reference": [], "design": []}
    # both campaigns' fits in one compiled program: the one with fewer conditions padded
    slots = max(len(degrees), len(proposed))
    kinds = (("reference", degrees, [int(runs)] * len(degrees), 0),
             ("design", proposed, [int(n) for n in design.runs], 1))
    # every campaign's equilibria in one batch, each from its own seed
    simulated_logs = iter(simulate_campaigns(
        [(seed + 2 * r + offset, conds, counts) for _, conds, counts, offset in kinds
         for r in range(campaigns)], rover=rover))
    for label, _, _, _ in kinds:
        for r in range(campaigns):
            logs, _, _ = next(simulated_logs)
            with tempfile.TemporaryDirectory() as tmp:
                for name, text in logs:
                    (Path(tmp) / name).write_text(text)
                simulated = read_campaign(tmp)
            callback = None if progress is None else (
                lambda it, total, loss, label=label, r=r: progress(
                    f"simulate and fit the {label} ({r + 1}/{campaigns})", it, total, loss))
            fits[label].append(fit(simulated, start_soil, params, rover=rover, starts=2,
                                   profile=False, weights=weights, progress=callback,
                                   condition_slots=slots))
    reported = {k: {p: float(np.mean([f.stderr[p] for f in v])) for p in params}
                for k, v in fits.items()}
    spread = {k: {p: float(np.std([f.estimate[p] for f in v], ddof=1)) if campaigns > 1
                  else math.nan for p in params} for k, v in fits.items()}
    covered = {k: {p: int(sum(abs(f.estimate[p] - truth[p]) <= 1.96 * f.stderr[p] for f in v))
                   for p in params} for k, v in fits.items()}
    return DesignCheck(params=params, campaigns=campaigns, truth=truth, fits=fits,
                       reported=reported, spread=spread, covered=covered)


class CampaignPlan(NamedTuple):
    """`plan_campaign`'s answer: the fit of the logs, the campaign they came from, the proposal
    and its check by simulation (the last three None where the fit is not a result)."""

    current: FitResult  # the fit of the logged campaign: the estimates the design is for
    reference: ReferenceCampaign | None
    design: Design | None
    check: DesignCheck | None


def plan_campaign(campaign: Campaign, start_soil: Soil, params: tuple[str, ...] | list[str], *,
                  rover: Rover | None = None, weights: str = "soil-variation",
                  focus: tuple[str, ...] | None = None, candidates: ArrayLike | None = None,
                  campaigns: int = 5, seed: int = 7, fit_progress: Callback = None,
                  design_progress: Callback = None,
                  check_progress: Callback = None) -> CampaignPlan:
    """Propose the sandbox runs that best pin `params` down after a logged `campaign`
    (what `terrajax design` does): fit the logs (`fit` from `start_soil`, two starts, Wald
    intervals, with `weights`: "soil-variation" models the replicates' scatter per
    condition, "pooled" takes one σ for every condition), take the logged campaign as the
    reference (`reference_campaign`), propose as many runs (`design_experiment` at the fitted
    soil, within `candidates`, D- or, with `focus`, Ds-optimal; its sensitivities come from
    the fit's compiled evaluation, `fitted_sensitivities`), and check both by simulation
    (`check_design`, `campaigns` each from `seed`). The progress callbacks are the fit's,
    the selection's and the check's (None: silent)."""
    params = tuple(params)
    current = fit(campaign, start_soil, params, rover=rover, starts=2, profile=False,
                  weights=weights, progress=fit_progress)
    if current.failure is not None:  # nothing to design around
        return CampaignPlan(current, None, None, None)
    ref = reference_campaign(campaign, current)
    candidates = _candidates_of(candidates, Rover.el_dorado_2a() if rover is None else rover)

    def jacobians(conditions):
        # the logs' fit's own compiled evaluation: no program of the design's own
        jac, soil_jac = fitted_sensitivities(campaign, start_soil, params, rover,
                                             current.estimate, conditions)
        return jac, (soil_jac if ref.soil_variation is not None else np.zeros_like(soil_jac))

    design = _design_experiment(jacobians, params, ref.conditions, ref.sigma_slip,
                                ref.sigma_slip_angle, None, ref.runs, candidates, EXCHANGE_PASSES,
                                ref.soil_variation, ref.soil_variation is None, focus,
                                design_progress)
    check = check_design(design, ref.conditions, ref.runs, campaigns=campaigns, seed=seed,
                         start_soil=start_soil, rover=rover, weights=weights,
                         progress=check_progress)
    return CampaignPlan(current, ref, design, check)
