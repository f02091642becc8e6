"""Static equilibrium of the rover on a side slope (Eq. 3–8, Fig. 14), differentiated implicitly.

Unknowns: the central sinkages of the uphill and downhill wheels, the slip ratio s and the slip
angle β (front and rear wheels carry equal loads; every wheel has contact angle γ = ψh). The
equations (Eq. 8), scaled by the weight W so that the residual is dimensionless:

    Fz(h_up) = Wu·cosα',   Fz(h_down) = Wd·cosα',   2(Fx_up + Fx_down) = 0,
    2(Fy_up + Fy_down) = W·sinα',   α' = α − ψh.

The forward solve is a damped Newton iteration in (log h_up, log h_down, s, β) with a
backtracking line search and bounds (sinkage positive, s < 1); `jax.lax.custom_root` gives the
gradients by the implicit function theorem, so nothing is differentiated through the iterations.

Interface for the library's other modules (not re-exported by the package): `solve_one` (one
condition), `solve_many` (a batch), `solve_many_primal` (the same without
gradients, for sweeps), `solve_many_sensitivity` (a batch and the unknowns' derivatives in a
parameter vector, for the fit's Jacobian), `unknowns_of` (an `Equilibrium` back to the
solver's unknowns, for warm starts), and the pieces a coupled solve is built of
(`start_point`, `stage_schedule`, `first_stage`, `project_unknowns`, `evaluate`,
`residual_and_jacobian`, `finish`; `_axles.py` uses them). Everything with an underscore is
this module's own.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import InputError
from ._newton import implicit_root, newton_batch, root_solve, with_tangents_of
from ._params import Rover, Soil, as_float_array, concrete_or_none, with_fields
from ._quadrature import SLIP_SPEED_CONTINUATION, Quadrature
from ._results import EQUILIBRIUM_RESULTS
from ._typing import ArrayLike
from ._wheel import DEFAULT_QUADRATURE, contact_jacobian, contact_scalar

__all__ = ["Equilibrium", "solve_equilibrium", "RESULT_CODES", "residual"]

#: Result codes of `solve_equilibrium` (`Equilibrium.code`; their meanings:
#: `EQUILIBRIUM_RESULTS`).
CONVERGED, NO_EQUILIBRIUM, TIPPED, MAX_STEPS, NONFINITE, WALL_INVALID, OUT_OF_DOMAIN = (
    EQUILIBRIUM_RESULTS.code(name) for name in (
        "converged", "no_equilibrium", "tipped", "max_steps", "nonfinite", "wall_invalid",
        "out_of_domain"))
RESULT_CODES = EQUILIBRIUM_RESULTS.names

_SLIP_MAX = 0.999
_SLIP_MIN = -0.5
_BETA_MAX = 1.2  # rad
_LOG_H_MIN = np.log(1e-5)


class Equilibrium(eqx.Module):
    """The solution of the rover's static equilibrium; leading shape S of the conditions.

    Physical outputs are NaN where `converged` is False (the code says why).

    - `slip`: slip ratio s [-], shape S.
    - `slip_angle`: slip angle β [rad], shape S (β < 0: sliding downhill).
    - `sinkage_uphill`, `sinkage_downhill`: central sinkages h'c [m], shape S (negative when a
      tilted wheel's centre line is out of the soil and only its deeper edge touches).
    - `forces_uphill`, `forces_downhill`: (Fx, Fy, Fz) of one wheel of each side [N], S + (3,).
    - `load_uphill`, `load_downhill`: Wu, Wd per wheel [N] (Eq. 3–4), shape S.
    - `residual`: the residual of Eq. 8 divided by the weight W [-], shape S + (4,).
    - `iterations`: Newton iterations taken, shape S (int).
    - `code`: result code, shape S (int): see `RESULT_CODES`.
    - `converged`: True for codes `converged` and `wall_invalid`, shape S (bool).
    - `wall_valid`: False where a passive sidewall wedge left its domain, shape S (bool).
    """

    slip: jax.Array
    slip_angle: jax.Array
    sinkage_uphill: jax.Array
    sinkage_downhill: jax.Array
    forces_uphill: jax.Array
    forces_downhill: jax.Array
    load_uphill: jax.Array
    load_downhill: jax.Array
    residual: jax.Array
    iterations: jax.Array
    code: jax.Array
    converged: jax.Array
    wall_valid: jax.Array

    def code_names(self):
        """The result codes as strings (NumPy array of the same shape)."""
        return EQUILIBRIUM_RESULTS.names_of(self.code)


def _unpack(x, half_tilt):
    """Central sinkages from x = (log deepest sinkage up, down, s, β); `half_tilt` = b/2·|tanγ|.

    The unknowns are the deepest sinkages across the width (always > 0 in contact): with a
    tilted wheel the central sinkage can be negative (the centre out of the soil)."""
    return jnp.exp(x[0]) - half_tilt, jnp.exp(x[1]) - half_tilt, x[2], x[3]


def evaluate(rover, soil, slope, roll, x, quadrature, grade=0.0):
    """Residual of Eq. 8 / W and the contact forces of the uphill and downhill wheels.

    x = (log deepest sinkage up [log m], down [log m], s [-], β [rad]). The two wheels go
    through one vmapped model (half the compiled code of two calls).

    `grade` [rad] is the inclination along the direction of travel (positive climbing), which
    the paper's pure cross-slope traverse does not have: the weight's component W·sin(grade)
    must then be carried by the drawbar pull, and the rest, W·cos(grade), acts as the weight
    of Eq. 3–8 with cross slope `slope`. With the default 0.0 this is exactly Eq. 8."""
    h_up, h_down, slip, slip_angle = _unpack(x, _half_tilt(rover, roll))
    pair = _contact_pair(soil, rover.wheel, jnp.stack([h_up, h_down]), slip, slip_angle, roll,
                         slope, quadrature)
    return _assemble(rover, soil, slope, roll, pair.total, grade), pair


def _assemble(rover, soil, slope, roll, forces, grade):
    """Eq. 8 / W from the (Fx, Fy, Fz) of the uphill and downhill wheel, `forces` (2, 3)."""
    fx, fy, fz = forces[:, 0], forces[:, 1], forces[:, 2]
    weight = rover.mass * soil.gravity
    w_up, w_down = rover.wheel_loads(slope, soil.gravity)
    eff = slope - roll
    if isinstance(grade, float) and grade == 0.0:
        along, across = 0.0, 1.0  # the paper's case, without extra operations
    else:
        along, across = jnp.sin(grade), jnp.cos(grade)
    return jnp.stack([
        (fz[0] - across * w_up * jnp.cos(eff)) / weight,
        (fz[1] - across * w_down * jnp.cos(eff)) / weight,
        (2.0 * (fx[0] + fx[1]) - along * weight) / weight,
        (2.0 * (fy[0] + fy[1]) - across * weight * jnp.sin(eff)) / weight,
    ])


#: How each residual of Eq. 8 (rows) sums the wheels' forces (wheel, component): the
#: vertical balance of each wheel, the drawbar pull and the side force of both (× 2 wheels).
_FORCE_SUMS = np.zeros((4, 2, 3))
_FORCE_SUMS[0, 0, 2] = _FORCE_SUMS[1, 1, 2] = 1.0
_FORCE_SUMS[2, :, 0] = _FORCE_SUMS[3, :, 1] = 2.0


@functools.partial(jax.jit, static_argnames="fields")
def _pair_sensitivity(soil, wheel, fields, theta, sinkages, slip, slip_angle, roll, slope,
                      quadrature):
    """Forces (2, 3) [N] of both wheels, their derivatives (2, 3, 3 + P) with respect to each
    wheel's own (sinkage, s, β) and then the soil's `fields` (P names) at values `theta`, and
    wall_valid (2,): 3 + P tangents per wheel, where `jacfwd` of the residual would push
    4 + P (each wheel's forces do not depend on the other wheel's sinkage), and fewer in
    each part of the contact (`contact_jacobian`). Jitted: every use shares one traced
    model."""
    wrt = ("sinkage", "slip", "slip_angle", *fields)
    at = with_fields(soil, fields, theta)

    def one(h):
        contact, d = contact_jacobian(at, wheel, (h, slip, slip_angle, roll, slope), quadrature,
                                      wrt)
        return d[:3], (contact.total, contact.wall_valid)

    derivatives, (forces, wall_valid) = jax.vmap(one)(sinkages)
    return forces, derivatives, wall_valid


def _pair_jacobian(soil, wheel, sinkages, slip, slip_angle, roll, slope, quadrature):
    """`_pair_sensitivity` without soil fields: forces (2, 3) [N] of both wheels, their
    derivatives (2, 3, 3) in each wheel's own (sinkage, s, β), wall_valid (2,)."""
    return _pair_sensitivity(soil, wheel, (), jnp.zeros((0,), sinkages.dtype), sinkages, slip,
                             slip_angle, roll, slope, quadrature)


