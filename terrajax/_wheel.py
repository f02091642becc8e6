"""Wheel forces: bottom stresses plus sidewall earth pressure (Eq. 9, 26–31, docs/model.md).

Public entry points broadcast over the leading dimensions of the state arguments (sinkage,
slip, slip angle, contact angle, slope) and work under `jit`, `vmap`, `grad` and `jacfwd`.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._contact import bottom_forces_scalar, contact_geometry, entry_angle, stresses
from ._errors import InputError
from ._fusion import vmap_in_chunks
from ._newton import implicit_root
from ._params import Soil, Wheel, as_float_array, concrete_or_none, field_value, with_fields
from ._quadrature import Quadrature, map_nodes_even
from ._sidewall import VALIDITY_LIMIT, optimal_resistance
from ._trig import cos, sin
from ._typing import ArrayLike

__all__ = ["ContactForces", "contact_forces", "wheel_forces", "bottom_forces",
           "sidewall_forces", "stress_field", "StressField", "sinkage_for_load"]

DEFAULT_QUADRATURE = Quadrature()


class ContactForces(eqx.Module):
    """The force breakdown of a wheel in the wheel frame; leading shape S of the inputs.

    - `total`: (Fx, Fy, Fz) [N], shape S + (3,): bottom + sidewall (Eq. 9).
    - `bottom`: bottom forces (Fxb, Fyb, Fzb) [N], shape S + (3,) (Eq. 10–13).
    - `sidewall`: sidewall forces (Fxs, Fys, Fzs) [N], shape S + (3,) (Eq. 31).
    - `torque`: the driving torque on the wheel T = r²∫∫τt dθ dy [N·m] of the bottom shear
      (Eq. 10–13 extended, docs/model.md; the sidewalls' earth pressure adds none), shape S.
    - `passive_face`, `active_face`: Fsp and Fsa [N], shape S (Eq. 28–30): the faces'
      resistances. Fxs and Fys carry sinβ; Fzs carries the share `face_switch(sinβ, ε)` of
      (Fsp − Fsa)·sinδ: 0 at β = 0, where neither face moves into the soil, 1 where
      |β| ≥ 0.5° (ε = `Quadrature.slip_speed_eps` at its default).
    - `effective_width`: be, the contact width across the wheel [m], shape S.
    - `plate_width`: lw = min(lc, be) [m], shape S.
    - `wall_validity`: the passive face's Coulomb square-root argument [-], shape S.
    - `wall_valid`: False where the passive wedge is beyond its validity limit (the model stays
      finite there by lowering δ, but the numbers are not to be trusted), shape S.

    A state outside the model's domain (sinkage in [0, 2r], |s| < 1, |β|, |γ|, |α| < 90°)
    raises `InputError` when concrete; traced (under `jit`), its forces are NaN and
    `wall_valid` False.
    """

    total: jax.Array
    bottom: jax.Array
    sidewall: jax.Array
    torque: jax.Array
    passive_face: jax.Array
    active_face: jax.Array
    effective_width: jax.Array
    plate_width: jax.Array
    wall_validity: jax.Array
    wall_valid: jax.Array


@jax.jit  # one traced copy for all its uses (see _equilibrium._contact_pair)
def _face_force(soil, wheel, edge_sinkage, wall_angle, surface_angle, sign, quadrature):
    """Forces of sidewall faces [N]: ∫ P(H(θ))·r·cosθ dθ over each submerged chord (Eq. 28).

    The faces' arguments share a shape F; returns the forces, whether a face's failure
    plane had no admissible angle, and the passive wedge's validity at the soil's δ
    (`wedge_validity`), each of shape F. The depth H(θ) and so the integrand are even in θ:
    the rule's mirrored nodes share one trial-wedge search (`map_nodes_even`)."""
    r = wheel.radius
    theta_face = entry_angle(edge_sinkage, r)
    theta, weights = map_nodes_even(quadrature.n_wall, theta_face)  # F + (nodes,)
    # H = (r·cosθ − r·cosθf)·cosθw with r·cosθf = r − h: h − 2r·sin²(θ/2), without the
    # difference of two cosines near 1 (whose rounding a shallow face's depth would magnify).
    half_sin = sin(0.5 * theta)
    cos_theta = 1.0 - 2.0 * half_sin * half_sin
    depth = (edge_sinkage[..., None] - 2.0 * r * half_sin * half_sin) * cos(wall_angle)[..., None]
    depth = jnp.maximum(depth, 0.0)
    pile = jnp.where(sign > 0, 1.0, 0.0)
    pressure, _, degenerate, validity = optimal_resistance(
        depth, wall_angle, surface_angle, soil, sign, pile, quadrature.n_mu,
        quadrature.n_refine)
    integrand = weights * pressure * r * cos_theta
    # the few nodes added in the loop that computes them, not by a reduction kernel
    force = sum(integrand[..., k] for k in range(integrand.shape[-1]))
    return force, degenerate & (edge_sinkage > 0), validity


#: The half-width [rad] of the face switch's band at the default ε = 1e-4 (0.5°): outside it
#: the sidewall's Fz is the reference model's exactly; it scales as √ε along the continuation.
FACE_SWITCH_WIDTH = math.radians(0.5)


def face_switch(sin_slip_angle, slip_speed_eps):
    """The share [-] of Fs·sinδ that lifts the wheel: 0 at β = 0, 1 where |β| ≥ w, and
    3x² − 2x³ between, x = |sinβ|/sin w, with w = 0.5°·√(ε/1e-4) (C¹ in β).

    The band is as wide as the reference model's bound on the smoothing allows (wheel forces
    unchanged wherever |β| ≥ 0.5°): the steeper the switch, the more often a rover levelled
    to within a fraction of a degree finds its equilibrium folding away."""
    width = jnp.sin(FACE_SWITCH_WIDTH * jnp.sqrt(slip_speed_eps / 1e-4))
    x = jnp.minimum(jnp.abs(sin_slip_angle) / width, 1.0)
    return x * x * (3.0 - 2.0 * x)


def contact_scalar(soil, wheel, sinkage, slip, slip_angle, contact_angle, slope, quadrature):
    """`ContactForces` of one scalar wheel state: the bottom's (`bottom_forces_scalar`) and
    the sidewalls' (`_sidewall_scalar`)."""
    return _combined(bottom_forces_scalar(soil, wheel, sinkage, slip, slip_angle,
                                          contact_angle, quadrature),
                     _sidewall_scalar(soil, wheel, sinkage, slip_angle, contact_angle, slope,
                                      quadrature))


def _combined(bottom_part, sidewall_part):
    (bottom, torque, effective_width, plate) = bottom_part
    sidewall, passive, active, validity, valid = sidewall_part
    return ContactForces(
        total=bottom + sidewall, bottom=bottom, sidewall=sidewall, torque=torque,
        passive_face=passive, active_face=active, effective_width=effective_width,
        plate_width=plate, wall_validity=validity, wall_valid=valid)


def _sidewall_scalar(soil, wheel, sinkage, slip_angle, contact_angle, slope, quadrature):
    """(sidewall forces (Fxs, Fys, Fzs) [N], the passive and active faces' forces [N], the
    wedge's validity [-], wall_valid) of one scalar wheel state (Eq. 26–31); the slip ratio
    does not enter."""
    half_tan = 0.5 * wheel.width * jnp.tan(contact_angle)
    wall_tilt = contact_angle - slope  # γ' = γ − α; the downhill face's wall angle
    # Sliding downhill (β < 0) bulldozes the downhill face: it is passive, the uphill one active.
    downhill_passive = slip_angle < 0
    sign_down = jnp.where(downhill_passive, 1.0, -1.0)
    # Both faces through one call, along an axis (half the compiled code of two calls):
    # index 0 is the downhill face (y = −b/2), index 1 the uphill face (y = +b/2). Each
    # face's arguments are the state's times the face's side (±1), not a stack: under vmap
    # a stack puts the faces first and the states second, and XLA then transposes.
    side = jnp.asarray([-1.0, 1.0], jnp.result_type(sinkage, slope))
    forces, degens, validities = _face_force(
        soil, wheel, sinkage + side * half_tan, -side * wall_tilt, side * slope,
        -side * sign_down, quadrature)
    force_down, force_up = forces[0], forces[1]
    degen_down, degen_up = degens[0], degens[1]
    passive = jnp.where(downhill_passive, force_down, force_up)
    active = jnp.where(downhill_passive, force_up, force_down)
    resultant = passive - active  # Eq. 30 with consistent signs
    sin_d, cos_d = jnp.sin(soil.delta), jnp.cos(soil.delta)
    sin_b = jnp.sin(slip_angle)
    # The passive face is the one moving into the soil; at β = 0 neither is, and the sidewall
    # forces vanish. Fxs and Fys carry sinβ and do so continuously; Fzs = Fs·sinδ would jump,
    # so its face switch is smoothed over a band of β that narrows with the shear
    # direction's ε along the continuation (`face_switch`).
    mobilised = face_switch(sin_b, quadrature.slip_speed_eps)
    sidewall = jnp.stack([-resultant * sin_d * jnp.abs(sin_b),
                          -resultant * cos_d * sin_b,
                          mobilised * resultant * sin_d])
    validity = jnp.where(downhill_passive, validities[0], validities[1])
    passive_in_soil = jnp.where(downhill_passive, sinkage - half_tan, sinkage + half_tan) > 0
    degenerate = jnp.where(downhill_passive, degen_down, degen_up)
    bearing = passive_in_soil & (mobilised > 1e-3)  # a face at rest carries no wedge
    valid = ~(bearing & ((validity > VALIDITY_LIMIT) | degenerate))
    return sidewall, passive, active, validity, valid


#: What each part of the contact reads, for `contact_jacobian`: the bottom neither the
#: slope nor the wall–soil friction and adhesion; the sidewalls neither the slip ratio nor
#: the pressure–sinkage, shear-deformation and exit-angle fields. A soil field in neither
#: list is taken to reach both (`tests/test_contact.py` checks every fittable field).
_BOTTOM_IGNORES = frozenset({"slope", "delta", "ca"})
_SIDEWALL_IGNORES = frozenset({"slip", "k", "kc", "kphi", "n", "a0", "a1"})


def _reads(ignores, name):
    return name not in ignores and not (ignores is _SIDEWALL_IGNORES and name.startswith("lam"))


def contact_jacobian(soil, wheel, state, quadrature, wrt):
    """(`ContactForces` of one scalar wheel state, the derivatives (4, len(wrt)) of its
    (Fx, Fy, Fz) [N] and torque [N·m] along `wrt`), as `jax.jacfwd` of `contact_scalar` gives
    them. `state`: (sinkage, slip, slip_angle, contact_angle, slope); `wrt` (static): names of
    `STATE_NAMES` entries and of soil fields (at `soil`'s values), in the columns' order.

    Forward mode, each part with the tangents it depends on only: along (sinkage, slip,
    slip_angle, k, δ, c_a, kφ), say, the bottom carries 5 and the sidewalls 4, where one
    pass through the whole contact would carry 7 through both. Where one part reads them
    all (along (sinkage, slip, slip_angle) the bottom does), it is one pass: two passes
    then cost more than the few tangents they save (benchmarks/README.md)."""
    values = dict(zip(STATE_NAMES, state, strict=True))
    # every name is read by one part at least: a part that reads none leaves the other all
    bottom_cols, sidewall_cols = ([j for j, name in enumerate(wrt) if _reads(ignores, name)]
                                  for ignores in (_BOTTOM_IGNORES, _SIDEWALL_IGNORES))
    if len(wrt) in (len(bottom_cols), len(sidewall_cols)):
        def whole(s, at):
            contact = contact_scalar(s, wheel, *(at[n] for n in STATE_NAMES), quadrature)
            return jnp.concatenate([contact.total, contact.torque[None]]), contact

        return _jacobian_along(soil, values, wrt, whole)

    def bottom(s, at):
        out = bottom_forces_scalar(s, wheel, at["sinkage"], at["slip"], at["slip_angle"],
                                   at["contact_angle"], quadrature)
        return jnp.concatenate([out[0], out[1][None]]), out  # (Fxb, Fyb, Fzb), T

    def sidewall(s, at):
        out = _sidewall_scalar(s, wheel, at["sinkage"], at["slip_angle"], at["contact_angle"],
                               at["slope"], quadrature)
        return jnp.concatenate([out[0], jnp.zeros_like(out[0][:1])]), out  # (Fxs, Fys, Fzs), 0

    def columns(d, cols):  # `d`'s columns placed at `cols` of the len(wrt) columns, zeros else
        zero = jnp.zeros(d.shape[:1], d.dtype)
        return jnp.stack([d[:, cols.index(j)] if j in cols else zero for j in range(len(wrt))],
                         axis=1)

    bottom_part, d_bottom = _jacobian_along(soil, values, [wrt[j] for j in bottom_cols], bottom)
    sidewall_part, d_sidewall = _jacobian_along(soil, values,
                                                [wrt[j] for j in sidewall_cols], sidewall)
    return (_combined(bottom_part, sidewall_part),
            columns(d_bottom, bottom_cols) + columns(d_sidewall, sidewall_cols))


def _jacobian_along(soil, values, names, evaluate):
    """(the output of `evaluate(soil, values)` → (rows (R,), output), the rows' derivatives
    (R, len(names)) along `names`: entries of the state `values` and soil fields)."""
    fields = tuple(n for n in names if n not in STATE_NAMES)
    start = jnp.stack([values[n] if n in STATE_NAMES else field_value(soil, n) for n in names])

    def at_point(v):
        at = dict(values, **{n: v[i] for i, n in enumerate(names) if n in STATE_NAMES})
        field_values = [v[i] for i, n in enumerate(names) if n not in STATE_NAMES]
        return evaluate(with_fields(soil, fields, field_values) if fields else soil, at)

    d, out = jax.jacfwd(at_point, has_aux=True)(start)
    return out, d


def _check_state(name, value):
    if isinstance(value, jax.core.Tracer):
        return
    arr = concrete_or_none(value)
    if arr is None:
        raise InputError(f"{name} must be a number or an array of numbers, got {value!r}.")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite; got {arr[~np.isfinite(arr)][:3]} among its "
                         "values.")


