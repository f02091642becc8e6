"""Bottom stresses of an inclined rigid wheel on soil and their integrals (Eq. 10–25).

Geometry (docs/model.md): the sinkage across the width is h'(y) = hc + y·tanγ, y ∈ [−b/2, b/2]
(y positive toward uphill); the wheel touches soil on the interval [y_lo, y_hi] where h' > 0.
Each slice y has entry angle θf = acos(1 − h'/r), exit angle θr = −acos(1 − λ(s)·h'/r) and
maximum-stress angle θm = (a0 + a1·s)·θf.

Integration runs over the true contact region: Gauss–Legendre in y over [y_lo, y_hi], and in θ
over the three smooth pieces [θr, 0], [0, θm] and [θm, θf] of every slice, so the forces are
smooth in sinkage, contact angle and slip. Singular points (|v| = 0, j = 0, cosθ − cosθf = 0,
h' = 0) are guarded by clamping (`safe_norm`, `safe_power`) so no value or gradient is NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._fusion import materialise
from ._params import Soil, Wheel
from ._quadrature import Quadrature, gauss_legendre, map_nodes
from ._trig import (
    acos_one_minus,
    cos_half_turn,
    inverse_sqrt,
    log,
    rotated_sums,
    sincos,
    sincos_half_turn,
)

__all__ = ["contact_geometry", "stresses", "bottom_forces_scalar", "safe_norm",
           "safe_power",
           "entry_angle", "slice_angles"]


# The guards below clamp instead of selecting: a select after a transcendental costs XLA's CPU
# loops several ns per element, a clamp almost nothing (benchmarks/README.md).


def safe_norm(a, b):
    """√(a² + b²), clamped below at √tiny (1.5e-154 in float64, where it is 0) so that the
    gradient is finite (zero) where a = b = 0."""
    sq = a * a + b * b
    return jnp.sqrt(jnp.maximum(sq, jnp.finfo(sq.dtype).tiny))


def safe_power(x, n):
    """x**n for x ≥ 0, with x clamped below at the smallest normal number (so x ≤ 0 gives
    tiny**n, below 1e-150 in float64 for n ≥ 0.5) and finite (zero) gradients there."""
    x = jnp.asarray(x)
    return jnp.exp(n * log(jnp.maximum(x, jnp.finfo(x.dtype).tiny)))


def entry_angle(sinkage, radius):
    """acos(1 − h/r) for h > 0 (0 where h ≤ 0), with finite gradients everywhere."""
    u = sinkage / radius
    inside = u > 0
    safe = jnp.where(inside, jnp.clip(u, 1e-300, 2.0 - 1e-12), 1.0)
    return jnp.where(inside, acos_one_minus(safe), 0.0)


def contact_geometry(soil: Soil, wheel: Wheel, sinkage, slip, contact_angle):
    """The contact interval and plate dimension for a (scalar) wheel state.

    Returns `(y_lo, y_hi, plate_width)` in m: the contact interval across the width and
    lw = min(lc, be), lc = r·(sin θf* + sin|θr*|) the chord of the deepest slice.
    """
    half = 0.5 * wheel.width
    tan_g = jnp.tan(contact_angle)
    # Below this tilt the crossing point lies far outside the wheel: treat as level, which also
    # keeps the gradient of −hc/tanγ from overflowing.
    nonzero = jnp.abs(tan_g) > 1e-9
    crossing = -sinkage / jnp.where(nonzero, tan_g, 1.0)
    y_lo = jnp.where(nonzero & (tan_g > 0), jnp.clip(crossing, -half, half), -half)
    y_hi = jnp.where(nonzero & (tan_g < 0), jnp.clip(crossing, -half, half), half)
    # Level contact (tanγ = 0) touches over the whole width only if hc > 0.
    y_hi = jnp.where(~nonzero & (sinkage <= 0), y_lo, y_hi)
    effective_width = y_hi - y_lo
    deepest = sinkage + half * jnp.abs(tan_g)
    lam = soil.exit_angle_coefficient(slip)
    theta_f = entry_angle(deepest, wheel.radius)
    theta_r = entry_angle(lam * deepest, wheel.radius)
    chord = wheel.radius * (jnp.sin(theta_f) + jnp.sin(theta_r))
    plate = jnp.minimum(chord, effective_width)
    return y_lo, y_hi, plate


def slice_angles(soil: Soil, wheel: Wheel, local_sinkage, slip):
    """(θf, θr, θm) [rad] of the slice with sinkage h'(y) = `local_sinkage` (Eq. 15–16, 18)."""
    theta_f = entry_angle(local_sinkage, wheel.radius)
    theta_r = -entry_angle(soil.exit_angle_coefficient(slip) * local_sinkage, wheel.radius)
    theta_m = (soil.a0 + soil.a1 * slip) * theta_f
    return theta_f, theta_r, theta_m


