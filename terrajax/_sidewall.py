"""Earth pressure on the wheel's sidewalls: Reece's trial wedge (Eq. 26–31, docs/model.md).

One planar trial wedge gives all three factors of Reece's equation
`P = ρ·g·H²·Nρ + c·H·Nc + ca·H·Nca` (N per metre of wall, `H` the vertical height of the
loaded face). The wall's back face leans `wall_angle` from vertical (positive when it leans away
from the loaded soil), the soil surface rises at `surface_angle` away from the wall, the failure
plane leaves the wall's foot at µ from horizontal. With `sign = +1` (passive: the wall pushes the
wedge up the failure plane) or `sign = −1` (active), the force balance of the wedge gives, with
ψ = µ + sign·φ,

    P·cos(ψ − θw + sign·δ) = W·sinψ + sign·(c·Lf·cosφ + ca·Lw·sin(ψ − θw)),

where `W` is the wedge weight (plus the bulldozed pile on the passive face), `Lf` the failure
plane's length and `Lw` the wall's. `P` is the wall-normal force divided by cos δ. Passive
resistance is the minimum over admissible µ, active the maximum; gradients follow the envelope
theorem (µ* is held fixed).

Checked in `tests/test_sidewall.py` against Coulomb's closed-form Ka/Kp, the printed pile factor
and the cohesion/adhesion limits of docs/model.md.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ._errors import InputError
from ._fusion import materialise
from ._params import Soil, as_float_array
from ._trig import sincos, sincos_half_turn
from ._typing import ArrayLike

__all__ = ["wall_resistance", "wedge_factors", "wedge_validity", "VALIDITY_LIMIT"]

#: Passive-wedge validity limit: the face is flagged when the square-root argument of Coulomb's
#: Kp, sin(φ+δ)·sin(φ+β)/(cos(δ−θ)·cos(θ−β)), exceeds this (Kp is then above ~400·Kp(0)).
VALIDITY_LIMIT = 0.9

_HALF_PI = jnp.pi / 2
_MIN_WIDTH = 1e-3  # rad: the admissible µ interval never shrinks below this (stays finite)


def wedge_factors(mu, wall_angle, surface_angle, phi, delta, sign, pile):
    """Reece's factors (Nρ, Nc, Nca) of one trial wedge at failure-plane angle `mu`.

    All angles in rad, broadcasting. `sign` is +1 (passive) or −1 (active); `pile` (0 or 1)
    adds the weight of the bulldozed pile (the triangle between the wall, the surface and a line
    at the repose angle φ rising from the failure plane's exit back to the wall).
    Returns dimensionless factors: `P = ρ·g·H²·Nρ + c·H·Nc + ca·H·Nca`.
    """
    face = _WedgeFace.of(wall_angle, surface_angle, phi, delta, sign, pile)
    sin_mu, cos_mu = sincos(mu)
    return face.factors(cos_mu, sin_mu)


def _turn(angle):
    """(cos a, sin a) of an angle a [rad] (`_trig.sincos`, fusible)."""
    sin_a, cos_a = sincos(angle)
    return cos_a, sin_a


def _plus(a, b):
    """The turn of the angle a + b from the turns (cos, sin) of a and b."""
    return a[0] * b[0] - a[1] * b[1], a[1] * b[0] + a[0] * b[1]


def _minus(a, b):
    """The turn of the angle a − b from the turns (cos, sin) of a and b."""
    return a[0] * b[0] + a[1] * b[1], a[1] * b[0] - a[0] * b[1]


class _Turns:
    """(cos, sin) of a face's wall angle, surface angle and the soil's φ, and of wall −
    surface: every other angle of the wedge and of the validity is a sum of these and δ, so
    a face costs three fusible sines and cosines instead of some twenty library calls."""

    def __init__(self, wall, surf, phi):
        self.wall, self.surf, self.phi = wall, surf, phi
        self.wall_surf = _minus(wall, surf)

    @classmethod
    def of(cls, wall, surf, phi):
        return cls(_turn(wall), _turn(surf), _turn(phi))

    def validity(self, delta):
        """`wedge_validity` with the wall friction's turn `delta` = (cos δ, sin δ)."""
        return (_plus(self.phi, delta)[1] * _plus(self.phi, self.surf)[1]
                / (_minus(delta, self.wall)[0] * self.wall_surf[0]))


class _WedgeFace:
    """The µ-independent part of `wedge_factors` for one face.

    Every angle of the wedge is µ plus a constant of the face (µ − β, µ − θw, µ + sign·φ,
    ...), so by the angle-addition formulas the factors at any µ need only cos µ and sin µ:
    the grid search and the polishing stencils (µ ± h from cos h, sin h) then cost two
    transcendentals per trial µ instead of five.
    """

    def __init__(self, cos_wall, cos_wall_surf, sin_phi_signed, cos_phi, pile_coefficient,
                 gap, denom, lever, wall_lever, sign):
        self.cos_wall, self.cos_wall_surf = cos_wall, cos_wall_surf
        self.sin_phi_signed, self.cos_phi = sin_phi_signed, cos_phi
        self.pile_coefficient, self.sign = pile_coefficient, sign
        # (cos a, sin a) of the offsets a: sin(µ − β), cos(µ + sign·(φ + δ) − θw),
        # cos(µ − θw), sin(µ + sign·φ − θw)
        self.gap, self.denom, self.lever, self.wall_lever = gap, denom, lever, wall_lever

    def _fields(self):
        return (self.cos_wall, self.cos_wall_surf, self.sin_phi_signed, self.cos_phi,
                self.pile_coefficient, self.gap, self.denom, self.lever, self.wall_lever,
                self.sign)

    def materialised(self):
        """The same face with its constants computed once (`_fusion.materialise`): XLA
        otherwise fuses their computation (cos, sin, divisions of the face angles) into
        every trial wedge's loop and evaluates it again for each depth and µ."""
        return _WedgeFace(*materialise(self._fields()))

    @classmethod
    def of(cls, wall, surf, phi, delta, sign, pile):
        return cls.of_turns(_Turns.of(wall, surf, phi), _turn(delta), sign, pile)

    @classmethod
    def of_turns(cls, turns, delta, sign, pile):
        """The face of `_Turns` `turns`, the face's wall friction angle as a turn
        `delta` = (cos δ, sin δ), `sign` and `pile`."""
        wall, surf, phi = turns.wall, turns.surf, turns.phi
        phi_signed = (phi[0], sign * phi[1])  # sign·φ
        friction = _plus(phi, delta)  # φ + δ
        friction_signed = (friction[0], sign * friction[1])
        pile_coefficient = pile * _plus(surf, phi)[1] / _plus(wall, phi)[0]
        return cls(wall[0], turns.wall_surf[0], phi_signed[1], phi[0], pile_coefficient, surf,
                   _minus(friction_signed, wall), wall, _minus(phi_signed, wall), sign)

    def factors(self, cos_mu, sin_mu):
        """(Nρ, Nc, Nca) at the µ whose cosine and sine are given (broadcasting)."""
        sin_gap = sin_mu * self.gap[0] - cos_mu * self.gap[1]  # sin(µ − β) > 0
        denom = cos_mu * self.denom[0] - sin_mu * self.denom[1]  # cos(ψ − θw + sign·δ)
        cos_mu_wall = cos_mu * self.lever[0] + sin_mu * self.lever[1]  # cos(µ − θw)
        sin_psi = sin_mu * self.cos_phi + cos_mu * self.sin_phi_signed  # sin ψ, ψ = µ + sign·φ
        sin_psi_wall = sin_mu * self.wall_lever[0] + cos_mu * self.wall_lever[1]  # sin(ψ − θw)
        inv_gap, inv_denom = 1.0 / sin_gap, 1.0 / denom
        plane_len = self.cos_wall_surf * inv_gap / self.cos_wall  # per unit H
        area = 0.5 * self.cos_wall_surf * cos_mu_wall * inv_gap / self.cos_wall**2
        area = area * (1.0 + self.pile_coefficient * cos_mu_wall * inv_gap)
        n_rho = area * sin_psi * inv_denom
        n_c = self.sign * self.cos_phi * plane_len * inv_denom
        n_ca = self.sign * sin_psi_wall * inv_denom / self.cos_wall
        return n_rho, n_c, n_ca


def _mu_interval(wall, surf, phi, delta, sign):
    """Admissible failure-plane angles (lo, hi) and whether the interval had to be widened.

    Passive: above the surface and below the wall, with cos(µ + φ − θw + δ) > 0 (the force
    balance's denominator; beyond it the wedge cannot be pushed). Active: above the surface,
    below the wall, with cos(µ − φ − θw − δ) > 0.
    """
    below_wall = _HALF_PI + jnp.minimum(wall, 0.0)
    hi_passive = jnp.minimum(below_wall, _HALF_PI - phi - delta + wall)
    lo_active = jnp.maximum(surf, -_HALF_PI + phi + wall + delta)
    passive = sign > 0
    lo = jnp.where(passive, surf, lo_active)
    hi = jnp.where(passive, hi_passive, below_wall)
    degenerate = hi - lo < _MIN_WIDTH
    hi = jnp.maximum(hi, lo + _MIN_WIDTH)
    return lo, hi, degenerate


def wedge_validity(wall_angle, surface_angle, phi, delta):
    """The square-root argument of Coulomb's Kp: the passive wedge is unbounded as it nears 1."""
    return _Turns.of(wall_angle, surface_angle, phi).validity(_turn(delta))


def _saturated_delta(turns, validity, delta):
    """δ, lowered where needed so that the passive wedge's validity stays ≤ VALIDITY_LIMIT.

    Solves sin(φ + δ)/cos(δ − θw) = L·cos(θw − β)/sin(φ + β) for δ. Beyond the limit the planar
    passive wedge diverges; this keeps the model finite (the face is flagged by the caller).
    `turns` are the face's `_Turns`, `validity` its `wedge_validity` at δ.
    """
    target = VALIDITY_LIMIT * turns.wall_surf[0] / _plus(turns.phi, turns.surf)[1]
    delta_limit = jnp.arctan2(target * turns.wall[0] - turns.phi[1],
                              turns.phi[0] - target * turns.wall[1])
    return jnp.where(validity > VALIDITY_LIMIT, jnp.clip(delta_limit, 0.0, delta), delta)


def _objective(face, cos_mu, sin_mu, depth, soil):
    """sign·P at the failure-plane angle of (cos µ, sin µ): minimised for passive, maximised
    P for active."""
    n_rho, n_c, n_ca = face.factors(cos_mu, sin_mu)
    total = soil.rho * soil.gravity * depth**2 * n_rho + depth * (soil.c * n_c + soil.ca * n_ca)
    return face.sign * total


def optimal_resistance(depth, wall, surf, soil, sign, pile, n_mu, n_refine):
    """Resistance P [N/m] at the optimal µ for depths `depth` (shape F + (m,)) of faces F.

    `wall`, `surf`, `sign` and `pile` have the faces' shape F (() for one face) and the soil
    is shared. A grid search over the admissible interval, a parabolic step and `n_refine`
    parabolic polishing steps on finer stencils (kept inside the grid bracket) find µ* per
    depth without gradients; P is then evaluated at the fixed µ*, so gradients follow the
    envelope theorem. Returns (P, mu_star, degenerate, validity) of shapes F + (m,), F + (m,),
    F and F, the validity the face's `wedge_validity` at the soil's δ.
    """
    sg = jax.lax.stop_gradient
    dtype = jnp.result_type(depth, wall, surf)
    sign, pile = jnp.asarray(sign, dtype), jnp.asarray(pile, dtype)
    # The turns in memory once: XLA would otherwise evaluate their polynomials again in
    # each of the loops that computes one of the face's constants from them.
    turns = _Turns(*materialise((_turn(wall), _turn(surf))), _turn(soil.phi))
    validity = turns.validity(_turn(soil.delta))
    # A passive face's δ is saturated at the validity limit (once per face, not per µ).
    delta = jnp.where(sign > 0, _saturated_delta(turns, validity, soil.delta), soil.delta)

    # The faces' constants with a trailing axis, along which they meet the trial angles
    # and the depths (faces as array axes: XLA keeps one layout for the whole search).
    def trailing(x):
        return x[..., None]

    def trailing_turn(turn):
        return trailing(turn[0]), trailing(turn[1])

    face = _WedgeFace.of_turns(
        _Turns(trailing_turn(turns.wall), trailing_turn(turns.surf), turns.phi),
        trailing_turn(_turn(delta)), trailing(sign), trailing(pile)).materialised()
    depth_sg, soil_sg = sg(depth), jax.tree_util.tree_map(sg, soil)
    face_sg = _WedgeFace(*jax.tree_util.tree_map(sg, face._fields()))
    lo, hi, degenerate = _mu_interval(sg(wall), sg(surf), soil_sg.phi, sg(delta), sign)
    lo, step = trailing(lo), trailing((hi - lo) / n_mu)
    grid = lo + step * (jnp.arange(n_mu) + 0.5)  # F + (n_mu,)

    def search_objective(cos_mu, sin_mu, h):
        return _objective(face_sg, cos_mu, sin_mu, h, soil_sg)

    # The factors do not depend on the depth: evaluate them once per face on the grid, and
    # the objective of every depth from them (a few flops per depth and µ).
    # The trial angles lie within ±π/2 (the admissible interval, the stencils a little
    # beyond it): their turns need no range reduction (`sincos_half_turn`).
    sin_grid, cos_grid = materialise(sincos_half_turn(grid))  # once, not in each factor's loop
    n_rho, n_c, n_ca = face_sg.factors(cos_grid, sin_grid)  # F + (n_mu,)
    weight_term = soil_sg.rho * soil_sg.gravity * n_rho
    strength_term = soil_sg.c * n_c + soil_sg.ca * n_ca
    weight_term, strength_term, lo, step, depth_sg = materialise(
        (weight_term, strength_term, lo, step, depth_sg))
    depth_col = depth_sg[..., None]
    values = trailing(trailing(sign)) * depth_col * (
        depth_col * weight_term[..., None, :] + strength_term[..., None, :])  # F + (m, n_mu)
    best = jnp.clip(jnp.argmin(values, axis=-1), 1, n_mu - 2)
    f_prev, f_mid, f_next = (jnp.take_along_axis(values, (best + k)[..., None], axis=-1)[..., 0]
                             for k in (-1, 0, 1))
    curvature = f_prev - 2.0 * f_mid + f_next
    convex = curvature > 0
    shift = jnp.where(convex, 0.5 * (f_prev - f_next) / jnp.where(convex, curvature, 1.0), 0.0)
    centre = lo + step * (best + 0.5)  # the grid's point `best`
    mu = centre + jnp.clip(shift, -1.0, 1.0) * step
    bracket_lo, bracket_hi = centre - step, centre + step

    # Polish: parabolic steps on ever finer three-point stencils (no nested autodiff, so the
    # compiled model stays small); each shrinks the µ error by about the stencil ratio cubed.
    # The stencil's outer points come from cos µ, sin µ by angle addition.
    # The stencils' spacings step/4, step/16, ... and their turns, all at once.
    spacings = step[..., None] * 0.25 ** jnp.arange(1, n_refine + 1, dtype=step.dtype)
    turns_h = materialise(sincos_half_turn(spacings))
    for k in range(n_refine):
        spacing, sin_h, cos_h = spacings[..., k], turns_h[0][..., k], turns_h[1][..., k]
        sin_mu, cos_mu = sincos_half_turn(mu)
        f_lo = search_objective(cos_mu * cos_h + sin_mu * sin_h, sin_mu * cos_h - cos_mu * sin_h,
                                depth_sg)
        f_0 = search_objective(cos_mu, sin_mu, depth_sg)
        f_hi = search_objective(cos_mu * cos_h - sin_mu * sin_h, sin_mu * cos_h + cos_mu * sin_h,
                                depth_sg)
        curvature = f_lo - 2.0 * f_0 + f_hi
        convex = curvature > 0
        shift = jnp.where(convex, 0.5 * (f_lo - f_hi) / jnp.where(convex, curvature, 1.0), 0.0)
        mu = jnp.clip(mu + jnp.clip(shift, -2.0, 2.0) * spacing, bracket_lo, bracket_hi)
    mu = sg(mu)
    sin_mu, cos_mu = sincos(mu)
    resistance = trailing(sign) * _objective(face, cos_mu, sin_mu, depth, soil)
    # Active pressure never pulls on the wall (cohesion can make the formula negative).
    resistance = jnp.where(trailing(sign) > 0, resistance, jnp.maximum(resistance, 0.0))
    return resistance, mu, degenerate, validity


def wall_resistance(depth: ArrayLike, wall_angle: ArrayLike, surface_angle: ArrayLike, soil: Soil,
                    *, passive: bool = True, pile: bool = False, n_mu: int = 64, n_refine: int = 3):
    """Earth resistance on a plane wall, N per metre of wall (Reece, Eq. 26–29, docs/model.md).

    Args:
        depth: vertical depth H of the wall's lowest point below the surface [m], shape S.
        wall_angle: back-face angle from vertical [rad], positive when the face leans away from
            the loaded soil, broadcast with `depth`.
        surface_angle: inclination of the soil surface [rad], positive when it rises away from
            the wall, broadcast with `depth`.
        soil: the soil (scalar fields): uses `phi`, `delta`, `c`, `ca`, `rho`, `gravity`.
        passive: True for passive resistance (minimum over µ), False for active (maximum, ≥ 0).
        pile: add the weight of the bulldozed pile (passive face of a sideslipping wheel).
        n_mu, n_refine: µ grid size and Newton polishing steps.

    Returns:
        The resultant P [N/m] (wall-normal force / cos δ), shape S. µ* is found on the admissible
        interval (above the surface, below the wall, and below π/2 − φ for passive); gradients
        hold µ* fixed (envelope theorem). NaN for a passive face without an admissible failure
        plane (surface angle + φ + δ − wall angle ≥ π/2, δ the face's saturated friction).
    """
    if pile and not passive:
        raise InputError("pile=True applies to passive resistance only (the bulldozed pile).")
    depth, wall_angle, surface_angle = jnp.broadcast_arrays(
        as_float_array(depth), as_float_array(wall_angle), as_float_array(surface_angle))
    shape = depth.shape
    flat = _resistance_batch(depth.ravel(), wall_angle.ravel(), surface_angle.ravel(), soil,
                             1.0 if passive else -1.0, float(pile), n_mu, n_refine)
    return flat.reshape(shape)


@functools.partial(jax.jit, static_argnames=("sign", "pile", "n_mu", "n_refine"))
def _resistance_batch(depth, wall, surf, soil, sign, pile, n_mu, n_refine):
    """`wall_resistance` of flat batches (compiled once per shape: called eagerly, the µ
    search ran op by op)."""
    def one(h, w, a):
        p, _, degenerate, _ = optimal_resistance(h[None], w, a, soil, sign, pile, n_mu,
                                                 n_refine)
        # A passive face with no admissible failure plane (the surface rises past the limit
        # plane µ = π/2 − φ − δ + θw) has no finite resistance: NaN, not a number that looks
        # like one. (The wheel model uses the widened interval and flags it `wall_valid`.)
        return jnp.where(degenerate & (sign > 0), jnp.nan, p[0])

    return jax.vmap(one)(depth, wall, surf)
