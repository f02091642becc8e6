"""Sine, cosine, the logarithm, 1/√x and an arc cosine in forms that XLA fuses and vectorises.

On the CPU, XLA lowers `jnp.sin` and `jnp.cos` to scalar library calls (about 5–7 ns per
float64 element on the benchmark machine, against 0.7 ns for `jnp.exp`), and the wheel model
evaluates three of them at every quadrature node. `sincos` does the same job with a
Cody–Waite reduction to |r| ≤ π/4 and Taylor polynomials (truncation below 5e-17), which
fuse into the surrounding loop: about 1 ns per element for both, agreeing with `jnp.sin` and
`jnp.cos` to a few ulp (tests/test_trig.py). Derivatives are exact by construction
(d sin = cos, d cos = −sin, through `jax.custom_jvp`). The timings are XLA:CPU's of jax
0.10.2 (`pyproject.toml` bounds jax to the releases measured); the values hold on any.
`log` does the same for the natural logarithm of positive numbers (fdlibm's reduction to
[√½, √2) and its polynomial, within 1 ulp): about 1.5 ns per float64 element against 3–5 ns
for `jnp.log` (in float32 it is `jnp.log`, which XLA vectorises). `inverse_sqrt` is 1/√x as
√x/x: XLA rewrites 1/√x into its rsqrt, which on the CPU costs three times a square root and
a division in float64, six times in float32; its derivative −y³/2 comes from the value y,
three products per tangent instead of the quotient rule's divisions. `acos_one_minus` is
acos(1 − u) from u itself (fdlibm's asin rational and the half-angle identities, within
1.1 ulp): about 4 ns per float64 element against 24 ns for `jnp.arccos`, an `atan2` call,
and 1 − u is never rounded where it matters (a shallow sinkage). `rotated_sums` is the
contact's Fx, Fz sum as one complex product, which XLA:CPU reduces in one loop instead of
two. With `TERRAJAX_PLAIN=1` (`_fusion.PLAIN`) every function here is its plain `jnp` form.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._fusion import PLAIN

__all__ = ["sincos", "sin", "cos", "sincos_half_turn", "cos_half_turn", "log", "inverse_sqrt",
           "acos_one_minus", "rotated_sums"]

# π/2 split in two, so that x − k·π/2 stays accurate (k·_PIO2_HI is exact for |k| ≤ 2).
_PIO2_HI = float(np.float64(np.pi / 2))
_PIO2_LO = 6.123233995736766e-17
_PIO2_HI_32 = float(np.float32(np.pi / 2))
_PIO2_LO_32 = float(np.pi / 2 - np.float64(np.float32(np.pi / 2)))
_SIN = tuple((-1) ** j / math.factorial(2 * j + 1) for j in range(8))  # r, r³, ..., r¹⁵
_COS = tuple((-1) ** j / math.factorial(2 * j) for j in range(9))  # 1, r², ..., r¹⁶


def _horner(coefficients, r2):
    acc = coefficients[-1]
    for c in coefficients[-2::-1]:
        acc = acc * r2 + c
    return acc


@jax.custom_jvp
def _sincos(x):
    """(sin x, cos x) for a real array x [rad], as fusible polynomials."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float32:
        hi, lo = _PIO2_HI_32, _PIO2_LO_32
    else:
        hi, lo = _PIO2_HI, _PIO2_LO
    k = jnp.round(x * (2.0 / math.pi))
    r = (x - k * hi) - k * lo
    r2 = r * r
    s = r * _horner(_SIN, r2)
    c = _horner(_COS, r2)
    quadrant = jnp.bitwise_and(k.astype(jnp.int32), 3)
    # x = k·π/2 + r: rotate (sin r, cos r) by k quarter turns.
    sin_x = jnp.where(quadrant == 0, s, jnp.where(quadrant == 1, c,
                                                  jnp.where(quadrant == 2, -s, -c)))
    cos_x = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s,
                                                  jnp.where(quadrant == 2, -c, s)))
    return sin_x, cos_x


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos(x)
    return (s, c), (c * dx, -s * dx)


