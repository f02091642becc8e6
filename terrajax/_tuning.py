"""Controller tuning by gradient descent through batched closed-loop rollouts (§5.4, §6).

The parameters of the combined roll and yaw controller (ψd, Cr, ψε, K_P, K_I, K_D) are tuned
on training dunes to minimise the mean squared final downhill deviation plus the squared
distance short of the goal,

    L(θ) = mean over dunes of (y0 − y_end)² + max(goal_x − x_end, 0)²   [m²],

(without the second term a rover that gets stuck early "deviates" little, and the descent
learns to get stuck),

with gradients through `rollout` (the implicit equilibrium at every step, `lax.scan`,
`vmap` over dunes) and optax's Adam on unconstrained coordinates (Cr, ψε, K_P by log; K_I, K_D
by softplus; ψd free). The dead band is relaxed to a logistic of width `dead_band_width` while
training (the exact dead band has no gradient in ψε); held-out evaluation uses the exact one.
Stopping: `iterations` steps at most, or when the loss has not improved by `rtol` (relative)
over `patience` steps; the best iterate is returned.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._control import combine, roll_controller, yaw_controller
from ._params import Rover
from ._rollout import Pose, rollout
from ._terrain import Terrain

__all__ = ["GAIN_NAMES", "TuningResult", "gains_controller", "tune_gains"]

#: The tuned parameters, in this order: ψd [rad], Cr [m/rad], ψε [rad], K_P [1/s],
#: K_I [1/s²], K_D [-].
GAIN_NAMES = ("psi_d", "c_r", "psi_eps", "k_p", "k_i", "k_d")
_KINDS = ("free", "log", "log", "log", "softplus", "softplus")


def gains_controller(gains, rover: Rover, *, speed=0.05, dead_band_width=None):
    """The combined controller with `gains` (dict of GAIN_NAMES, SI units)."""
    roll = roll_controller(gains["psi_d"], gains["c_r"], gains["psi_eps"], speed=speed,
                           rover=rover, dead_band_width=dead_band_width)
    yaw = yaw_controller(gains["k_p"], gains["k_i"], gains["k_d"], speed, rover=rover)
    return combine(roll, yaw)


def _to_gains(u):
    out = {}
    for i, (name, kind) in enumerate(zip(GAIN_NAMES, _KINDS, strict=True)):
        if kind == "free":
            out[name] = u[i]
        elif kind == "log":
            out[name] = jnp.exp(u[i])
        else:
            out[name] = jax.nn.softplus(u[i])
    return out


def _from_gains(gains):
    u = []
    for name, kind in zip(GAIN_NAMES, _KINDS, strict=True):
        v = float(gains[name])
        if kind == "free":
            u.append(v)
        elif kind == "log":
            u.append(math.log(v))
        else:
            v = max(v, 1e-4)  # softplus⁻¹(0) = −∞: start just above zero
            u.append(math.log(math.expm1(v)))
    return np.array(u)


class TuningResult(eqx.Module):
    """`tune_gains`' result: `gains` (best, dict), `initial` (dict), `loss_history` [m²] per
    iteration, `best_loss` [m²], `iterations`, `stopped` (the reason, a sentence)."""

    gains: dict
    initial: dict
    loss_history: np.ndarray
    best_loss: float
    iterations: int
    stopped: str


def tune_gains(rover: Rover, terrains: Terrain, initial: dict, *, steps: int, dt=1.0,
               goal_x=8.0, start: Pose | None = None, speed=0.05, learning_rate=0.05,
               iterations: int = 20, patience: int = 4, rtol: float = 1e-3,
               dead_band_width=0.5 * math.pi / 180, progress=None) -> TuningResult:
    """Tune the combined controller's gains on a batch of training terrains (module docstring).

    Args:
        rover: the rover; terrains: a batched `Terrain` (e.g. `dunes(seeds)`).
        initial: starting gains (dict of GAIN_NAMES), e.g. Table 5's.
        steps, dt, goal_x, start, speed: the rollouts (as in `rollout`).
        learning_rate: Adam's step in the unconstrained coordinates.
        iterations, patience, rtol: the stopping rule.
        dead_band_width: the logistic relaxation of the dead band while training [rad].
        progress: optional callback(iteration, iterations, loss).
    """
    start = Pose(0.0, 0.0, 0.0) if start is None else start
    if not isinstance(terrains, Terrain) or terrains.height.ndim != 3:
        raise ValueError("terrains must be a batched terrajax.Terrain, e.g. dunes(range(8)).")
    missing = [n for n in GAIN_NAMES if n not in initial]
    if missing:
        raise ValueError(f"initial gains lack {', '.join(missing)}.")

    def loss(u):
        ctrl = gains_controller(_to_gains(u), rover, speed=speed,
                                dead_band_width=dead_band_width)
        def ends(t):
            tr = rollout(rover, t, ctrl, start, steps, dt, goal_x=goal_x)
            return tr.x[-1], tr.y[-1]

        final_x, final_y = jax.vmap(ends)(terrains)
        short = jnp.maximum(goal_x - final_x, 0.0)
        return jnp.mean((start.y - final_y) ** 2 + short**2)

    value_and_grad = eqx.filter_jit(jax.value_and_grad(loss))
    optimiser = optax.adam(learning_rate)
    u = jnp.asarray(_from_gains(initial))
    state = optimiser.init(u)
    history, best_u, best_loss, since_best = [], u, math.inf, 0
    stopped = f"reached {iterations} iterations"
    for it in range(iterations):
        value, grad = value_and_grad(u)
        value = float(value)
        history.append(value)
        if progress is not None:
            progress(it + 1, iterations, value)
        if not np.all(np.isfinite(np.asarray(grad))) or not math.isfinite(value):
            stopped = "a non-finite loss or gradient; kept the best iterate"
            break
        if value < best_loss * (1 - rtol):
            best_u, best_loss, since_best = u, value, 0
        else:
            since_best += 1
            if since_best >= patience:
                stopped = f"no {rtol:.0e} relative improvement in {patience} iterations"
                break
        updates, state = optimiser.update(grad, state, u)
        u = optax.apply_updates(u, updates)
    gains = {k: float(v) for k, v in _to_gains(best_u).items()}
    return TuningResult(gains=gains, initial={k: float(v) for k, v in initial.items()},
                        loss_history=np.array(history), best_loss=best_loss,
                        iterations=len(history), stopped=stopped)
