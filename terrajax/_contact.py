"""Bottom stresses of an inclined rigid wheel on soil and their integrals (Eq. 10–25).

Geometry (MODEL.md): the sinkage across the width is h'(y) = hc + y·tanγ, y ∈ [−b/2, b/2]
(y positive toward uphill); the wheel touches soil on the interval [y_lo, y_hi] where h' > 0.
Each slice y has entry angle θf = acos(1 − h'/r), exit angle θr = −acos(1 − λ(s)·h'/r) and
maximum-stress angle θm = (a0 + a1·s)·θf.

Integration runs over the true contact region: Gauss–Legendre in y over [y_lo, y_hi], and in θ
over the three smooth pieces [θr, 0], [0, θm] and [θm, θf] of every slice, so the forces are
smooth in sinkage, contact angle and slip. Singular points (|v| = 0, j = 0, cosθ − cosθf = 0,
h' = 0) are guarded by clamping (`safe_norm`, `safe_power`) so no value or gradient is NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Soil, Wheel
from ._quadrature import Quadrature, map_nodes, map_nodes_piecewise
from ._trig import sincos

#: Regularisation of the slip-velocity magnitude |v|/(rω) in the shear direction (Eq. 20–23):
#: the direction is (vjt, vjl)/√(vjt² + vjl² + eps²).
SLIP_SPEED_EPS = 1e-2

__all__ = ["SLIP_SPEED_EPS", "contact_geometry", "stresses", "bottom_forces_scalar", "safe_norm",
           "safe_power",
           "entry_angle", "slice_angles"]


# The guards below clamp instead of selecting: a select after a transcendental costs XLA's CPU
# loops several ns per element (measured), a clamp almost nothing.


def safe_norm(a, b):
    """√(a² + b²), clamped below at √tiny (1.5e-154 in float64, where it is 0) so that the
    gradient is finite (zero) where a = b = 0."""
    sq = a * a + b * b
    return jnp.sqrt(jnp.maximum(sq, jnp.finfo(sq.dtype).tiny))


def safe_power(x, n):
    """x**n for x ≥ 0, with x clamped below at the smallest normal number (so x ≤ 0 gives
    tiny**n, below 1e-150 in float64 for n ≥ 0.5) and finite (zero) gradients there."""
    x = jnp.asarray(x)
    return jnp.exp(n * jnp.log(jnp.maximum(x, jnp.finfo(x.dtype).tiny)))


def entry_angle(sinkage, radius):
    """acos(1 − h/r) for h > 0 (0 where h ≤ 0), with finite gradients everywhere."""
    u = sinkage / radius
    inside = u > 0
    safe = jnp.where(inside, jnp.clip(u, 1e-300, 2.0 - 1e-12), 1.0)
    return jnp.where(inside, jnp.arccos(1.0 - safe), 0.0)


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


def stresses(soil: Soil, wheel: Wheel, theta, local_sinkage, slip, slip_angle, plate_width):
    """Normal and shear stresses (σ, τt, τl) in Pa at wheel angle `theta` [rad] (Eq. 17–25).

    `local_sinkage` is h'(y) of the slice [m]; `plate_width` is lw [m]. Arguments broadcast.
    Outside [θr, θf] of the slice the stresses are zero.
    """
    sigma, shear_per_speed, v_t, v_l = _stress_parts(soil, wheel, theta, local_sinkage, slip,
                                                     slip_angle, plate_width)
    return sigma, shear_per_speed * v_t, shear_per_speed * v_l


def _stress_parts(soil, wheel, theta, local_sinkage, slip, slip_angle, plate_width,
                  mask_outside=True):
    """(σ [Pa], τ/|v| [Pa], v_t, v_l [-]): τt = τ/|v|·v_t and τl = τ/|v|·v_l, with v_l a
    constant of the wheel state (the integrals use it so). `mask_outside` False skips zeroing
    the stresses outside [θr, θf]: for quadrature nodes, which lie inside by construction
    (and carry zero weight where the slice has no contact), the select is wasted time."""
    r = wheel.radius
    theta_f, theta_r, theta_m = slice_angles(soil, wheel, local_sinkage, slip)
    span = theta_m - theta_r
    safe_span = jnp.where(span > 0, span, 1.0)
    rear = theta < theta_m
    theta_eq = jnp.where(rear, theta_f - (theta - theta_r) * (theta_f - theta_m) / safe_span,
                         theta)
    safe_plate = jnp.where(plate_width > 0, plate_width, 1.0)
    modulus = soil.c * soil.kc + soil.rho * soil.gravity * safe_plate * soil.kphi
    # sincos: fusible polynomials, several times faster than XLA's sin and cos (_trig.py).
    sin_f, cos_f = sincos(theta_f)
    sin_t, cos_t = sincos(theta)
    cos_eq = sincos(theta_eq)[1]
    sigma = modulus * safe_power(r / safe_plate, soil.n) * safe_power(cos_eq - cos_f, soil.n)
    # Janosi shear with the Wong–Chiang direction (Eq. 19–25).
    one_minus_s = 1.0 - slip
    tan_b = jnp.tan(slip_angle)
    j_t = r * ((theta_f - theta) - one_minus_s * (sin_f - sin_t))
    j_l = -r * one_minus_s * (theta_f - theta) * tan_b
    j = safe_norm(j_t, j_l)
    tau = (soil.c + sigma * jnp.tan(soil.phi)) * (1.0 - jnp.exp(-j / soil.k))
    v_t = 1.0 - one_minus_s * cos_t
    v_l = -one_minus_s * tan_b
    # Regularised direction: where the slip velocity vanishes (s ≤ 0, β = 0) the Wong–Chiang
    # direction is a sign function, Fy jumps at β = 0 and Fx grows like √(−s) below s = 0, so
    # the equilibrium at ψh = α (s ≈ 0, β = 0) has no smooth root. SLIP_SPEED_EPS (a slip
    # speed of 1 % of rω) smooths it; it changes forces only where |v|/(rω) ≲ 0.05
    # (README, "Deviations from MODEL.md").
    inv_speed = jax.lax.rsqrt(v_t * v_t + v_l * v_l + SLIP_SPEED_EPS**2)
    shear_per_speed = tau * inv_speed
    if mask_outside:
        in_contact = (theta > theta_r) & (theta < theta_f) & (local_sinkage > 0) & \
            (plate_width > 0)
        zero = jnp.zeros_like(sigma)
        sigma = jnp.where(in_contact, sigma, zero)
        shear_per_speed = jnp.where(in_contact, shear_per_speed, zero)
    return sigma, shear_per_speed, v_t, v_l


@jax.jit  # one traced copy for all its uses (see _equilibrium._contact_pair)
def bottom_forces_scalar(soil: Soil, wheel: Wheel, sinkage, slip, slip_angle, contact_angle,
                         quadrature: Quadrature):
    """Bottom forces (Fxb, Fyb, Fzb) [N] for one scalar wheel state (Eq. 10–13).

    Also returns the effective width be [m] and plate dimension lw [m].
    """
    r = wheel.radius
    y_lo, y_hi, plate = contact_geometry(soil, wheel, sinkage, slip, contact_angle)
    y, w_y = map_nodes(quadrature.n_y, y_lo, y_hi)  # (n_y,)
    h = sinkage + y * jnp.tan(contact_angle)
    theta_f, theta_r, theta_m = slice_angles(soil, wheel, h, slip)
    # Three smooth pieces: [θr, 0], [0, θm], [θm, θf]. σ has a kink at θm; at low slip the
    # tangential slip velocity 1 − (1 − s)·cosθ is smallest at θ = 0, where the shear
    # direction ramps sharply, so θ = 0 is a piece boundary too (Gauss nodes cluster there).
    theta, w_theta = map_nodes_piecewise(  # (n_y, 3·n_theta)
        quadrature.n_theta, (theta_r, jnp.zeros_like(theta_r), theta_m, theta_f))
    sigma, shear_per_speed, _, v_l = _stress_parts(soil, wheel, theta, h[:, None], slip,
                                                   slip_angle, plate, mask_outside=False)
    weights = r * w_y[:, None] * w_theta
    # Materialise the two expensive fields once: without the barrier XLA fuses the whole
    # stress computation into each reduction and evaluates it again for each. The rest
    # (sin, cos, v_t) is cheap to recompute, and Fx + i·Fz = Σ w·(τt + i·σ)·e^{iθ} is one
    # complex reduction, so the fields are read twice, not three times.
    sigma, shear_per_speed = jax.lax.optimization_barrier((sigma, shear_per_speed))
    sin_t, cos_t = sincos(theta)
    tau_t = shear_per_speed * (1.0 - (1.0 - slip) * cos_t)
    fx_fz = jnp.sum(weights * (tau_t + 1j * sigma) * (cos_t + 1j * sin_t))
    fy = v_l * jnp.sum(weights * shear_per_speed)
    return jnp.stack([jnp.real(fx_fz), fy, jnp.imag(fx_fz)]), y_hi - y_lo, plate