STATE_NAMES = ("sinkage", "slip", "slip_angle", "contact_angle", "slope")


def _prepare(soil, wheel, state, quadrature, names=STATE_NAMES):
    if not isinstance(soil, Soil):
        raise InputError(f"soil must be a terrajax.Soil, got {type(soil).__name__}.")
    if not isinstance(wheel, Wheel):
        raise InputError(f"wheel must be a terrajax.Wheel, got {type(wheel).__name__}.")
    if not isinstance(quadrature, Quadrature):
        raise InputError("quadrature must be a terrajax.Quadrature, got "
                         f"{type(quadrature).__name__}.")
    for name, value in zip(names, state, strict=False):
        _check_state(name, value)
    arrays = [as_float_array(v) for v in state]
    try:
        shape = jnp.broadcast_shapes(*(a.shape for a in arrays))
    except ValueError:
        shapes = ", ".join(f"{n}{tuple(a.shape)}" for n, a in zip(names, arrays, strict=False))
        raise InputError(f"the wheel state arguments do not broadcast together: {shapes}.") \
            from None
    if 0 in shape:
        raise InputError(f"the wheel state arguments are empty (shape {tuple(shape)}): give "
                         "at least one state.")
    slip_angle = concrete_or_none(state[2])
    if slip_angle is not None and np.any(np.abs(slip_angle) >= np.pi / 2):
        raise InputError("slip_angle must lie in (-pi/2, pi/2) rad (a wheel sliding sideways "
                         "faster than it rolls forward is outside the model).")
    _check_domain(names, state, wheel)
    return [jnp.broadcast_to(a, shape) for a in arrays], shape