class _SliceConstants(NamedTuple):
    """What the stresses of a slice need besides θ, computed once per slice (`materialise`).

    Fields broadcast against θ: the slice's angles θf, θr, θm [rad], sin θf, cos θf, the rear
    region's map ratio (θf − θm)/(θm − θr), the pressure–sinkage modulus
    (c·kc + ρ·g·lw·kφ)·(r/lw)^n [Pa], 1 − s, tan β and the lateral slip velocity v_l [-].
    """

    theta_f: jax.Array
    theta_r: jax.Array
    theta_m: jax.Array
    sin_f: jax.Array
    cos_f: jax.Array
    rear_ratio: jax.Array
    modulus: jax.Array
    one_minus_s: jax.Array
    tan_b: jax.Array
    v_l: jax.Array


def _slice_constants(soil, wheel, local_sinkage, slip, slip_angle, plate_width):
    r = wheel.radius
    theta_f, theta_r, theta_m = slice_angles(soil, wheel, local_sinkage, slip)
    span = theta_m - theta_r
    rear_ratio = (theta_f - theta_m) / jnp.where(span > 0, span, 1.0)
    safe_plate = jnp.where(plate_width > 0, plate_width, 1.0)
    modulus = (soil.c * soil.kc + soil.rho * soil.gravity * safe_plate * soil.kphi) * \
        safe_power(r / safe_plate, soil.n)
    sin_f, cos_f = sincos(theta_f)
    one_minus_s = 1.0 - slip
    tan_b = jnp.tan(slip_angle)
    return _SliceConstants(theta_f, theta_r, theta_m, sin_f, cos_f, rear_ratio, modulus,
                           one_minus_s, tan_b, -one_minus_s * tan_b)


def stresses(soil: Soil, wheel: Wheel, theta, local_sinkage, slip, slip_angle, plate_width,
             slip_speed_eps):
    """Normal and shear stresses (σ, τt, τl) in Pa at wheel angle `theta` [rad] (Eq. 17–25).

    `local_sinkage` is h'(y) of the slice [m]; `plate_width` is lw [m]; `slip_speed_eps` the
    shear direction's regularisation ε [-] (`Quadrature.slip_speed_eps`). Arguments broadcast.
    Outside [θr, θf] of the slice the stresses are zero. Wheel angles lie within [−π, π]
    (`sincos_half_turn`).
    """
    slice_ = _slice_constants(soil, wheel, local_sinkage, slip, slip_angle, plate_width)
    sin_t, cos_t = sincos_half_turn(theta)
    sigma, shear_per_speed, v_t = _node_stresses(
        soil, wheel, slice_, theta, cos_half_turn(_equivalent_angle(slice_, theta)), sin_t,
        cos_t, slip_speed_eps)
    in_contact = (theta > slice_.theta_r) & (theta < slice_.theta_f) & (local_sinkage > 0) & \
        (plate_width > 0)
    zero = jnp.zeros_like(sigma)
    sigma = jnp.where(in_contact, sigma, zero)
    shear_per_speed = jnp.where(in_contact, shear_per_speed, zero)
    return sigma, shear_per_speed * v_t, shear_per_speed * slice_.v_l