def _plain_sincos(x):
    """(jnp.sin x, jnp.cos x): the plain path (`PLAIN`)."""
    return jnp.sin(x), jnp.cos(x)


#: (sin x, cos x) [rad]. Jitted, so that a model tracing it many times (and transforming it:
#: jvp, vmap) handles one cached equation per use instead of the polynomials' forty (XLA
#: inlines it when compiling).
sincos: Callable[[Any], tuple[Any, Any]] = _plain_sincos if PLAIN else jax.jit(_sincos)


def sin(x):
    """sin x [rad] through `sincos` (fusible)."""
    return sincos(x)[0]


def cos(x):
    """cos x [rad] through `sincos` (fusible)."""
    return sincos(x)[1]


# Wheel angles lie in [−π, π] (entry_angle ≤ π; in the model's domain within ±π/2). There the
# quarter angle needs no range reduction: two polynomials at x/4 and two double-angle steps
# give sin x and cos x without the quadrant selects (absolute error ≤ 4e-16).


@jax.custom_jvp
def _sincos_half_turn(x):
    quarter = 0.25 * jnp.asarray(x)
    q2 = quarter * quarter
    s4, c4 = quarter * _horner(_SIN, q2), _horner(_COS, q2)
    s2, c2 = 2.0 * s4 * c4, 1.0 - 2.0 * s4 * s4
    return 2.0 * s2 * c2, 2.0 * c2 * c2 - 1.0


@_sincos_half_turn.defjvp
def _sincos_half_turn_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_half_turn(x)
    return (s, c), (c * dx, -s * dx)


@jax.custom_jvp
def _cos_half_turn(x):
    quarter = 0.25 * jnp.asarray(x)
    s4 = quarter * _horner(_SIN, quarter * quarter)
    c2 = 1.0 - 2.0 * s4 * s4
    return 2.0 * c2 * c2 - 1.0


@_cos_half_turn.defjvp
def _cos_half_turn_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_half_turn(x)
    return c, -s * dx


#: (sin x, cos x) for |x| ≤ π [rad], cheaper than `sincos` (no range reduction).
sincos_half_turn: Callable[[Any], tuple[Any, Any]] = (_plain_sincos if PLAIN else
                                                      jax.jit(_sincos_half_turn))
#: cos x for |x| ≤ π [rad]: one polynomial and three double-angle steps.
cos_half_turn: Callable[[Any], Any] = jnp.cos if PLAIN else jax.jit(_cos_half_turn)


# fdlibm's e_log.c: log(1 + f) = f − f²/2 + s·(f²/2 + R(s²)), s = f/(2 + f), for the
# mantissa 1 + f in [√½, √2); R's coefficients Lg1…Lg7 (error below 1 ulp in float64).
_LOG_R = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
          2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
          1.479819860511658591e-01)
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10