def _check_domain(names, state, wheel):
    """The model's domain for concrete states (traced ones are the solvers', in range by
    their bounds): sinkage in [0, 2r], slip in (-1, 1), contact angle and slope within
    ±90°."""
    values = dict(zip(names, (concrete_or_none(v) for v in state), strict=False))
    radius = concrete_or_none(wheel.radius)
    sinkage = values.get("sinkage")
    if sinkage is not None and radius is not None and (
            np.any(sinkage < 0) or np.any(sinkage > 2 * radius)):
        raise InputError(f"sinkage must lie in [0, 2r] = [0, {2 * float(np.max(radius)):g}] m "
                         f"(the wheel's diameter), got {float(np.max(np.abs(sinkage))):g} m.")
    slip = values.get("slip")
    if slip is not None and np.any(np.abs(slip) >= 1):
        raise InputError("slip must lie in (-1, 1) (s = 1: the wheel spins without moving).")
    for name in ("contact_angle", "slope"):
        v = values.get(name)
        if v is not None and np.any(np.abs(v) >= np.pi / 2):
            raise InputError(f"{name} must lie in (-pi/2, pi/2) rad, got "
                             f"{float(np.max(np.abs(v))):g} rad.")
    tilt, width = values.get("contact_angle"), concrete_or_none(wheel.width)
    if sinkage is not None and tilt is not None and radius is not None and width is not None:
        deepest = np.asarray(sinkage) + 0.5 * width * np.abs(np.tan(tilt))
        if np.any(deepest > 2 * radius):
            raise InputError(f"the wheel's lower edge would sink {float(np.max(deepest)):.3g} "
                             f"m, deeper than its diameter {2 * float(np.max(radius)):g} m (at "
                             "this sinkage and contact angle): outside the model.")