def _equivalent_angle(slice_: _SliceConstants, theta, rear=None):
    """θeq [rad] of Eq. 17: the rear region [θr, θm] mapped linearly onto [θm, θf].

    `rear` (default θ < θm) marks the angles in the rear region; quadrature nodes know it
    from their piece."""
    if rear is None:
        rear = theta < slice_.theta_m
    return jnp.where(rear, slice_.theta_f - (theta - slice_.theta_r) * slice_.rear_ratio, theta)


def _node_stresses(soil, wheel, slice_: _SliceConstants, theta, cos_eq, sin_t, cos_t,
                   slip_speed_eps):
    """(σ [Pa], τ/|v| [Pa], v_t [-]) at wheel angles `theta` of slices `slice_` (broadcast),
    given cos θeq (`_equivalent_angle`) and sin θ, cos θ: τt = τ/|v|·v_t and τl = τ/|v|·v_l.
    Not masked outside [θr, θf]: quadrature nodes lie inside by construction (and carry zero
    weight where a slice has no contact)."""
    r = wheel.radius
    sigma = slice_.modulus * safe_power(cos_eq - slice_.cos_f, soil.n)
    # Janosi shear with the Wong–Chiang direction (Eq. 19–25).
    one_minus_s = slice_.one_minus_s
    j_t = r * ((slice_.theta_f - theta) - one_minus_s * (slice_.sin_f - sin_t))
    j_l = -r * one_minus_s * (slice_.theta_f - theta) * slice_.tan_b
    j = safe_norm(j_t, j_l)
    tau = (soil.c + sigma * jnp.tan(soil.phi)) * (1.0 - jnp.exp(-j / soil.k))
    v_t = 1.0 - one_minus_s * cos_t
    v_l = slice_.v_l
    # Regularised direction: where the slip velocity vanishes (s ≤ 0, β = 0) the Wong–Chiang
    # direction is a sign function, Fy jumps at β = 0 and Fx grows like √(−s) below s = 0, so
    # the equilibrium at ψh = α (s ≈ 0, β = 0) has no smooth root. ε smooths it; it changes
    # forces only where |v|/(rω) is within a few ε (`Quadrature.slip_speed_eps`).
    inv_speed = inverse_sqrt(v_t * v_t + v_l * v_l + slip_speed_eps * slip_speed_eps)
    return sigma, tau * inv_speed, v_t