@jax.custom_jvp
def _log(x):
    """Natural logarithm of positive normal numbers x (a NaN stays NaN)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.log(x)  # XLA:CPU's float32 log is vectorised already
    bits = jax.lax.bitcast_convert_type(x, jnp.int64)
    # The exponent k and mantissa m ∈ [√½, √2) of x = 2^k·m: offsetting the bits by those of
    # √½ (0x3fe6a09e667f3bcd) before the shift rounds k so that m lands in that interval.
    offset = 0x3FE6A09E667F3BCD - 0x3FF0000000000000
    shifted = bits - offset
    exponent = (shifted >> 52) - 1023
    m_bits = (shifted & ((1 << 52) - 1)) + offset + (1023 << 52)
    f = jax.lax.bitcast_convert_type(m_bits, jnp.float64) - 1.0
    k = exponent.astype(x.dtype)
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (_LOG_R[0] + w * (_LOG_R[2] + w * (_LOG_R[4] + w * _LOG_R[6]))) + \
        w * (_LOG_R[1] + w * (_LOG_R[3] + w * _LOG_R[5]))
    half_f2 = 0.5 * f * f
    result = k * _LN2_HI - ((half_f2 - (s * (half_f2 + r) + k * _LN2_LO)) - f)
    return jnp.where(x == x, result, x)  # NaN in, NaN out


@_log.defjvp
def _log_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _log(x), dx / x


#: log x for positive normal x (below the smallest normal number, and for 0, ∞ or negative x,
#: the value is meaningless: callers clamp first).
log: Callable[[Any], Any] = jnp.log if PLAIN else jax.jit(_log)


# fdlibm's e_asin.c: asin x = x + x·R(x²) for |x| ≤ 0.5, R(z) = z·P(z)/Q(z) (error below 1 ulp
# in float64); acos(1 − u) comes from it by the half-angle identities below.
_ASIN_P = (1.66666666666666657415e-01, -3.25565818622400915405e-01, 2.01212532134862925881e-01,
           -4.00555345006794114027e-02, 7.91534994289814532176e-04, 3.47933107596021167570e-05)
_ASIN_Q = (1.0, -2.40339491173441421878e+00, 2.02094576023350569471e+00,
           -6.88283971605453293030e-01, 7.70381505559019352791e-02)


@jax.custom_jvp
def _acos_one_minus(u):
    """acos(1 − u) for u ∈ [0, 2], from u itself (1 − u is not rounded where it matters)."""
    u = jnp.asarray(u)
    near_one = u < 0.5  # acos x = 2·asin √((1 − x)/2) = 2·asin √(u/2)
    near_minus_one = u > 1.5  # acos x = π − 2·asin √((1 + x)/2) = π − 2·asin √(1 − u/2)
    x = 1.0 - u  # exact (Sterbenz) where it is used, |x| ≤ 0.5: acos x = π/2 − asin x
    z = jnp.where(near_one, 0.5 * u, jnp.where(near_minus_one, 1.0 - 0.5 * u, x * x))
    r = z * _horner(_ASIN_P, z) / _horner(_ASIN_Q, z)
    s = jnp.sqrt(z)
    middle = _PIO2_HI - (x - (_PIO2_LO - x * r))
    return jnp.where(near_one, 2.0 * (s + s * r),
                     jnp.where(near_minus_one, 2.0 * _PIO2_HI - 2.0 * (s + (r * s - _PIO2_LO)),
                               middle))


@_acos_one_minus.defjvp
def _acos_one_minus_jvp(primals, tangents):
    (u,), (du,) = primals, tangents
    return _acos_one_minus(u), du * _inverse_sqrt(u * (2.0 - u))


def _plain_acos_one_minus(u):
    return jnp.arccos(1.0 - u)


#: acos(1 − u) [rad] for u ∈ [0, 2] (within 1.1 ulp of the exact value in float64); its
#: derivative 1/√(u(2 − u)) is infinite at u = 0 and u = 2, so callers keep u inside.
acos_one_minus: Callable[[Any], Any] = (_plain_acos_one_minus if PLAIN
                                        else jax.jit(_acos_one_minus))


@jax.custom_jvp
def _inverse_sqrt(x):
    x = jnp.asarray(x)
    return jnp.sqrt(x) / x


@_inverse_sqrt.defjvp
def _inverse_sqrt_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = _inverse_sqrt(x)
    return y, -0.5 * y * y * y * dx


#: 1/√x for x > 0, without XLA's rsqrt in the value or the derivative.
inverse_sqrt: Callable[[Any], Any] = jax.lax.rsqrt if PLAIN else jax.jit(_inverse_sqrt)


def rotated_sums(weights, tangential, normal, cos_t, sin_t):
    """(Σ w·(τ·cos θ − σ·sin θ), Σ w·(τ·sin θ + σ·cos θ)): a contact's Fx and Fz from its
    nodes' weights, shear τ and normal stress σ (any common shape), as the real and
    imaginary parts of Σ w·(τ + iσ)·(cos θ + i·sin θ)."""
    if PLAIN:
        return (jnp.sum(weights * (tangential * cos_t - normal * sin_t)),
                jnp.sum(weights * (tangential * sin_t + normal * cos_t)))
    both = jnp.sum(weights * (tangential + 1j * normal) * (cos_t + 1j * sin_t))
    return jnp.real(both), jnp.imag(both)
