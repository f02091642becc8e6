"""Controller tuning by gradient descent through batched closed-loop rollouts (§5.4, §6).

The parameters of the combined roll and yaw controller (ψd, Cr, ψε, K_P, K_I, K_D) are tuned
on training dunes to minimise the mean squared final downhill deviation rate, scaled to the
traverse length, plus a traction penalty,

    L(θ) = mean over dunes of ((y_end − y0) · D / max(x_end − x0, d_min))²
           + w · mean over dunes, steps not yet arrived and axles of
                 (max(s − s_lim, 0) / (1 − s_lim))²                                 [m²],

D = goal_x − x0 the traverse length, d_min = 0.1·D, s the axles' slip ratios, s_lim = 0.3 and
w = `traction_weight` (0.2 m²). The first term is, for a rover that arrives, its squared final
deviation; a rover that gets stuck counts with the deviation it was heading for, so the term
neither rewards getting stuck (a rover stopped early "deviates" little) nor jumps by the
square of the missing distance when a training rover gets stuck or frees itself (an earlier
objective, deviation² + distance short², did both: its descent traded deviation for not
getting stuck, and ended worse than Table 5). The second term is the smooth warning of
traction running out: slip climbs towards 1 before a rover stalls, and a stalled rover keeps
its slip for the rest of the rollout, so a rover stuck 40 % short of the goal costs about as
much as 0.2 m of deviation. Neither term sees a rover that loses its equilibrium abruptly,
with little slip before (as levelled rovers near ψh = α can, where the sidewall forces jump
with the sign of β); such stops are reported with the held-out results.

Gradients flow through `rollout` (the implicit equilibrium at every step, `lax.scan`, `vmap`
over dunes); optax's Adam steps in scaled coordinates (ψd in degrees; Cr, ψε, K_P by log; K_I,
K_D scaled and projected onto ≥ 0, so a gain that starts at zero can move).
The dead band is relaxed to a logistic of width `dead_band_width` while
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

from ._control import (
    TABLE5_C_R,
    TABLE5_K_P,
    TABLE5_PSI_EPS,
    combine,
    roll_controller,
    yaw_controller,
)
from ._errors import InputError
from ._params import Rover
from ._rollout import ARRIVED, Pose, rollout
from ._terrain import Terrain
from ._typing import Callback

__all__ = ["GAIN_NAMES", "TABLE5_GAINS", "TuningResult", "gains_controller", "tune_gains"]

#: The tuned parameters, in this order: ψd [rad], Cr [m/rad], ψε [rad], K_P [1/s],
#: K_I [1/s²], K_D [-].
GAIN_NAMES = ("psi_d", "c_r", "psi_eps", "k_p", "k_i", "k_d")
#: Table 5's gains (SI units: c_r [m/rad], ψd and ψε [rad]), `tune_gains`' usual start.
TABLE5_GAINS = dict(psi_d=0.0, c_r=TABLE5_C_R, psi_eps=TABLE5_PSI_EPS, k_p=TABLE5_K_P, k_i=0.0,
                    k_d=0.0)
# Optimisation coordinates: (kind, scale). "linear": u = gain/scale, free; "log": u = log gain;
# "nonnegative": u = gain/scale, projected onto u ≥ 0 after each step (a softplus would start
# an integral or derivative gain of 0 where its slope vanishes, and it would never move).
# The scales make one Adam step of size `learning_rate` comparable across the gains.
_COORDINATES = (("linear", math.radians(1.0)), ("log", 1.0), ("log", 1.0), ("log", 1.0),
                ("nonnegative", 0.02), ("nonnegative", 0.2))


def gains_controller(gains: dict, rover: Rover, *, speed: float = 0.05,
                     dead_band_width: float | None = None):
    """The combined controller with `gains` (dict of GAIN_NAMES, SI units)."""
    roll = roll_controller(gains["psi_d"], gains["c_r"], gains["psi_eps"], speed=speed,
                           rover=rover, dead_band_width=dead_band_width)
    yaw = yaw_controller(gains["k_p"], gains["k_i"], gains["k_d"], speed, rover=rover)
    return combine(roll, yaw)


def _to_gains(u):
    out = {}
    for i, (name, (kind, scale)) in enumerate(zip(GAIN_NAMES, _COORDINATES, strict=True)):
        out[name] = jnp.exp(u[i]) if kind == "log" else scale * u[i]
    return out


def _from_gains(gains):
    u = []
    for name, (kind, scale) in zip(GAIN_NAMES, _COORDINATES, strict=True):
        v = float(gains[name])
        u.append(math.log(v) if kind == "log" else v / scale)
    return np.array(u)


def _project(u):
    nonnegative = np.array([kind == "nonnegative" for kind, _ in _COORDINATES])
    return jnp.where(nonnegative, jnp.maximum(u, 0.0), u)


class TuningResult(eqx.Module):
    """`tune_gains`' result: `gains` (best, dict), `initial` (dict), `loss_history` [m²] per
    iteration, `best_loss` [m²], `iterations`, `stopped` (the reason, a sentence)."""

    gains: dict
    initial: dict
    loss_history: np.ndarray
    best_loss: float
    iterations: int
    stopped: str


def _tuning_loss(u, rover, terrains, start, *, steps, dt, goal_x, speed, dead_band_width,
                 traction_weight, slip_limit):
    """The training loss (module docstring) of the gains at scaled coordinates `u` (6,)."""
    ctrl = gains_controller(_to_gains(u), rover, speed=speed, dead_band_width=dead_band_width)

    def ends(t):
        tr = rollout(rover, t, ctrl, start, steps, dt, goal_x=goal_x)
        excess = jnp.maximum(tr.slip - slip_limit, 0.0) / (1.0 - slip_limit)
        not_arrived = (tr.status != ARRIVED)[:, None]
        return tr.x[-1], tr.y[-1], jnp.mean(jnp.where(not_arrived, excess**2, 0.0))

    final_x, final_y, slip_penalty = jax.vmap(ends)(terrains)
    length = goal_x - start.x
    travelled = jnp.maximum(final_x - start.x, 0.1 * length)
    deviation = ((final_y - start.y) * length / travelled) ** 2
    return jnp.mean(deviation + traction_weight * slip_penalty)


# The terrains, the rover's arrays and the gains are arguments, not constants of the program:
# other dunes of the same grid and batch size reuse the compiled program (in this process,
# and from the compilation cache in the next).
_loss_and_gradient = eqx.filter_jit(jax.value_and_grad(_tuning_loss))


def tune_gains(rover: Rover, terrains: Terrain, initial: dict, *, steps: int, dt: float = 1.0,
               goal_x: float = 8.0, start: Pose | None = None, speed: float = 0.05,
               learning_rate: float = 0.05, iterations: int = 20, patience: int = 4,
               rtol: float = 1e-3, dead_band_width: float | None = 0.5 * math.pi / 180,
               traction_weight: float = 0.2, slip_limit: float = 0.3,
               progress: Callback = None) -> TuningResult:
    """Tune the combined controller's gains on a batch of training terrains (module docstring).

    Args:
        rover: the rover; terrains: a batched `Terrain` (e.g. `dunes(seeds)`).
        initial: starting gains (dict of GAIN_NAMES), e.g. Table 5's.
        steps, dt, goal_x, start, speed: the rollouts (as in `rollout`).
        learning_rate: Adam's step in the scaled coordinates (0.05: about 0.05° of ψd, 5 % of
            Cr, ψε and K_P, 0.001 of K_I and 0.01 of K_D per step at most).
        iterations, patience, rtol: the stopping rule.
        dead_band_width: the logistic relaxation of the dead band while training [rad].
        traction_weight, slip_limit: w [m²] and s_lim [-] of the traction penalty.
        progress: optional callback(iteration, iterations, loss).

    The loss and its gradient compile once per rover, batch size and settings: tuning again
    on other terrains of the same shape reuses the program.
    """
    start = Pose(0.0, 0.0, 0.0) if start is None else start
    if not isinstance(terrains, Terrain) or terrains.height.ndim != 3:
        raise InputError("terrains must be a batched terrajax.Terrain, e.g. dunes(range(8)).")
    missing = [n for n in GAIN_NAMES if n not in initial]
    if missing:
        raise InputError(f"initial gains lack {', '.join(missing)}.")

    settings = dict(steps=steps, dt=dt, goal_x=goal_x, speed=speed,
                    dead_band_width=dead_band_width, traction_weight=traction_weight,
                    slip_limit=slip_limit)
    import optax  # here, not at import: the commands that do not tune skip its 0.1 s

    optimiser = optax.adam(learning_rate)
    u = jnp.asarray(_from_gains(initial))
    state = optimiser.init(u)
    history, best_u, best_loss, since_best = [], u, math.inf, 0
    stopped = f"reached {iterations} iterations"
    for it in range(iterations):
        value, grad = _loss_and_gradient(u, rover, terrains, start, **settings)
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
        u = _project(optax.apply_updates(u, updates))
    gains = {k: float(v) for k, v in _to_gains(best_u).items()}
    return TuningResult(gains=gains, initial={k: float(v) for k, v in initial.items()},
                        loss_history=np.array(history), best_loss=best_loss,
                        iterations=len(history), stopped=stopped)