def residual_and_jacobian(rover, soil, slope, roll, x, quadrature, grade=0.0):
    """(∂residual/∂x (4, 4), residual (4,), (forces (2, 3) [N], wall_valid (2,))) of Eq. 8 / W
    at x, as `jax.jacfwd` of `residual` would give the first two, from `_pair_jacobian` and
    the chain rule; the third is what `finish` needs of the wheels there."""
    h_up, h_down, slip, slip_angle = _unpack(x, _half_tilt(rover, roll))
    forces, d, wall_valid = _pair_jacobian(soil, rover.wheel, jnp.stack([h_up, h_down]), slip,
                                           slip_angle, roll, slope, quadrature)
    res = _assemble(rover, soil, slope, roll, forces, grade)
    weight = rover.mass * soil.gravity
    jac = jnp.einsum("kwc,wcj->kj", jnp.asarray(_FORCE_SUMS, res.dtype),
                     _forces_in_unknowns(d, x)) / weight
    return jac, res, (forces, wall_valid)


def _forces_in_unknowns(d, x):
    """dF[wheel, component]/d(x0, x1, s, β) (2, 3, 4) from each wheel's derivatives in its
    own (sinkage, s, β), `d` (2, 3, 3): h = exp(x) − b/2·|tanγ|, and a wheel's forces do not
    depend on the other wheel's sinkage."""
    dh_dx = jnp.exp(x[:2])
    zero = jnp.zeros_like(d[0, :, 0])
    return jnp.stack([
        jnp.stack([d[0, :, 0] * dh_dx[0], zero, d[0, :, 1], d[0, :, 2]], axis=-1),
        jnp.stack([zero, d[1, :, 0] * dh_dx[1], d[1, :, 1], d[1, :, 2]], axis=-1)])


