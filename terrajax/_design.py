"""Experiment design: the sandbox runs that most shrink the fitted parameters' uncertainty.

D-optimal design on the information matrix of the identification (`fit`): each candidate
condition c (mass, slope, roll within the rig's limits) contributes
I_c = n_runs · J_cᵀ Σ⁻¹ J_c, where J_c = ∂(s, β)/∂θ is the Jacobian of the equilibrium's slip
ratio and slip angle with respect to the fitted parameters θ at the current estimates (through
the implicit equilibrium, `jax.jacfwd`), and Σ = diag(σ_s², σ_β²) the per-run variance the fit
uses (standard error plus replicate scatter). A campaign of N conditions maximises log det ΣI_c:
greedy selection (a condition may be chosen more than once: more replicates), then Fedorov
exchange passes until no single swap improves it. Predicted standard errors are √diag(I⁻¹).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._equilibrium import _solve_scalar
from ._fit import FITTABLE
from ._params import Rover, Soil
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["Design", "design_experiment", "information", "RIG_LIMITS"]

#: Candidate grid within the sandbox rig's limits (assumed; the paper gives Table 2 only):
#: El-Dorado-II-A with 0–20 kg of payload, the sandbox tilted 5–30°, roll 0–20° (Table 2's).
RIG_LIMITS = dict(masses=(23.8, 28.8, 33.8, 38.8, 43.8),
                  slopes_deg=(5.0, 10.0, 15.0, 20.0, 25.0, 30.0),
                  rolls_deg=(0.0, 5.0, 10.0, 15.0, 20.0))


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


@eqx.filter_jit
def _jacobians(rover, soil, params, mass, slope, roll, quadrature):
    def outputs(theta, m, a, p):
        s = eqx.tree_at(lambda s: tuple(getattr(s, n) for n in params), soil, tuple(theta))
        r = eqx.tree_at(lambda rv: rv.mass, rover, m)
        eq = _solve_scalar(r, s, a, p, jnp.zeros(4, a.dtype), jnp.asarray(False), quadrature,
                           40, 1e-10)
        return jnp.stack([eq.slip, eq.slip_angle])

    theta = jnp.stack([getattr(soil, n) for n in params])
    return jax.vmap(jax.jacfwd(outputs), in_axes=(None, 0, 0, 0))(theta, mass, slope, roll)


def information(rover: Rover, soil: Soil, params, conditions, sigma_slip, sigma_slip_angle, *,
                quadrature=DEFAULT_QUADRATURE):
    """Per-run information matrices J_cᵀΣ⁻¹J_c, shape (n, p, p), in the natural units of
    `params`, for `conditions` (n, 3) = (mass [kg], slope [rad], roll [rad]); NaN rows where
    the equilibrium does not converge."""
    conditions = np.asarray(conditions, dtype=float)
    jac = np.asarray(_jacobians(rover, soil, tuple(params), *(jnp.asarray(conditions[:, i])
                                                               for i in range(3)), quadrature))
    weighted = jac / np.array([sigma_slip, sigma_slip_angle])[None, :, None]
    return np.einsum("nij,nik->njk", weighted, weighted)


def _log_det(matrix):
    sign, value = np.linalg.slogdet(matrix)
    return value if sign > 0 else -np.inf


def design_experiment(soil: Soil, params, reference_conditions, sigma_slip, sigma_slip_angle,
                      *, rover: Rover | None = None, n_conditions: int | None = None,
                      runs: int = 3, candidates=None, exchange_passes: int = 5,
                      progress=None) -> Design:
    """Propose `n_conditions` × `runs` sandbox runs (default: as many conditions as the
    reference) maximising the information about `params` at the estimates in `soil`.

    Args:
        soil: the current estimates (e.g. `fit(...).soil`).
        params: the fitted fields, e.g. ("k", "delta", "ca").
        reference_conditions: (n, 3) (mass [kg], slope [rad], roll [rad]) of the campaign to
            beat (e.g. Table 2), each with `runs` runs.
        sigma_slip, sigma_slip_angle: per-run standard deviations [-, rad] of the measured
            slip ratio and slip angle (the fit's weights).
        candidates: (m, 3) candidate conditions; default the grid of `RIG_LIMITS`.
        exchange_passes: Fedorov exchange passes at most after the greedy start.
        progress: optional callback(done, total) over the selection steps.

    Returns: a `Design`; its conditions are the distinct ones chosen, with their run counts.
    """
    params = tuple(params)
    for name in params:
        if name not in FITTABLE:
            raise ValueError(f"cannot design for '{name}': fittable fields are "
                             f"{', '.join(FITTABLE)}.")
    if not (sigma_slip > 0 and sigma_slip_angle > 0):
        raise ValueError("sigma_slip and sigma_slip_angle must be positive.")
    rover = Rover.el_dorado_2a() if rover is None else rover
    reference = np.asarray(reference_conditions, dtype=float).reshape(-1, 3)
    n_conditions = len(reference) if n_conditions is None else int(n_conditions)
    if n_conditions < 1 or runs < 1:
        raise ValueError("n_conditions and runs must be positive.")
    if candidates is None:
        grid = np.meshgrid(RIG_LIMITS["masses"], np.radians(RIG_LIMITS["slopes_deg"]),
                           np.radians(RIG_LIMITS["rolls_deg"]), indexing="ij")
        candidates = np.stack([g.ravel() for g in grid], axis=1)
    candidates = np.asarray(candidates, dtype=float).reshape(-1, 3)
    info_c = runs * information(rover, soil, params, candidates, sigma_slip, sigma_slip_angle)
    usable = np.all(np.isfinite(info_c.reshape(len(candidates), -1)), axis=1)
    info_r = runs * information(rover, soil, params, reference, sigma_slip, sigma_slip_angle)
    scale = np.array([FITTABLE[p][1] for p in params])
    scaling = np.outer(scale, scale)  # information in the scaled parameters θ/scale
    info_c_scaled = info_c * scaling
    ridge = 1e-9 * np.eye(len(params))  # lets the first picks have a finite log det

    chosen = []
    total = ridge.copy()
    steps = n_conditions + exchange_passes
    for step in range(n_conditions):
        scores = [(_log_det(total + info_c_scaled[i]) if usable[i] else -np.inf)
                  for i in range(len(candidates))]
        best = int(np.argmax(scores))
        chosen.append(best)
        total = total + info_c_scaled[best]
        if progress is not None:
            progress(step + 1, steps)
    for sweep in range(exchange_passes):
        improved = False
        for slot in range(n_conditions):
            without = total - info_c_scaled[chosen[slot]]
            scores = [(_log_det(without + info_c_scaled[i]) if usable[i] else -np.inf)
                      for i in range(len(candidates))]
            best = int(np.argmax(scores))
            if scores[best] > _log_det(total) + 1e-10:
                chosen[slot] = best
                total = without + info_c_scaled[best]
                improved = True
        if progress is not None:
            progress(n_conditions + sweep + 1, steps)
        if not improved:
            break
    if progress is not None:
        progress(steps, steps)
    unique, counts = np.unique(np.array(chosen), return_counts=True)
    info_design = info_c[np.array(chosen)].sum(axis=0)
    info_reference = info_r.sum(axis=0)

    def stderr(matrix):
        cov = np.linalg.inv(matrix)
        return {p: float(math.sqrt(cov[i, i])) for i, p in enumerate(params)}

    return Design(params=params, conditions=candidates[unique], runs=counts * runs,
                  stderr_reference=stderr(info_reference), stderr_design=stderr(info_design),
                  log_det_reference=_log_det(info_reference * scaling),
                  log_det_design=_log_det(info_design * scaling))
