"""Identification of soil parameters from measured slip (weighted least squares).

Residuals per run i: (s_model − s_i)/σ_s,i and (β_model − β_i)/σ_β,i, the model being the
rover equilibrium at the run's (mass, slope, roll). The weights combine each run's standard
error with the pooled run-to-run scatter of the replicates (σ² = SE² + σ²_rep; the soil of a
sandbox varies between runs more than the motion capture's noise), so intervals are honest
when replicates exist. Bounds are kept by reparameterisation (log for positive fields,
φ·sigmoid for δ, softplus for c and c_a); several starts run batched under `vmap`; gradients
come through the implicit equilibrium; the descent is Levenberg–Marquardt by default (or optax's
L-BFGS, `method="lbfgs"`) with a backtracking line search. Uncertainty: the Gauss–Newton
covariance (JᵀJ)⁻¹ of the whitened residuals or, with enough runs, the cluster-robust
sandwich (a run's slip and slip angle share its soil, so their errors are correlated).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._equilibrium import _init_vector, _solve_many
from ._logs import Campaign
from ._params import Rover, Soil
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["fit", "FitResult", "FITTABLE", "CONVERGED", "MAX_STEPS_REACHED", "MODEL_FAILED"]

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
}

CONVERGED, MAX_STEPS_REACHED, MODEL_FAILED = 0, 1, 2
_CODES = {CONVERGED: "converged", MAX_STEPS_REACHED: "max_steps", MODEL_FAILED: "model_failed"}


class FitResult(eqx.Module):
    """The result of `fit`.

    - `params`: names of the fitted fields, tuple.
    - `estimate`: dict name → value (SI units, radians); `stderr`: dict name → standard error.
    - `covariance`: (p, p) array, `correlation`: (p, p) array.
    - `interval95`: dict name → (low, high), estimate ± 1.96·stderr cut to the admissible
      range of the parameter (c_a ≥ 0, 0 ≤ δ ≤ φ, ...).
    - `soil`: the fitted `Soil`.
    - `loss_history`: loss (½χ²) per iteration of the best start; `loss`: its final value.
    - `chi2_per_dof`: χ² / (2·n_runs − p).
    - `predicted_slip`, `predicted_slip_angle`: model at each run [-, rad], shape (n_runs,).
    - `code`: convergence code (`converged`, `max_steps`, `model_failed`); `iterations`.
    - `information_eigenvalues`: eigenvalues of the scaled information matrix DJᵀJD, with
      D the typical scales of FITTABLE; `verdict`: dict name → 'determined', 'weakly determined'
      or 'not determined'; `reason`: dict name → a sentence.
    - `sigma_replicate`: pooled run-to-run scatter of (slip, slip angle) used in the weights.
    - `covariance_kind`: which estimate `covariance` is: the cluster-robust sandwich (one
      cluster per run) when there are at least 5 runs per parameter, else Gauss–Newton.
    """

    params: tuple = eqx.field(static=True)
    estimate: dict
    stderr: dict
    covariance: np.ndarray
    correlation: np.ndarray
    interval95: dict
    soil: Soil
    loss_history: np.ndarray
    loss: float
    chi2_per_dof: float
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


def _to_natural(kind, u, soil):
    if kind == "positive":
        return jnp.exp(u)
    if kind == "nonnegative":
        return jax.nn.softplus(u)
    if kind == "angle":
        return 0.5 * math.pi * jax.nn.sigmoid(u)
    if kind == "delta":
        return soil.phi * jax.nn.sigmoid(u)
    return u


def _to_unconstrained(kind, value, soil):
    value = float(value)
    if kind == "positive":
        return math.log(value)
    if kind == "nonnegative":
        value = max(value, 1e-6)
        return value + math.log(-math.expm1(-value)) if value < 30 else value
    if kind == "angle":
        p = min(max(value / (0.5 * math.pi), 1e-6), 1 - 1e-6)
        return math.log(p / (1 - p))
    if kind == "delta":
        p = min(max(value / float(soil.phi), 1e-4), 1 - 1e-4)
        return math.log(p / (1 - p))
    return value


def _replicate_sigma(keys, values):
    """Pooled within-condition standard deviation of `values` grouped by `keys`."""
    groups = {}
    for k, v in zip(keys, values, strict=True):
        groups.setdefault(k, []).append(v)
    ss, dof = 0.0, 0
    for vs in groups.values():
        if len(vs) > 1:
            ss += float(np.sum((np.asarray(vs) - np.mean(vs)) ** 2))
            dof += len(vs) - 1
    return math.sqrt(ss / dof) if dof > 0 else 0.0


def _soil_of(u, soil, params, kinds):
    """The soil with `params` set from unconstrained coordinates `u` (shape (p,))."""
    values = tuple(_to_natural(k, u[i], soil) for i, k in enumerate(kinds))
    return eqx.tree_at(lambda s: tuple(getattr(s, p) for p in params), soil, values)


def _residuals(u, soil, rover, data, params, kinds, quadrature, init_x, has_init):
    """Whitened residuals (slip, then slip angle) of every run, shape (2·n_runs,), and each
    condition's solver unknowns (n_conditions, 4) to warm-start the next evaluation from
    (`init_x`, `has_init` (n_conditions,): the previous ones, and whether they are usable)."""
    s = _soil_of(u, soil, params, kinds)
    mass, slope, roll, index, slip, slip_angle, sigma_s, sigma_b = data

    def make(shared, b):
        rv, so = shared
        mi, ai, pi = b
        return eqx.tree_at(lambda r: r.mass, rv, mi), so, ai, pi, 0.0

    eq = _solve_many(make, (rover, s), (mass, slope, roll), init_x, has_init, quadrature, 40,
                     1e-10)
    x = jax.lax.stop_gradient(_init_vector(eq, rover, roll))
    residuals = jnp.concatenate([(eq.slip[index] - slip) / sigma_s,
                                 (eq.slip_angle[index] - slip_angle) / sigma_b])
    return residuals, x


def _objective(u, soil, rover, data, params, kinds, robust, quadrature, init_x, has_init):
    """(loss, gradient, residuals, Jacobian of the residuals, solver unknowns) of one start,
    all from one forward-mode pass: with a handful of parameters this is cheaper than reverse
    mode through the implicit solve, and the Jacobian also gives the covariance (one
    compilation). The equilibria start from `init_x` where `has_init` (a previous evaluation
    nearby: fewer Newton iterations, the same root)."""

    def with_value(v):
        r, x = _residuals(v, soil, rover, data, params, kinds, quadrature, init_x, has_init)
        return r, (r, x)

    jac, (r, x) = jax.jacfwd(with_value, has_aux=True)(u)
    # NaN residuals (a condition without equilibrium at these parameters) make the loss large
    # but finite, so the line search backs off instead of failing.
    finite = jnp.isfinite(r) & jnp.all(jnp.isfinite(jac), axis=1)
    r = jnp.where(finite, r, 1e3)
    jac = jnp.where(finite[:, None], jac, 0.0)
    if robust:
        return jnp.sum(jnp.log1p(r * r)), jac.T @ (2.0 * r / (1.0 + r * r)), r, jac, x
    return 0.5 * jnp.sum(r * r), jac.T @ r, r, jac, x


@eqx.filter_jit
def _evaluate_starts(u, soil, rover, data, params, kinds, robust, quadrature, init_x):
    """`_objective` for every start (rows of `u`), warm-started from `init_x` (starts,
    n_conditions, 4) where finite; compiled once per problem shape, so repeated fits
    (coverage studies, design checks) reuse it."""
    has_init = jnp.all(jnp.isfinite(init_x), axis=-1)
    return jax.vmap(lambda v, x0, has: _objective(v, soil, rover, data, params, kinds, robust,
                                                  quadrature, x0, has))(u, init_x, has_init)


def fit(campaign: Campaign, soil: Soil, params=("k", "delta", "ca"), rover: Rover | None = None,
        *, robust: bool = False, starts: int = 3, method: str = "gauss-newton",
        max_steps: int = 200, gtol: float = 1e-6,
        xtol: float = 1e-9, ftol: float = 1e-10, seed: int = 0, quadrature=DEFAULT_QUADRATURE,
        progress=None) -> FitResult:
    """Fit `params` (fields of `soil`) to the measured slip ratio and slip angle of `campaign`.

    Args:
        campaign: runs from `read_campaign` (or a `Campaign` built by hand).
        soil: the starting soil; fields not in `params` stay fixed at its values.
        params: names of scalar `Soil` fields to fit (see `FITTABLE`).
        rover: the rover (default El-Dorado-II-A); each run's mass replaces `rover.mass`.
        robust: use a Cauchy loss (ρ(r) = log(1 + r²)) instead of squares, against outliers.
        starts: number of starting points, batched with `vmap` (the first is `soil` itself,
            the others perturb it by factors drawn in [1/3, 3] in the natural scale).
        method: "gauss-newton" (Levenberg–Marquardt on the whitened residuals, the Jacobian
            coming through the implicit equilibrium) or "lbfgs" (optax's L-BFGS directions).
            Both use a backtracking line search on the loss.
        max_steps: iterations at most; stops when the gradient's max norm (in the
            unconstrained coordinates) is below `gtol`, the step below `xtol`, or the decrease
            the step's quadratic model predicts below `ftol` times the loss (there the loss's
            own numerical noise, from the equilibrium's tolerance, is as large as the gain).
        progress: optional callback(iteration, max_steps, best_loss).

    Returns:
        A `FitResult`.
    """
    if not isinstance(campaign, Campaign):
        raise ValueError("campaign must be a terrajax Campaign (from read_campaign).")
    if not isinstance(soil, Soil):
        raise ValueError(f"soil must be a terrajax.Soil, got {type(soil).__name__}.")
    params = tuple(params)
    if not params:
        raise ValueError("params must name at least one Soil field to fit.")
    for name in params:
        if name not in FITTABLE:
            raise ValueError(f"cannot fit '{name}': fittable fields are "
                             f"{', '.join(FITTABLE)}.")
    if len(set(params)) != len(params):
        raise ValueError("params lists a field twice.")
    if method not in ("gauss-newton", "lbfgs"):
        raise ValueError(f"method must be 'gauss-newton' or 'lbfgs', got {method!r}.")
    if not isinstance(starts, int) or starts < 1:
        raise ValueError("starts must be a positive integer.")
    rover = Rover.el_dorado_2a() if rover is None else rover
    n_runs = len(campaign.runs)
    if 2 * n_runs <= len(params):
        raise ValueError(f"{n_runs} runs cannot determine {len(params)} parameters.")

    mass, slope, roll = campaign.mass, campaign.slope, campaign.roll
    keys = list(zip(np.round(mass, 6), np.round(slope, 8), np.round(roll, 8), strict=True))
    unique = sorted(set(keys))
    index = np.array([unique.index(k) for k in keys])
    cond = np.array(unique)
    sig_rep = (_replicate_sigma(keys, campaign.slip), _replicate_sigma(keys, campaign.slip_angle))
    sigma_s = np.sqrt(campaign.slip_se**2 + sig_rep[0] ** 2)
    sigma_b = np.sqrt(campaign.slip_angle_se**2 + sig_rep[1] ** 2)
    kinds = tuple(FITTABLE[p][0] for p in params)
    scales = np.array([FITTABLE[p][1] for p in params])
    data = tuple(jnp.asarray(v) for v in (cond[:, 0], cond[:, 1], cond[:, 2], index,
                                          campaign.slip, campaign.slip_angle, sigma_s, sigma_b))

    # starting points
    rng = np.random.default_rng(seed)
    def start_value(p, value):
        # Keep starts away from the bounds, where sigmoid and softplus flatten the gradient.
        kind, scale = FITTABLE[p]
        if kind == "delta":
            return min(max(value, 0.1 * float(soil.phi)), 0.9 * float(soil.phi))
        if kind == "nonnegative":
            return max(value, 0.2 * scale)
        return value

    u0 = np.array([_to_unconstrained(k, start_value(p, float(getattr(soil, p))), soil)
                   for p, k in zip(params, kinds, strict=True)])
    starts_u = [u0]
    for _ in range(starts - 1):
        factors = np.exp(rng.uniform(math.log(1 / 3), math.log(3), len(params)))
        natural = [float(getattr(soil, p)) * f if FITTABLE[p][0] != "delta" else
                   min(float(getattr(soil, p)) * f + 0.05 * f, 0.95 * float(soil.phi))
                   for p, f in zip(params, factors, strict=True)]
        natural = [start_value(p, max(v, 1e-3 * FITTABLE[p][1]))
                   for v, p in zip(natural, params, strict=True)]
        starts_u.append(np.array([_to_unconstrained(k, v, soil) for v, k in zip(
            natural, kinds, strict=True)]))
    u = jnp.asarray(np.stack(starts_u))

    # Directions: Levenberg–Marquardt (Gauss–Newton on the whitened residuals, damped) by
    # default, or optax's L-BFGS; the step length by backtracking on the loss, done here so
    # that one compiled function (loss, gradient and Jacobian of every start) serves the fit.
    optimizer = optax.lbfgs(learning_rate=1.0, linesearch=None)
    def evaluate(v, init_x):
        # A trial point starts its equilibria from those of the point it steps from.
        return _evaluate_starts(v, soil, rover, data, params, kinds, robust, quadrature,
                                jnp.asarray(init_x))

    direction = jax.jit(jax.vmap(lambda g, st, x: optimizer.update(g, st, x)))
    state = jax.vmap(optimizer.init)(u)
    x_now = np.full((len(u), len(cond), 4), np.nan)
    value, grad, r_now, j_now, x_now = (np.array(v) for v in evaluate(u, x_now))
    u = np.array(u)
    damping = np.full(len(u), 1e-3)
    history, code, it = [], MAX_STEPS_REACHED, 0
    active = np.isfinite(value)
    for it in range(1, max_steps + 1):
        if method == "lbfgs":
            updates, new_state = direction(jnp.asarray(grad), state, jnp.asarray(u))
            updates = np.array(updates)
        else:
            new_state = state
            updates = np.zeros_like(u)
            for i in range(len(u)):
                weights = 2.0 / (1.0 + r_now[i] ** 2) if robust else np.ones_like(r_now[i])
                hess = j_now[i].T @ (weights[:, None] * j_now[i])
                scale = np.diag(hess) + 1e-12 * max(np.max(np.diag(hess)), 1e-300)
                try:
                    updates[i] = -np.linalg.solve(hess + damping[i] * np.diag(scale), grad[i])
                except np.linalg.LinAlgError:
                    updates[i] = -grad[i]
        slope_dir = np.sum(updates * grad, axis=1)
        # fall back to steepest descent where the L-BFGS direction is not a descent direction
        bad = ~(slope_dir < 0)
        updates[bad] = -grad[bad] / np.maximum(np.abs(grad[bad]).max(axis=1, keepdims=True), 1.0)
        slope_dir = np.sum(updates * grad, axis=1)
        predicted_gain = -0.5 * slope_dir  # of the quadratic model, at the full step
        # Where the model predicts less gain than the loss's noise, stop without searching.
        settled = active & (predicted_gain < ftol * np.maximum(np.abs(value), 1e-300))
        searching = active & ~settled
        t = np.ones(len(u))
        accepted = np.zeros(len(u), bool)
        cand_value, cand_grad, cand = value.copy(), grad.copy(), u.copy()
        cand_r, cand_j, cand_x = r_now.copy(), j_now.copy(), x_now.copy()
        for _ in range(12 if np.any(searching) else 0):
            trial = u + t[:, None] * updates
            v_t, g_t, r_t, j_t, x_t = (np.array(x) for x in evaluate(jnp.asarray(trial),
                                                                     x_now))
            ok = np.isfinite(v_t) & (v_t <= value + 1e-4 * t * slope_dir) & ~accepted & \
                searching
            cand[ok], cand_value[ok], cand_grad[ok] = trial[ok], v_t[ok], g_t[ok]
            cand_r[ok], cand_j[ok], cand_x[ok] = r_t[ok], j_t[ok], x_t[ok]
            accepted |= ok
            if np.all(accepted | ~searching):
                break
            t = np.where(accepted, t, 0.5 * t)
        # Marquardt's rule: trust the Gauss–Newton model more after a full step, less after a cut.
        damping = np.where(accepted & (t == 1.0), np.maximum(damping / 3.0, 1e-9),
                           np.minimum(damping * 4.0, 1e6))
        step_size = np.max(np.abs(cand - u), axis=1)
        state = jax.tree_util.tree_map(
            lambda new, old, keep=accepted: jnp.where(
                keep.reshape((-1,) + (1,) * (new.ndim - 1)), new, old), new_state, state)
        u, value, grad, r_now, j_now = cand, cand_value, cand_grad, cand_r, cand_j
        x_now = cand_x
        best = int(np.nanargmin(np.where(np.isfinite(value), value, np.inf)))
        history.append(float(value[best]))
        if progress is not None:
            progress(it, max_steps, float(value[best]))
        # A failed line search raises the damping (a shorter, more gradient-like step) and
        # tries again; it ends the start only once the damping is at its ceiling.
        stuck = ~accepted & ((damping >= 1e6) | (method == "lbfgs"))
        converged = (np.max(np.abs(grad), axis=1) < gtol) | (accepted & (step_size < xtol)) | \
            stuck | settled
        active &= ~converged
        if not np.any(active):
            code = CONVERGED
            break
    u = jnp.asarray(u)
    final, res_all, jac_all = value, r_now, j_now  # of the accepted points
    best = int(np.nanargmin(np.where(np.isfinite(final), final, np.inf)))
    u_best = u[best]
    fitted_soil = _soil_of(u_best, soil, params, kinds)
    theta = np.array([float(getattr(fitted_soil, p)) for p in params])
    # Jacobian in the natural parameters: chain rule through the bound transforms.
    dtheta_du = np.array([float(jax.grad(lambda x, k=k: _to_natural(k, x, soil))(u_best[i]))
                          for i, k in enumerate(kinds)])
    res = res_all[best]
    jac = jac_all[best] / dtheta_du[None, :]
    if not np.all(np.isfinite(res)) or np.any(np.abs(res) >= 1e3):
        code = MODEL_FAILED
    predicted = res * np.concatenate([sigma_s, sigma_b]) + np.concatenate(
        [campaign.slip, campaign.slip_angle])
    dof = max(len(res) - len(params), 1)
    chi2 = float(np.sum(res**2))
    info = jac.T @ jac
    bread = np.linalg.pinv(info)
    cov_model = bread * max(1.0, chi2 / dof)
    # Cluster-robust (sandwich) covariance with one cluster per run: a run's slip and slip
    # angle share that run's soil, so their residuals are correlated, which the model-based
    # (JᵀJ)⁻¹ ignores (it came out 1.5× too narrow over repeated synthetic campaigns). The
    # sandwich needs enough runs (clusters); with fewer than 5 per parameter the model-based
    # covariance is used.
    scores = jac[:n_runs] * res[:n_runs, None] + jac[n_runs:] * res[n_runs:, None]
    meat = scores.T @ scores * n_runs / max(n_runs - len(params), 1)
    use_sandwich = n_runs >= 5 * len(params)
    cov = bread @ meat @ bread if use_sandwich else cov_model
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    corr = cov / np.outer(se, se) if np.all(se > 0) else np.full_like(cov, np.nan)
    scaled = np.diag(scales) @ info @ np.diag(scales)
    eigen = np.linalg.eigvalsh(scaled)
    estimate = {p: float(theta[i]) for i, p in enumerate(params)}
    stderr = {p: float(se[i]) for i, p in enumerate(params)}
    verdict, reason = {}, {}
    for i, p in enumerate(params):
        ref = max(abs(estimate[p]), scales[i])
        rel = se[i] / ref
        partner = None
        if len(params) > 1:
            others = [j for j in range(len(params)) if j != i]
            j = max(others, key=lambda j: abs(corr[i, j]))
            if abs(corr[i, j]) > 0.95:
                partner = (params[j], corr[i, j])
        if rel < 0.1:
            verdict[p] = "determined"
            reason[p] = f"standard error {100 * rel:.1f} % of its scale"
        elif rel < 0.5:
            verdict[p] = "weakly determined"
            reason[p] = f"standard error {100 * rel:.0f} % of its scale"
        else:
            verdict[p] = "not determined"
            reason[p] = (f"standard error {rel:.1f}× its scale: the slips of these runs barely "
                         "change with it")
        if partner is not None and verdict[p] != "determined":
            reason[p] += f"; correlated with {partner[0]} (r = {partner[1]:+.2f})"
    return FitResult(
        params=params, estimate=estimate, stderr=stderr, covariance=cov, correlation=corr,
        interval95={p: _clip_to_domain(p, estimate[p] - 1.96 * stderr[p],
                                       estimate[p] + 1.96 * stderr[p], soil) for p in params},
        soil=fitted_soil, loss_history=np.array(history), loss=float(final[best]),
        chi2_per_dof=chi2 / dof, predicted_slip=predicted[:n_runs],
        predicted_slip_angle=predicted[n_runs:], code=_CODES[code],
        iterations=it, information_eigenvalues=eigen, verdict=verdict, reason=reason,
        sigma_replicate=sig_rep, starts=starts,
        covariance_kind="cluster-robust sandwich (per run)" if use_sandwich else
        "Gauss-Newton (J'J)^-1, scaled by chi2/dof when above 1")


def _clip_to_domain(name, low, high, soil):
    """The interval, cut to the parameter's admissible range (e.g. c_a ≥ 0, δ ≤ φ)."""
    kind = FITTABLE[name][0]
    if kind in ("positive", "nonnegative"):
        low = max(low, 0.0)
    elif kind == "delta":
        low, high = max(low, 0.0), min(high, float(soil.phi))
    elif kind == "angle":
        low, high = max(low, 0.0), min(high, 0.5 * math.pi)
    return (low, high)