def _residual_and_sensitivity(rover, soil, slope, roll, x, fields, theta, quadrature,
                              grade=0.0):
    """(∂residual/∂x (4, 4), residual (4,), (∂residual/∂θ (4, P), (forces (2, 3) [N],
    wall_valid (2,)))) of Eq. 8 / W at x, with the soil's `fields` set to `theta` (P,), as
    `jax.jacfwd` in (x, θ) would give them. Each wheel's model carries 3 + P tangents
    (`_pair_sensitivity`), where `jax.jacfwd` of the residual would push 4 + P (a wheel's
    forces do not depend on the other wheel's sinkage); the rest is the chain rule through
    `_assemble`, on scalars."""
    def assembled(t, forces):
        return _assemble(rover, with_fields(soil, fields, t), slope, roll, forces, grade)

    h_up, h_down, slip, slip_angle = _unpack(x, _half_tilt(rover, roll))
    forces, d, wall_valid = _pair_sensitivity(
        with_fields(soil, fields, theta), rover.wheel, fields, theta,
        jnp.stack([h_up, h_down]), slip, slip_angle, roll, slope, quadrature)
    res = assembled(theta, forces)
    by_forces = jax.jacfwd(assembled, argnums=1)(theta, forces)  # (4, 2, 3)
    jac = jnp.einsum("kwc,wcj->kj", by_forces, _forces_in_unknowns(d[..., :3], x))
    # θ moves the residual through the forces and, where it is the gravity, the weights
    jac_theta = jax.jacfwd(assembled)(theta, forces) + jnp.einsum(
        "kwc,wcj->kj", by_forces, d[..., 3:])
    return jac, res, (jac_theta, (forces, wall_valid))


@jax.jit
def _contact_pair(soil, wheel, sinkages, slip, slip_angle, roll, slope, quadrature):
    """Both wheels of a side (sinkages (2,)) through one vmapped model. Jitted: every use
    (the Newton step's Jacobian, the line search, the final forces) then shares one traced
    model instead of tracing it anew (tracing took 4 s of the CLI sweep's cold start)."""
    return jax.vmap(lambda h: contact_scalar(soil, wheel, h, slip, slip_angle, roll, slope,
                                             quadrature))(sinkages)


def _half_tilt(rover, roll):
    return 0.5 * rover.wheel.width * jnp.abs(jnp.tan(roll))