def contact_forces(soil: Soil, wheel: Wheel, sinkage: ArrayLike, slip: ArrayLike,
                   slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, slope: ArrayLike = 0.0, *,
                   quadrature: Quadrature = DEFAULT_QUADRATURE) -> ContactForces:
    """Wheel–soil contact forces with their breakdown (Eq. 9–31); see `ContactForces`.

    Args:
        soil, wheel: parameters (scalar leaves).
        sinkage: central sinkage h'c [m], shape broadcasting with the others.
        slip: slip ratio s [-] (driving slip in [0, 1); small negative values allowed).
        slip_angle: slip angle β [rad], positive counter-clockwise (β < 0: sliding downhill).
        contact_angle: γ, tilt of the soil surface relative to the wheel [rad] (γ = ψh on a
            uniform slope).
        slope: α, the slope angle [rad].
        quadrature: discretisation sizes (static).
    """
    return _contact_part(soil, wheel, (sinkage, slip, slip_angle, contact_angle, slope),
                         quadrature)


def _contact_part(soil, wheel, state, quadrature, part=None):
    """`contact_forces` of the wheel states `state` (its five arguments), or only its field
    `part` (a name), which is then all that the compiled program computes: called outside
    `jit`, the whole breakdown costs about twice the total alone."""
    arrays, shape = _prepare(soil, wheel, state, quadrature)
    flat = [a.reshape(-1) for a in arrays]
    result = _contact_batch(soil, wheel, quadrature, *flat, part=part)
    return jax.tree_util.tree_map(lambda x: x.reshape(shape + x.shape[1:]), result)