@jax.jit  # one traced copy for all its uses (see _equilibrium._contact_pair)
def bottom_forces_scalar(soil: Soil, wheel: Wheel, sinkage, slip, slip_angle, contact_angle,
                         quadrature: Quadrature):
    """Bottom forces (Fxb, Fyb, Fzb) [N] for one scalar wheel state (Eq. 10–13).

    Also returns the driving torque T = r²∫∫τt dθ dy [N·m] (docs/model.md's extension of Eq. 10–13
    for test beds that log it), the effective width be [m] and plate dimension lw [m].
    """
    r = wheel.radius
    y_lo, y_hi, plate = contact_geometry(soil, wheel, sinkage, slip, contact_angle)
    y, w_y = map_nodes(quadrature.n_y, y_lo, y_hi)  # (n_y,)
    h = sinkage + y * jnp.tan(contact_angle)
    # Per-slice constants once, in memory: XLA would otherwise evaluate them (acos, tan,
    # powers) again at every node of the slice (`_fusion.materialise`).
    slice_, y_weights = materialise((
        _slice_constants(soil, wheel, h, slip, slip_angle, plate), r * w_y))
    # Four smooth pieces: [θr, −θ0], [−θ0, θ0], [θ0, θm], [θm, θf]. σ has a kink at θm. The
    # tangential slip velocity 1 − (1 − s)·cosθ vanishes at ±θ0, θ0 = acos(1/(1 − s)), when
    # the wheel skids (s < 0), and is smallest at θ = 0 when it does not: with β ≈ 0 the
    # shear direction turns over there, so ±θ0 are piece boundaries too (Gauss nodes
    # cluster there; at s ≥ 0 the middle piece shrinks to a sliver about 0). On each piece
    # the node angle and θeq are affine in the Gauss abscissa u ∈ [0, 2] (θeq = θ on
    # [θm, θf]); each node's piece is a constant of its position along the slice's node
    # axis (minor, so XLA vectorises along it).
    counts = (quadrature.n_theta, quadrature.n_skid, quadrature.n_theta, quadrature.n_theta)
    abscissa = np.concatenate([gauss_legendre(n)[0] for n in counts])
    node_weight = np.concatenate([gauss_legendre(n)[1] for n in counts])
    piece = np.repeat(np.arange(4), counts)
    dtype = slice_.theta_f.dtype
    u = jnp.asarray(abscissa + 1.0, dtype)
    column = jax.tree_util.tree_map(lambda a: a[..., None] if jnp.ndim(a) else a, slice_)
    theta_f, theta_r, theta_m = column.theta_f, column.theta_r, column.theta_m
    # θ0 = 2·asin(√q), q = sin²(θ0/2) = −s/(2(1 − s)), with q's positive part smoothed over
    # the shear direction's ε (below it the direction ramps instead of jumping), so that the
    # boundaries move smoothly with s through s = 0: (q + √(q² + ε²))/2.
    eps = quadrature.slip_speed_eps
    q = -slip / (2.0 * (1.0 - slip))
    # q + √(q² + ε²), for q < 0 as ε²/(√(q² + ε²) − q): the difference would cancel to 0 in
    # float32 (ε² = 1e-8 against q² ≈ 0.5 at s = 0.6), where acos' slope is infinite and
    # the derivatives along s would be NaN.
    root = jnp.sqrt(q * q + eps * eps)
    doubled = jnp.where(q > 0, q + root, eps * eps / (root - jnp.minimum(q, 0.0)))
    skid = acos_one_minus(doubled)  # 2·asin √x = acos(1 − 2x)
    skid_front = jnp.minimum(skid, theta_m)
    skid_rear = jnp.maximum(-skid, theta_r)
    # Each node's piece bounds as a sum over the pieces of bound × (node on piece): exact,
    # and one fused loop (a concatenation along the nodes costs XLA:CPU a select per
    # element, a gather by piece index more in the forward-mode tangents).
    bounds = jnp.broadcast_arrays(theta_r, skid_rear, skid_front, theta_m, theta_f)
    in_piece = np.eye(4)[piece]  # (nodes, 4): 1 where the node lies on the piece

    def along_nodes(ends):  # (n_y, 1) per piece → (n_y, nodes)
        return sum(e * jnp.asarray(in_piece[:, p], dtype) for p, e in enumerate(ends))

    lower = along_nodes(bounds[:4])
    half = 0.5 * (along_nodes(bounds[1:]) - lower)
    theta = lower + half * u  # (n_y, nodes)
    theta_eq = _equivalent_angle(column, theta, rear=piece < 3)
    weights = y_weights[:, None] * half * jnp.asarray(node_weight, dtype)
    # θ, the weights, sin θ, cos θ and θeq's cosine in memory once: each of the loops XLA
    # makes of the stresses and sums below reads them instead of recomputing them. In
    # float64 the cosine itself: σ's logarithm is `_trig.log`, whose division XLA gives a
    # loop of its own, and both loops would evaluate the cosine. In float32 (XLA's own log,
    # one loop) θeq, with the cosine in that loop (benchmarks/README.md measures both).
    in_memory = cos_half_turn(theta_eq) if dtype == jnp.float64 else theta_eq
    theta, in_memory, weights, sin_t, cos_t = materialise(
        (theta, in_memory, weights) + sincos_half_turn(theta))
    cos_eq = in_memory if dtype == jnp.float64 else cos_half_turn(in_memory)
    sigma, shear_per_speed, v_t = _node_stresses(soil, wheel, column, theta, cos_eq, sin_t,
                                                 cos_t, quadrature.slip_speed_eps)
    tau_t = shear_per_speed * v_t
    fx, fz = rotated_sums(weights, tau_t, sigma, cos_t, sin_t)
    fy = slice_.v_l * jnp.sum(weights * shear_per_speed)
    torque = r * jnp.sum(weights * tau_t)  # the weights hold r dθ dy
    return jnp.stack([fx, fy, fz]), torque, y_hi - y_lo, plate