def residual(rover: Rover, soil: Soil, slope, roll, x, quadrature=DEFAULT_QUADRATURE,
             grade=0.0):
    """The residual of Eq. 8 divided by the weight W [-], shape (4,), for one condition at
    unknowns x = (log of the deepest sinkage across the width of the uphill and downhill wheels
    [log m], s [-], β [rad]); `grade` [rad] is an optional inclination along the travel."""
    return evaluate(rover, soil, slope, roll, x, quadrature, grade)[0]


_LOG_H_MAX = float(np.log(0.09))


def project_unknowns(x):
    return jnp.stack([jnp.clip(x[0], _LOG_H_MIN, _LOG_H_MAX),
                      jnp.clip(x[1], _LOG_H_MIN, _LOG_H_MAX),
                      jnp.clip(x[2], _SLIP_MIN, _SLIP_MAX),
                      jnp.clip(x[3], -_BETA_MAX, _BETA_MAX)])


def _initial_guess(rover, soil, slope, roll):
    """A physically motivated start: sinkage growing with the wheel load (about 20 mm for a
    quarter of 23.8 kg on Toyoura sand), s = 0.1, β following the lateral load."""
    eff = slope - roll
    w_up, w_down = rover.wheel_loads(slope, soil.gravity)
    reference = 58.0 * rover.wheel.radius / 0.1  # N

    def log_h(load):
        ratio = jnp.clip(load * jnp.cos(eff) / reference, 0.05, 20.0)
        central = 0.02 * rover.wheel.radius / 0.1 * ratio**0.6
        return jnp.log(central + 0.5 * _half_tilt(rover, roll))

    return jnp.stack([log_h(w_up), log_h(w_down), 0.1 + 0.0 * eff, -0.5 * eff])


_STEP_LIMITS = (1.0, 1.0, 0.3, 0.3)  # log sinkage, log sinkage, s, β


def stage_schedule(quadrature):
    """The continuation stages of the shear direction's regularisation ε: the smoother ones
    of `SLIP_SPEED_CONTINUATION` (never below the rule's own ε), then the rule's ε."""
    eps = jnp.asarray(quadrature.slip_speed_eps)
    return jnp.concatenate([jnp.maximum(jnp.asarray(SLIP_SPEED_CONTINUATION, eps.dtype), eps),
                            eps[None]])


#: A rover rolled this far from levelled (|α − ψh| [rad]) starts at the rule's own ε: the
#: smoother stages are for the levelled rover, whose equilibrium at small ε is stiff. Within
#: 5° of levelled a direct start can reach another root on a weak soil (benchmarks/README.md,
#: "Chunked passes, direct starts and the design's programs"), hence twice that.
DIRECT_START = math.radians(10.0)


#: A batch's intermediate stage hands over at ‖F‖ < 1e-3 of W (a single solve's at 1e-4,
#: `_newton.STAGE_TOL`): the stage's root only has to lie in the next one's basin, and a
#: batch's passes are its cost. The robustness grids (and grids 0.25° apart in roll, both
#: rovers) keep their result codes and roots at 1e-3; at 1e-2 a few near-levelled conditions
#: change branch (benchmarks/README.md, "The sweep's code generator and stage hand-over").
BATCH_STAGE_TOL = 1e-3


def first_stage(warm, slope=None, roll=None):
    """A warm start (near a root of the rule's own ε), or one at `slope` and `roll` [rad]
    more than `DIRECT_START` from levelled, skips the smoother stages."""
    direct = warm if slope is None else warm | (jnp.abs(slope - roll) > DIRECT_START)
    return jnp.where(direct, len(SLIP_SPEED_CONTINUATION), 0)