#: Wheel states evaluated together in a batch: larger batches go through `lax.map` in equal
#: chunks of at most this size, whose temporaries (a few per quadrature node) are reused from
#: chunk to chunk instead of allocated afresh for the whole batch (the size is measured in
#: benchmarks/README.md, "Wheel forces").
_CHUNK = 2048


@functools.partial(jax.jit, static_argnames=("part",))
def _contact_batch(soil, wheel, quadrature, *flat_state, part=None):
    """The vmapped scalar model over flat state arrays (compiled once per shape, rule and
    `part`: one `ContactForces` field's name, or None for all of them)."""

    def one(state):
        return contact_scalar(soil, wheel, *state, quadrature)

    result = _flag_outside_domain(soil, wheel, flat_state,
                                  vmap_in_chunks(one, _CHUNK, flat_state))
    return result if part is None else getattr(result, part)


def _flag_outside_domain(soil, wheel, flat_state, result):
    """Traced states and soils skip `_prepare`'s and construction's domain checks: outside
    the domain the forces are NaN and `wall_valid` False (a flag under jit, never a number
    that looks like a result)."""
    h, s, b, g, a = flat_state
    inside = (h >= 0) & (h <= 2 * wheel.radius) & (jnp.abs(s) < 1) & \
        (jnp.abs(b) < 0.5 * jnp.pi) & (jnp.abs(g) < 0.5 * jnp.pi) & (jnp.abs(a) < 0.5 * jnp.pi)
    inside = inside & jnp.all(soil.in_domain()) & (wheel.radius > 0) & (wheel.width > 0)
    # the lower edge of a tilted wheel no deeper than its diameter
    inside = inside & (h + 0.5 * wheel.width * jnp.abs(jnp.tan(g)) <= 2 * wheel.radius)

    # a factor and a term of the state, not a `where`: outside the domain the gradient is
    # NaN too (a `where` gives 0, which looks like an answer)
    nan_outside = jnp.where(inside, 0.0, jnp.nan)
    poison = nan_outside * (h + s + b + g + a)

    def flag(x):
        if x.dtype == jnp.bool_:
            return x & inside
        shape = inside.shape + (1,) * (x.ndim - 1)
        return (x * (1.0 + nan_outside).reshape(shape) + poison.reshape(shape)).astype(x.dtype)

    return jax.tree_util.tree_map(flag, result)


def wheel_forces(soil: Soil, wheel: Wheel, sinkage: ArrayLike, slip: ArrayLike,
                 slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, slope: ArrayLike = 0.0, *,
                 quadrature: Quadrature = DEFAULT_QUADRATURE):
    """Wheel forces (Fx, Fy, Fz) [N] in the wheel frame, shape S + (3,) (Eq. 9).

    Fx is the drawbar pull, Fy the side force (positive uphill), Fz the vertical force. Arguments
    as in `contact_forces`.
    """
    return _contact_part(soil, wheel, (sinkage, slip, slip_angle, contact_angle, slope),
                         quadrature, "total")


