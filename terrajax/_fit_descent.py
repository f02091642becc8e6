"""A fit's descent: Levenberg–Marquardt or L-BFGS directions (the solver objects `fit` takes)
with a backtracking line search, run on the host for a batch of starts at once."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import InputError
from ._fit_objective import evaluate_starts
from ._fit_problem import Problem, u_bounds

__all__ = ["Descent", "descend", "LevenbergMarquardt", "LBFGS", "DEFAULT_SOLVER"]


@dataclasses.dataclass(frozen=True)
class _Stopping:
    """The stopping rules every descent shares, checked when the solver is built.

    - `max_steps`: iterations at most.
    - `gtol`: stop where the gradient's max norm (in the unconstrained coordinates) is below it.
    - `xtol`: stop where an accepted step's max norm is below it.
    - `ftol`: stop where the decrease the step's quadratic model predicts is below `ftol` times
      the loss (there the loss's own noise, from the equilibrium's tolerance, is as large as
      the gain).
    """

    max_steps: int = 200
    gtol: float = 1e-6
    xtol: float = 1e-9
    ftol: float = 1e-10

    def __post_init__(self):
        name = type(self).__name__
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or \
                self.max_steps < 1:
            raise InputError(f"{name}: max_steps must be a positive integer, got "
                             f"{self.max_steps!r}.")
        for field in ("gtol", "xtol", "ftol"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not (math.isfinite(value) and value > 0):
                raise InputError(f"{name}: {field} must be a positive number, got {value!r}.")


@dataclasses.dataclass(frozen=True)
class LevenbergMarquardt(_Stopping):
    """Levenberg–Marquardt directions: Gauss–Newton on the whitened residuals, damped by
    Marquardt's rule (the damping falls ×3 after a full step, rises ×4 after a cut; a start
    ends once a line search fails at the ceiling 1e6). `fit`'s default.

    Settings (keywords): `max_steps` = 200, `gtol` = 1e-6, `xtol` = 1e-9, `ftol` = 1e-10 (the
    stopping rules: iterations at most; the gradient's max norm; the accepted step's max norm;
    the quadratic model's predicted decrease relative to the loss). The profile intervals'
    constrained fits use this solver with the fit's `ftol`."""

    def init(self, u: np.ndarray):
        """The damping of every row (B,)."""
        return np.full(len(u), 1e-3)

    def directions(self, state: Any, u: np.ndarray, grad: np.ndarray, residuals: np.ndarray,
                   jacobian: np.ndarray, moving: np.ndarray, robust: bool):
        """(steps (B, p), the state to keep where a step is accepted)."""
        return _marquardt_steps(jacobian, residuals, grad, moving, state, robust), state

    def after_search(self, state: Any, new_state: Any, accepted: np.ndarray, t: np.ndarray):
        """(the next state, which rows cannot go on)."""
        damping = np.where(accepted & (t == 1.0), np.maximum(state / 3.0, 1e-9),
                           np.minimum(state * 4.0, 1e6))
        return damping, ~accepted & (damping >= 1e6)


@dataclasses.dataclass(frozen=True)
class LBFGS(_Stopping):
    """optax's L-BFGS directions (its memory per row, updated where a step is accepted); a
    start ends at its first failed line search. Settings as `LevenbergMarquardt`'s."""

    def init(self, u: np.ndarray):
        """(the compiled batched update, optax's state of every row)."""
        import optax

        optimizer = optax.lbfgs(learning_rate=1.0, linesearch=None)
        update = jax.jit(jax.vmap(lambda g, st, x: optimizer.update(g, st, x)))
        return update, jax.vmap(optimizer.init)(jnp.asarray(u))

    def directions(self, state: Any, u: np.ndarray, grad: np.ndarray, residuals: np.ndarray,
                   jacobian: np.ndarray, moving: np.ndarray, robust: bool):
        update, memory = state
        updates, new_memory = update(jnp.asarray(grad), memory, jnp.asarray(u))
        return np.array(updates) * moving, (update, new_memory)

    def after_search(self, state: Any, new_state: Any, accepted: np.ndarray, t: np.ndarray):
        (update, memory), (_, new_memory) = state, new_state
        kept = jax.tree_util.tree_map(
            lambda new, old: jnp.where(accepted.reshape((-1,) + (1,) * (new.ndim - 1)), new,
                                       old), new_memory, memory)
        return (update, kept), ~accepted


#: `fit`'s descent: Levenberg–Marquardt with the default stopping rules.
DEFAULT_SOLVER = LevenbergMarquardt()


class Descent(NamedTuple):
    """The end of a batch of descents (leading axis: the batch)."""

    u: np.ndarray  # unconstrained coordinates (B, p)
    value: np.ndarray  # loss (B,)
    residuals: np.ndarray  # whitened residuals (B, 2·n_runs)
    jacobian: np.ndarray  # ∂residuals/∂u (B, 2·n_runs, p)
    soil_jacobian: np.ndarray  # ∂residuals/∂(log k, log kφ, bed slip, bed load) (B, rows, 4)
    warm_state: np.ndarray  # the last evaluations' (B, `cold_state`'s layout)
    history: list  # best loss per iteration
    iterations: int
    converged: bool


def descend(problem: Problem, u, init_x, solver=DEFAULT_SOLVER, *, fixed=None,
            progress=None, rows=None, gain_floor=0.0) -> Descent:
    """Minimise the loss from every row of `u` (B, p) at once, the equilibria and test-bed
    sinkages warm-started from `init_x` (B, `cold_state`'s layout; NaN: cold). `fixed` (p,)
    bool marks coordinates held at their starting value (a profile). `rows` (B,) bool: the
    rows to descend (default all); the others (a batch's padding) are never evaluated and end
    where they start, with a NaN loss. `gain_floor`: a loss decrease too small to matter to
    the caller (a profile's), below which a row stops as below `ftol` times its loss.

    The directions are `solver`'s (`LevenbergMarquardt` or `LBFGS`); the step length comes
    from backtracking on the loss, done here so that one compiled function (loss, gradient
    and Jacobian of every row: `evaluate_starts`) serves the fit and its profiles. Stops by
    the solver's rules (`_Stopping`).
    """
    p = problem
    free = np.ones(u.shape[1], bool) if fixed is None else ~np.asarray(fixed)
    bounds = u_bounds(p.kinds)

    def evaluate(v, x0, rows=None):
        out = evaluate_starts(np.asarray(v, float), p.soil, p.rover, p.data, p.bed, p.params,
                              p.kinds, p.robust, p.quadrature, np.asarray(x0, float), rows)
        value, grad, r, jac, soil_jac, x = (np.array(a) for a in out)
        return value, grad * free, r, jac * free, soil_jac, x

    state = solver.init(u)
    now = (np.array(u, dtype=float), *evaluate(u, init_x, rows))
    history, converged_all, it = [], False, 0
    active = np.isfinite(now[1]) & (True if rows is None else np.asarray(rows, bool))
    for it in range(1, solver.max_steps + 1):
        u, value, grad = now[0], now[1], now[2]
        # Coordinates held this iteration: those fixed by the caller, and those at a bound
        # that the gradient pushes against (projected descent; released once it turns).
        at_bound = ((u <= bounds[0]) & (grad > 0)) | ((u >= bounds[1]) & (grad < 0))
        moving = free[None, :] & ~at_bound
        grad = grad * moving
        updates, new_state = solver.directions(state, u, grad, now[3], now[4], moving,
                                               p.robust)
        slope_dir = np.sum(updates * grad, axis=1)
        # fall back to steepest descent where the direction is not a descent direction
        bad = ~(slope_dir < 0)
        updates[bad] = -grad[bad] / np.maximum(np.abs(grad[bad]).max(axis=1, keepdims=True), 1.0)
        slope_dir = np.sum(updates * grad, axis=1)
        predicted_gain = -0.5 * slope_dir  # of the quadratic model, at the full step
        # Where the model predicts less gain than the loss's noise (or than the caller's
        # floor), stop without searching.
        noise = np.maximum(solver.ftol * np.maximum(np.abs(value), 1e-300), gain_floor)
        settled = active & (predicted_gain < noise)
        searching = active & ~settled
        accepted, t, cand, at_noise = _line_search(
            evaluate, (u, value, grad, *now[3:]), updates, slope_dir, searching, bounds, noise)
        state, stuck = solver.after_search(state, new_state, accepted, t)
        step_size = np.max(np.abs(cand[0] - u), axis=1)
        now = cand
        history.append(float(np.nanmin(np.where(np.isfinite(now[1]), now[1], np.inf))))
        if progress is not None:
            progress(it, solver.max_steps, history[-1])
        done = (np.max(np.abs(now[2]), axis=1) < solver.gtol) | \
            (accepted & (step_size < solver.xtol)) | stuck | settled | at_noise
        active &= ~done
        if not np.any(active):
            converged_all = True
            break
    u, value, _, r_now, j_now, sj_now, x_now = now
    return Descent(u=u, value=value, residuals=r_now, jacobian=j_now, soil_jacobian=sj_now,
                   warm_state=x_now, history=history, iterations=it, converged=converged_all)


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


def _line_search(evaluate, now, updates, slope_dir, searching, u_bounds, noise):
    """Backtracking (t = 1, ½, ... at most 12 times, Armijo's condition with 1e-4) of every
    `searching` row from `now` = (u, loss, gradient, residuals, Jacobian, soil Jacobian,
    unknowns), all rows evaluated together. A row stops searching where the next trial's
    first-order gain, t·|slope|, would be below `noise` (B,), the loss's own noise: no
    shorter step can show a decrease. Returns (accepted (B,), t (B,), the rows' new `now`:
    the accepted trial's, else the old, and which rows stopped at the noise (B,))."""
    u, value = now[0], now[1]
    t = np.ones(len(u))
    accepted = np.zeros(len(u), bool)
    at_noise = np.zeros(len(u), bool)
    searching = searching.copy()
    cand = tuple(a.copy() for a in now)
    for _ in range(12 if np.any(searching) else 0):
        trial = np.clip(u + t[:, None] * updates, *u_bounds)
        out = evaluate(trial, now[6], searching & ~accepted)  # the rows still searching
        ok = np.isfinite(out[0]) & (out[0] <= value + 1e-4 * t * slope_dir) & ~accepted & \
            searching
        for c, new in zip(cand, (trial, *out), strict=True):
            c[ok] = new[ok]
        accepted |= ok
        t = np.where(accepted, t, 0.5 * t)
        floor = searching & ~accepted & (-t * slope_dir < noise)
        at_noise |= floor
        searching &= ~floor
        if np.all(accepted | ~searching):
            break
    return accepted, t, cand, at_noise