def finish(rover, soil, slope, roll, x, iterations, quadrature, max_steps, tol, grade=0.0,
           res=None, evaluated=None):
    """The `Equilibrium` at the solver's final x = (log h_up, log h_down, s, β): forces,
    result code, outputs masked to NaN where it did not converge. `res` [-] (4,) replaces
    the residual of Eq. 8 in the convergence test (a coupled solve's own equations).
    `evaluated`: (residual, (forces, wall_valid), current) as the solver's last evaluation
    left them at x (`residual_and_jacobian`), so that the model is not evaluated again;
    where `current` is False they are stale and the result does not count as converged."""
    w_up, w_down = rover.wheel_loads(slope, soil.gravity)
    tipped = w_up <= 0
    current = True
    if evaluated is None:
        own_res, pair = evaluate(rover, soil, slope, roll, x, quadrature, grade)
        totals, wall = pair.total, pair.wall_valid
    else:
        own_res, (totals, wall), current = evaluated
    res = own_res if res is None else res
    h_up, h_down, slip, slip_angle = _unpack(x, _half_tilt(rover, roll))
    finite = jnp.all(jnp.isfinite(res)) & jnp.all(jnp.isfinite(x))
    ok = finite & (jnp.max(jnp.abs(res)) < tol) & current
    radius = rover.wheel.radius
    # Iterates pinned at a bound mean no root inside: s → 1, the wheels sink to the limit, or
    # the slip angle runs away (the lateral shear cannot carry the downhill load).
    at_limit = (slip >= _SLIP_MAX - 1e-9) | (jnp.maximum(x[0], x[1]) >= _LOG_H_MAX - 1e-9) | \
        (jnp.maximum(h_up, h_down) >= 0.8 * radius) | (jnp.abs(slip_angle) >= _BETA_MAX - 1e-6)
    wall_valid = jnp.all(wall)
    code = jnp.where(
        tipped, TIPPED,
        jnp.where(~finite, NONFINITE,
                  jnp.where(ok & ~at_limit, jnp.where(wall_valid, CONVERGED, WALL_INVALID),
                            jnp.where(at_limit | (iterations < max_steps), NO_EQUILIBRIUM,
                                      MAX_STEPS))))
    # a soil traced under jit skips construction's checks: outside the domain, no result
    code = jnp.where(jnp.all(soil.in_domain()), code, OUT_OF_DOMAIN)
    converged = (code == CONVERGED) | (code == WALL_INVALID)

    def mask(v):
        return jnp.where(converged, v, jnp.nan)

    return Equilibrium(
        slip=mask(slip), slip_angle=mask(slip_angle), sinkage_uphill=mask(h_up),
        sinkage_downhill=mask(h_down), forces_uphill=mask(totals[0]),
        forces_downhill=mask(totals[1]), load_uphill=w_up, load_downhill=w_down,
        residual=jnp.where(finite, res, jnp.nan), iterations=iterations, code=code,
        converged=converged, wall_valid=wall_valid)


def start_point(rover, soil, slope, roll, init_x, has_init):
    return jax.lax.stop_gradient(
        jnp.where(has_init & jnp.all(jnp.isfinite(init_x)), init_x,
                  _initial_guess(rover, soil, slope, roll)))


def solve_one(rover, soil, slope, roll, init_x, has_init, quadrature, max_steps, tol,
              grade=0.0, active=True):
    """The `Equilibrium` of one condition from `init_x` (4,) where `has_init` (else the
    physical guess), the continuation stages of the rule's ε, implicit gradients; the forces
    and residual from the solver's last evaluation, as in `solve_many`."""
    def fn(x, eps):
        return residual(rover, soil, slope, roll, x, quadrature.with_slip_speed_eps(eps), grade)

    def jacobian(x, eps):
        return residual_and_jacobian(rover, soil, slope, roll, x,
                                     quadrature.with_slip_speed_eps(eps), grade)

    fixed_grade = isinstance(grade, float)  # Eq. 8 as written (`_assemble`), else an argument

    def model(rover, soil, slope, roll, x, g):
        res, pair = evaluate(rover, soil, slope, roll, x, quadrature, grade if fixed_grade else g)
        return res, pair.total

    guess = start_point(rover, soil, slope, roll, init_x, has_init)
    warm = has_init & jnp.all(jnp.isfinite(init_x))
    x, iterations, (f, (totals, wall), current) = root_solve(
        fn, guess, stage_schedule(quadrature), max_steps, tol, project_unknowns, _STEP_LIMITS,
        active, first_stage(warm, slope, roll), jacobian, _wheels_shape(guess.dtype),
        last_evaluation=True)
    # The solver's last evaluation at x, with the model's tangents where differentiated.
    res, totals = with_tangents_of(model, (rover, soil, slope, roll, x,
                                           0.0 if fixed_grade else grade), (f, totals))
    return finish(rover, soil, slope, roll, x, iterations, quadrature, max_steps, tol, grade,
                  evaluated=(res, (totals, wall), current))