def bottom_forces(soil: Soil, wheel: Wheel, sinkage: ArrayLike, slip: ArrayLike,
                  slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, slope: ArrayLike = 0.0, *,
                  quadrature: Quadrature = DEFAULT_QUADRATURE):
    """Bottom forces (Fxb, Fyb, Fzb) [N], shape S + (3,) (Eq. 10–13)."""
    return _contact_part(soil, wheel, (sinkage, slip, slip_angle, contact_angle, slope),
                         quadrature, "bottom")


def sidewall_forces(soil: Soil, wheel: Wheel, sinkage: ArrayLike, slip: ArrayLike,
                    slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, slope: ArrayLike = 0.0,
                    *, quadrature: Quadrature = DEFAULT_QUADRATURE):
    """Sidewall forces (Fxs, Fys, Fzs) [N], shape S + (3,) (Eq. 26–31)."""
    return _contact_part(soil, wheel, (sinkage, slip, slip_angle, contact_angle, slope),
                         quadrature, "sidewall")


class StressField(eqx.Module):
    """Stresses on a regular (θ, y) grid, for plots.

    - `theta`: wheel angles [rad], shape (n_theta,); `y`: positions across the width [m],
      shape (n_y,).
    - `sigma`, `tau_t`, `tau_l`: normal, tangential and lateral stress [Pa], shape
      (n_y, n_theta); zero outside the contact patch.
    """

    theta: jax.Array
    y: jax.Array
    sigma: jax.Array
    tau_t: jax.Array
    tau_l: jax.Array


def stress_field(soil: Soil, wheel: Wheel, sinkage: ArrayLike, slip: ArrayLike,
                 slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, *, n_theta: int = 121,
                 n_y: int = 41,
                 slip_speed_eps: float = DEFAULT_QUADRATURE.slip_speed_eps) -> StressField:
    """σ, τt and τl on a regular (θ, y) grid covering the contact patch (Eq. 17–25).

    Scalar state arguments (as in `contact_forces`). The θ range spans the deepest slice;
    `slip_speed_eps` is the shear direction's regularisation (`Quadrature.slip_speed_eps`).
    """
    arrays, shape = _prepare(soil, wheel, (sinkage, slip, slip_angle, contact_angle, 0.0),
                             DEFAULT_QUADRATURE)
    if shape != ():
        raise InputError("stress_field takes scalar state arguments (one wheel state).")
    sinkage, slip, slip_angle, contact_angle, _ = arrays
    _, _, plate = contact_geometry(soil, wheel, sinkage, slip, contact_angle)
    half = 0.5 * wheel.width
    y = jnp.linspace(-half, half, n_y)
    h = sinkage + y * jnp.tan(contact_angle)
    deepest = jnp.max(h)
    theta_max = entry_angle(deepest, wheel.radius)
    theta_min = -entry_angle(soil.exit_angle_coefficient(slip) * deepest, wheel.radius)
    theta = jnp.linspace(theta_min, theta_max, n_theta)
    sigma, tau_t, tau_l = stresses(soil, wheel, theta[None, :], h[:, None], slip, slip_angle,
                                   plate, slip_speed_eps)
    return StressField(theta=theta, y=y, sigma=sigma, tau_t=tau_t, tau_l=tau_l)


def sinkage_for_load(soil: Soil, wheel: Wheel, load: ArrayLike, slip: ArrayLike,
                     slip_angle: ArrayLike, contact_angle: ArrayLike = 0.0, slope: ArrayLike = 0.0,
                     *, quadrature: Quadrature = DEFAULT_QUADRATURE,
                     max_sinkage: ArrayLike | None = None, iterations: int = 60):
    """Central sinkage h'c [m] at which the wheel's Fz equals `load` [N].

    Broadcasts over its arguments. Fz rises monotonically with sinkage, so bisection on
    [0, max_sinkage] (default: the wheel radius) is robust; `iterations` halvings give
    r·2^−iterations resolution. A load beyond what the wheel carries at max_sinkage,
    Fz(max_sinkage), has no such sinkage: NaN there (under `jit` too), never the limit
    passed off as the answer. Gradients (with respect to the load, the state and every
    `Soil` and `Wheel` field) are those of the implicit function h(load, ...) defined by
    Fz(h) = load (`jax.lax.custom_root`), not of the bisection; zero where it is NaN.
    """
    arrays, shape = _prepare(soil, wheel, (load, slip, slip_angle, contact_angle, slope),
                             quadrature, names=("load",) + STATE_NAMES[1:])
    top = wheel.radius if max_sinkage is None else max_sinkage
    flat = [a.reshape(-1) for a in arrays]
    return _sinkage_batch(soil, wheel, quadrature, top, iterations, *flat).reshape(shape)