def solve_many(make, shared, batched, init_x, has_init, quadrature, max_steps, tol):
    """Equilibria of N conditions in one batch; the batched counterpart of `solve_one`.

    `make(shared, b)` gives (rover, soil, slope, roll, grade) of one condition, `b` an element
    of the pytree `batched` (leading axis N; masses, slopes, rolls, ...) and `shared` what all
    conditions share (rover, soil, ...). `init_x` (N, 4) and `has_init` (N,) are warm starts.
    The Newton iterations (`newton_batch`: a large batch's passes in chunks, the finished
    elements skipped) see neither gradient; `implicit_root` then attaches the implicit
    gradients with respect to everything in `shared` and `batched`. The forces and residuals
    are the solver's last evaluation (`_finish_batch`'s rule: not current, not converged),
    with the model's tangents where differentiated (`with_tangents_of`), so that a program
    that differentiates nothing holds the model once. Returns an `Equilibrium` of leading
    shape (N,).
    """
    shared_sg, batched_sg = jax.lax.stop_gradient((shared, batched))
    state = _newton_unknowns(make, shared_sg, batched_sg, init_x, has_init, quadrature,
                             max_steps, tol)

    def model(sh, bs, xs):
        def one(b, x):
            rover, soil, slope, roll, grade = make(sh, b)
            res, pair = evaluate(rover, soil, slope, roll, x, quadrature, grade)
            return res, pair.total

        return jax.vmap(one)(bs, xs)

    def root(b, x):
        rover, soil, slope, roll, grade = make(shared, b)
        return implicit_root(lambda z: residual(rover, soil, slope, roll, z, quadrature, grade), x)

    xs = jax.vmap(root)(batched, state.x)
    # The solver's last evaluation at the roots, with the model's tangents where
    # differentiated.
    forces, wall = state.aux
    res, totals = with_tangents_of(model, (shared, batched, xs), (state.f, forces))
    return _finish_batch(make, shared, batched, dataclasses.replace(state, x=xs, f=res),
                         (totals, wall), quadrature, max_steps, tol)


def _wheels_shape(dtype):
    """The shapes of the (forces (2, 3) [N], wall_valid (2,)) of `residual_and_jacobian`."""
    return (jax.ShapeDtypeStruct((2, 3), dtype), jax.ShapeDtypeStruct((2,), bool))


def _newton_unknowns(make, shared, batched, init_x, has_init, quadrature, max_steps, tol,
                     jacobian=None, aux=None):
    """The Newton iterations of `solve_many` (no gradients): the final `NewtonState`s
    (leading axis N). `jacobian(b, x, eps)` → (∂F/∂x, F, aux), with `aux` the shapes of its
    aux, replaces the default (`residual_and_jacobian`, whose aux is the wheels' (forces,
    wall_valid))."""
    def fn(b, x, eps):
        rover, soil, slope, roll, grade = make(shared, b)
        return residual(rover, soil, slope, roll, x, quadrature.with_slip_speed_eps(eps), grade)

    def guess(b, x0, has):
        rover, soil, slope, roll, _ = make(shared, b)
        warm = has & jnp.all(jnp.isfinite(x0))
        return start_point(rover, soil, slope, roll, x0, has), first_stage(warm, slope, roll)

    def default_jacobian(b, x, eps):
        rover, soil, slope, roll, grade = make(shared, b)
        return residual_and_jacobian(rover, soil, slope, roll, x,
                                     quadrature.with_slip_speed_eps(eps), grade)

    guesses, stages = jax.vmap(guess)(batched, init_x, has_init)
    if jacobian is None:
        jacobian, aux = default_jacobian, _wheels_shape(guesses.dtype)
    return newton_batch(fn, batched, guesses, stages, stage_schedule(quadrature),
                        max_steps, tol, project_unknowns, _STEP_LIMITS, jacobian, aux,
                        BATCH_STAGE_TOL)


def _finish_batch(make, shared, batched, state, wheels, quadrature, max_steps, tol):
    """`finish` of every condition from the solver's last evaluation (`wheels`: the
    (forces, wall_valid) it computed at each x); no model evaluation of its own."""
    current = state.evaluated & (state.stage == len(SLIP_SPEED_CONTINUATION))

    def finish_one(b, x, it, f, w, cur):
        rover, soil, slope, roll, grade = make(shared, b)
        return finish(rover, soil, slope, roll, x, it.astype(x.dtype), quadrature, max_steps,
                      tol, grade, evaluated=(f, w, cur))

    return jax.vmap(finish_one)(batched, state.x, state.iterations, state.f, wheels, current)