@functools.partial(jax.jit, static_argnums=(4,))
def _sinkage_batch(soil, wheel, quadrature, top, iterations, load, slip, slip_angle,
                   contact_angle, slope):
    def one(w, s, b, g, a):
        return sinkage_scalar(soil, wheel, w, s, b, g, a, quadrature, top, iterations)

    return jax.vmap(one)(load, slip, slip_angle, contact_angle, slope)


#: A warm-started sinkage (`sinkage_scalar`'s `guess`) has settled once a Newton step moves
#: log h by less than this: the step's own error, about the log-log curvature times its
#: square, is then below 1e-17 of h.
WARM_STEP_TOL = 1e-9
#: The cold solve returns an evaluated bracket end, as far from the root as the last step
#: would have moved it: after its `iterations` steps, it goes on while a step moves log h by
#: more than this (1e-14 of h, 3e-16 m at 3 cm).
COLD_STEP_TOL = 1e-14


def newton_sinkage(fz, load, top, exponent, iterations, guess=None):
    """(the sinkage h [m] in [0, top] where fz(h) = `load` [N], the model evaluations it took)
    by `sinkage_scalar`'s "newton" solve: `fz` the wheel's Fz [N] at a central sinkage,
    `exponent` n of the soil (the cold guess's Fz ∝ h^(n+½)), `guess` the warm start."""
    zero, end = jnp.zeros_like(load), jnp.full_like(load, top)
    cold_trips = iterations + 3

    def newton_point(x, f, df, lo, hi):
        """(the log-log Newton step's point from x, f = Fz(x) − load, df = dFz/dh there,
        whether it is defined (Fz and its slope positive), whether it also lies inside
        (lo, hi), the step in log h)."""
        fz_x = f + load
        elasticity = x * df / jnp.where(fz_x > 0, fz_x, 1.0)  # d log Fz / d log h
        ratio = load / jnp.where(fz_x > 0, fz_x, 1.0)
        log_step = jnp.log(jnp.where(ratio > 0, ratio, 1.0)) / jnp.where(elasticity > 0,
                                                                          elasticity, 1.0)
        point = x * jnp.exp(log_step)
        defined = (fz_x > 0) & (df > 0)
        return point, defined, defined & (point > lo) & (point < hi), log_step

    # Cold: the bracket's ends first (trips 0 and 1), then a guess from Fz ∝ h^(n+½) (Bekker's
    # rigid wheel) through Fz(top), then Newton steps on log Fz(h) = log load in log h (Fz is
    # close to a power of h, so nearly linear there), the derivative from one forward
    # tangent; a step that would leave the bracket takes regula falsi instead. Warm: Newton
    # steps from the guess until they stall at rounding. One model call site, one evaluation
    # per trip; under vmap the trips are the slowest lane's.
    def body(state):
        trip, warm, at, lo, hi, f_lo, f_hi, _, done, evaluations = state
        value, slope = jax.jvp(fz, (at,), (jnp.ones_like(at),))
        f = value - load
        bracketing = ~warm & (trip > 1)
        above = (f > 0) & (bracketing | warm)
        below = (f <= 0) & (bracketing | warm)
        lo, hi = jnp.where(below, at, lo), jnp.where(above, at, hi)
        f_lo = jnp.where((~warm & (trip == 0)) | below, f, f_lo)
        f_hi = jnp.where((~warm & (trip == 1)) | above, f, f_hi)
        step, defined, usable, log_step = newton_point(at, f, slope, lo, hi)
        falsi = (lo * f_hi - hi * f_lo) / jnp.where(f_hi != f_lo, f_hi - f_lo, 1.0)
        guess_cold = end * jnp.clip(load / jnp.where(f_hi + load > 0, f_hi + load, 1.0),
                                    0.0, 1.0) ** (1.0 / (exponent + 0.5))
        cold_next = jnp.where(trip == 0, hi, jnp.where(
            trip == 1, jnp.clip(guess_cold, lo, hi),
            jnp.where(usable, step, jnp.clip(falsi, lo, hi))))
        # (a settled step may land on the bracket's end that its own point set)
        settled = warm & defined & (jnp.abs(log_step) < WARM_STEP_TOL)
        # a warm start that leaves the bracket, or does not settle, starts cold
        restart = warm & ~settled & (~usable | (trip + 1 >= cold_trips))
        # a cold lane whose last step still moves log h by more than `COLD_STEP_TOL` (its
        # returned iterate would be that far off) takes up to `iterations` more, unless the
        # bracket's ends hold no root (the result is then 0 or top)
        settling = defined & (jnp.abs(log_step) < COLD_STEP_TOL)
        no_root = (f_lo > 0) | (f_hi < 0)
        cold_done = ~warm & (trip + 1 >= cold_trips) & (
            settling | no_root | (trip + 1 >= cold_trips + iterations))
        result = jnp.where(settled, step, jnp.where(
            f_lo > 0, zero, jnp.where(f_hi < 0, end, jnp.where(-f_lo < f_hi, lo, hi))))
        next_at = jnp.where(restart, zero, jnp.where(warm, step, cold_next))
        return (jnp.where(restart, 0, trip + 1), warm & ~restart, next_at,
                jnp.where(restart, zero, lo), jnp.where(restart, end, hi),
                jnp.where(restart, zero, f_lo), jnp.where(restart, zero, f_hi), result,
                settled | cold_done, evaluations + 1)

    start = jax.lax.stop_gradient(jnp.nan if guess is None else guess) * jnp.ones_like(load)
    warm = (start > 0) & (start < end)
    state = (jnp.asarray(0), warm, jnp.where(warm, start, zero), zero, end, zero, zero, zero,
             jnp.asarray(False), jnp.asarray(0))
    out = jax.lax.while_loop(lambda st: ~st[8], body, state)
    return out[7], out[9]