def solve_many_primal(make, shared, batched, init_x, has_init, quadrature, max_steps, tol):
    """`solve_many` without gradients (a sweep): the results from the solver's own last
    evaluation, so the compiled program holds the model once."""
    shared, batched = jax.lax.stop_gradient((shared, batched))
    state = _newton_unknowns(make, shared, batched, init_x, has_init, quadrature, max_steps,
                             tol)
    return _finish_batch(make, shared, batched, state, state.aux, quadrature, max_steps, tol)


def solve_many_sensitivity(make, shared, fields, theta, batched, init_x, has_init,
                           quadrature, max_steps, tol):
    """Equilibria of N conditions (as `solve_many`, without gradients) and the derivatives of
    each condition's solver unknowns with respect to the soil's `fields` (P names) at the
    values `theta` (P,): dx/dθ = −(∂F/∂x)⁻¹ ∂F/∂θ at the root, shape (N, 4, P).

    `make(shared, b)` gives (rover, soil, slope, roll, grade) of one condition, as for
    `solve_many`; its soil's `fields` are then set to `theta`. This is the implicit function
    theorem that `implicit_root`'s JVP applies, assembled here as one Jacobian: every Newton
    evaluation pushes 3 + P tangents through each wheel's model (`_residual_and_sensitivity`),
    so the root's ∂F/∂x and ∂F/∂θ come out of the solve itself and the compiled program holds
    the model once (forward mode through the solve's custom rule compiles it four times;
    benchmarks/README.md, "Time to first result"). Where the solve did not converge the
    derivatives are NaN, like the outputs."""
    shared, theta, batched = jax.lax.stop_gradient((shared, theta, batched))

    def make_fixed(sh, b):
        rover, soil, slope, roll, grade = make(sh, b)
        return rover, with_fields(soil, fields, theta), slope, roll, grade

    def jacobian(b, x, eps):
        rover, soil, slope, roll, grade = make(shared, b)
        return _residual_and_sensitivity(rover, soil, slope, roll, x, fields, theta,
                                         quadrature.with_slip_speed_eps(eps), grade)

    aux = (jax.ShapeDtypeStruct((4, theta.shape[0]), theta.dtype),
           _wheels_shape(theta.dtype))
    state = _newton_unknowns(make_fixed, shared, batched, init_x, has_init, quadrature,
                             max_steps, tol, jacobian, aux)
    eq = _finish_batch(make_fixed, shared, batched, state, state.aux[1], quadrature, max_steps,
                       tol)
    dx = -jnp.linalg.solve(state.jac, state.aux[0])
    return eq, jnp.where(eq.converged[:, None, None], dx, jnp.nan)


def unknowns_of(init: Equilibrium, rover, roll):
    """The solver's unknowns (log h_up + ½ tilt, log h_down + ½ tilt, s, β), shape (..., 4),
    of a solved `Equilibrium` (to warm-start the next solve from)."""
    half_tilt = _half_tilt(rover, roll)
    return jnp.stack([jnp.log(init.sinkage_uphill + half_tilt),
                      jnp.log(init.sinkage_downhill + half_tilt), init.slip, init.slip_angle],
                     axis=-1)


def solve_equilibrium(rover: Rover, soil: Soil, slope: ArrayLike, roll: ArrayLike, *,
                      grade: ArrayLike | None = None, init: Equilibrium | None = None,
                      quadrature: Quadrature = DEFAULT_QUADRATURE, max_steps: int = 40,
                      tol: float | None = None) -> Equilibrium:
    """Static equilibrium of the rover on a side slope (Eq. 3–8): slip, slip angle, sinkages.

    Args:
        rover: the rover (scalar leaves; vmap over a batched `Rover` for several masses).
        soil: the soil (scalar leaves).
        slope: slope angle α [rad], shape broadcasting with `roll`.
        roll: roll ψh [rad] (positive tilts uphill, levelling the rover), broadcasting.
        grade: optional inclination along the direction of travel [rad] (positive climbing;
            not in the paper, whose rover traverses along the contour): the drawbar pull then
            carries W·sin(grade). Broadcasts with `slope` and `roll`.
        init: a previous `Equilibrium` of the same shape to warm-start from (non-converged
            elements fall back to the default initial guess).
        quadrature: discretisation of the wheel forces (static).
        max_steps: Newton iterations at most.
        tol: convergence threshold on max |residual| / W (default 1e-10 in float64, 1e-5 in
            float32).

    Returns:
        An `Equilibrium` of the broadcast shape. Works under `jit`, `vmap` and `grad`;
        gradients (through `jax.lax.custom_root`) are those of the implicit function.
    """
    if not isinstance(rover, Rover):
        raise InputError(f"rover must be a terrajax.Rover, got {type(rover).__name__}.")
    if not isinstance(soil, Soil):
        raise InputError(f"soil must be a terrajax.Soil, got {type(soil).__name__}.")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}.")
    slope, roll = as_float_array(slope), as_float_array(roll)
    checked = [("slope", slope), ("roll", roll)]
    if grade is not None:
        grade = as_float_array(grade)
        checked.append(("grade", grade))
    for name, value in checked:
        arr = concrete_or_none(value)
        if arr is not None and (not np.all(np.isfinite(arr)) or np.any(np.abs(arr) >= np.pi / 2)):
            raise InputError(f"{name} must be finite and within (-90, 90) degrees (in rad).")
    try:
        shape = jnp.broadcast_shapes(slope.shape, roll.shape,
                                     () if grade is None else grade.shape)
    except ValueError:
        raise InputError(f"slope {slope.shape}, roll {roll.shape} and grade "
                         f"{None if grade is None else grade.shape} do not broadcast.") from None
    if tol is not None and not (isinstance(tol, (int, float)) and math.isfinite(tol)
                                and tol > 0):
        raise InputError(f"tol must be a positive number (the residual per weight), got "
                         f"{tol!r}.")
    if tol is None:
        tol = 1e-10 if slope.dtype == jnp.float64 else 1e-5
    slope_f = jnp.broadcast_to(slope, shape).reshape(-1)
    roll_f = jnp.broadcast_to(roll, shape).reshape(-1)
    if init is None:
        init_x = jnp.zeros(slope_f.shape + (4,), slope_f.dtype)
        has_init = jnp.zeros(slope_f.shape, bool)
    else:
        if not isinstance(init, Equilibrium) or init.slip.shape != shape:
            raise InputError(f"init must be an Equilibrium of shape {shape} (the broadcast shape "
                             "of slope and roll).")
        init_x = unknowns_of(init, rover, roll_f.reshape(shape)).reshape(-1, 4)
        has_init = init.converged.reshape(-1)
    grade_f = None if grade is None else jnp.broadcast_to(grade, shape).reshape(-1)
    result = _nan_gradient_where_failed(
        _solve_batch(rover, soil, slope_f, roll_f, init_x, has_init, quadrature, max_steps,
                     tol, grade_f), slope_f + roll_f)
    return jax.tree_util.tree_map(lambda v: v.reshape(shape + v.shape[1:]), result)


def _nan_gradient_where_failed(eq: Equilibrium, conditions):
    """`eq` with the outputs it masks to NaN where not converged also NaN in their gradients
    (a factor and a term of the conditions: the mask's `where` alone gives a gradient of 0,
    which looks like an answer). For this public entry only: the solvers inside fits and
    rollouts keep their `where`, whose zero gradients their own masks rely on."""
    nan_failed = jnp.where(eq.converged, 0.0, jnp.nan)
    poison = nan_failed * conditions

    def flag(v):
        extra = (1,) * (v.ndim - 1)
        return v * (1.0 + nan_failed).reshape(nan_failed.shape + extra) + \
            poison.reshape(poison.shape + extra)

    return eqx.tree_at(lambda e: (e.slip, e.slip_angle, e.sinkage_uphill, e.sinkage_downhill,
                                  e.forces_uphill, e.forces_downhill), eq,
                       tuple(flag(v) for v in (eq.slip, eq.slip_angle, eq.sinkage_uphill,
                                               eq.sinkage_downhill, eq.forces_uphill,
                                               eq.forces_downhill)))


@eqx.filter_jit
def _solve_batch(rover, soil, slope, roll, init_x, has_init, quadrature, max_steps, tol,
                 grade=None):
    def make(shared, b):
        rv, so = shared
        a, p, g = b
        return rv, so, a, p, 0.0 if grade is None else g

    grades = jnp.zeros_like(slope) if grade is None else grade
    return solve_many(make, (rover, soil), (slope, roll, grades), init_x, has_init,
                      quadrature, max_steps, tol)