def sinkage_scalar(soil, wheel, load, slip, slip_angle, contact_angle, slope, quadrature, top,
                   iterations, method="bisection", guess=None, root=None):
    """`sinkage_for_load` of one scalar state (traceable, implicit gradients, NaN beyond the
    capacity Fz(top)): `iterations` halvings of [0, top] [m] (`method="bisection"`), or
    `iterations` Newton steps in log h (`"newton"`: the bracket's ends evaluated first, then
    a guess from Fz ∝ h^(n+½) through Fz(top), then Newton on log Fz = log load, still
    bracketing; 4 reach the bisection's 48-halving root to ~4e-17 m on the test-bed campaign
    and on most soils far from it, `tests/test_testbed.py`; where the last step still moves
    log h by more than `COLD_STEP_TOL`, up to `iterations` more).

    `guess` [m] (`"newton"` only): a sinkage near the root (the previous evaluation's, in a
    descent), from which Newton steps start directly, each evaluating the model once, until
    a step moves log h by less than `WARM_STEP_TOL` (the next iterate is then the root to
    rounding); a step that would leave [0, top], or more than `iterations` + 3 of them,
    starts the bracketed solve above instead. NaN, or outside (0, top): that solve.

    `root` [m]: this state's sinkage as the same solve found it elsewhere (another compiled
    program's): returned as it is, with the implicit gradients, and no solve is traced."""
    def vertical_imbalance(h):  # (1,) → (1,) [N]
        return contact_scalar(soil, wheel, h[0], slip, slip_angle, contact_angle, slope,
                              quadrature).total[2:] - load

    def fz(h):
        return contact_scalar(soil, wheel, h, slip, slip_angle, contact_angle, slope,
                              quadrature).total[2]

    zero, end = jnp.zeros_like(load), jnp.full_like(load, top)

    def bisect(_, h0):
        # custom_root never differentiates its solve: the gradients are the implicit ones.
        def body(_, bracket):
            lo, hi = bracket
            mid = 0.5 * (lo + hi)
            above = fz(mid) > load
            return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

        lo, hi = jax.lax.fori_loop(0, iterations, body, (zero, end))
        return (0.5 * (lo + hi))[None]

    def newton(_, h0):
        return newton_sinkage(fz, load, top, soil.n, iterations, guess)[0][None]

    if root is not None:
        h = implicit_root(vertical_imbalance, jnp.reshape(root, (1,)))[0]
    else:
        solve = {"bisection": bisect, "newton": newton}[method]
        h = implicit_root(vertical_imbalance, jnp.zeros((1,), jnp.result_type(load)), solve)[0]
    capped = jax.lax.stop_gradient(h) >= jax.lax.stop_gradient(top) * (1 - 1e-9)
    return jnp.where(capped, jnp.nan, h)
