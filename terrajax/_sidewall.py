"""Earth pressure on the wheel's sidewalls: Reece's trial wedge (Eq. 26–31, MODEL.md).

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
and the cohesion/adhesion limits of MODEL.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Soil, as_float_array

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
    wall, surf = wall_angle, surface_angle
    cos_w = jnp.cos(wall)
    sin_gap = jnp.sin(mu - surf)  # > 0 on the admissible interval
    psi = mu + sign * phi
    denom = jnp.cos(psi - wall + sign * delta)
    wall_len = 1.0 / cos_w  # per unit H
    plane_len = jnp.cos(wall - surf) / (cos_w * sin_gap)  # per unit H
    area = 0.5 * jnp.cos(wall - surf) * jnp.cos(mu - wall) / (cos_w**2 * sin_gap)
    pile_ratio = jnp.cos(mu - wall) * jnp.sin(surf + phi) / (jnp.cos(wall + phi) * sin_gap)
    area = area * (1.0 + pile * pile_ratio)
    n_rho = area * jnp.sin(psi) / denom
    n_c = sign * jnp.cos(phi) * plane_len / denom
    n_ca = sign * jnp.sin(psi - wall) * wall_len / denom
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
    return (jnp.sin(phi + delta) * jnp.sin(phi + surface_angle)
            / (jnp.cos(delta - wall_angle) * jnp.cos(wall_angle - surface_angle)))


def _saturated_delta(wall, surf, phi, delta):
    """δ, lowered where needed so that the passive wedge's validity stays ≤ VALIDITY_LIMIT.

    Solves sin(φ + δ)/cos(δ − θw) = L·cos(θw − β)/sin(φ + β) for δ. Beyond the limit the planar
    passive wedge diverges; this keeps the model finite (the face is flagged by the caller).
    """
    target = VALIDITY_LIMIT * jnp.cos(wall - surf) / jnp.sin(phi + surf)
    delta_limit = jnp.arctan2(target * jnp.cos(wall) - jnp.sin(phi),
                              jnp.cos(phi) - target * jnp.sin(wall))
    exceeded = wedge_validity(wall, surf, phi, delta) > VALIDITY_LIMIT
    return jnp.where(exceeded, jnp.clip(delta_limit, 0.0, delta), delta)


def _face_delta(wall, surf, soil, sign):
    """The wall friction angle the face uses: saturated on a passive face (see above)."""
    return jnp.where(sign > 0, _saturated_delta(wall, surf, soil.phi, soil.delta), soil.delta)


def _objective(mu, depth, wall, surf, soil, delta, sign, pile):
    """sign·P at failure-plane angle `mu`: minimised for passive, maximised P for active."""
    n_rho, n_c, n_ca = wedge_factors(mu, wall, surf, soil.phi, delta, sign, pile)
    total = soil.rho * soil.gravity * depth**2 * n_rho + depth * (soil.c * n_c + soil.ca * n_ca)
    return sign * total


def _optimal_resistance(depth, wall, surf, soil, sign, pile, n_mu, n_refine):
    """Resistance P [N/m] at the optimal µ for depths `depth` (shape (m,)) of one face.

    `wall`, `surf`, `sign`, `pile` and the soil are scalars shared by the face. A grid search
    over the admissible interval, a parabolic step and `n_refine` parabolic polishing steps on
    finer stencils (kept inside the grid bracket) find µ* per depth without gradients; P is
    then evaluated at the fixed µ*, so
    gradients follow the envelope theorem. Returns (P, mu_star, degenerate).
    """
    sg = jax.lax.stop_gradient
    depth_sg, wall_sg, surf_sg = sg(depth), sg(wall), sg(surf)
    soil_sg = jax.tree_util.tree_map(sg, soil)
    delta_eff = _face_delta(wall_sg, surf_sg, soil_sg, sign)  # once per face, not per µ
    lo, hi, degenerate = _mu_interval(wall_sg, surf_sg, soil_sg.phi, delta_eff, sign)
    step = (hi - lo) / n_mu
    grid = lo + step * (jnp.arange(n_mu) + 0.5)

    def search_objective(mu, h):
        return _objective(mu, h, wall_sg, surf_sg, soil_sg, delta_eff, sign, pile)

    values = search_objective(grid[None, :], depth_sg[:, None])
    best = jnp.clip(jnp.argmin(values, axis=1), 1, n_mu - 2)
    f_prev, f_mid, f_next = (jnp.take_along_axis(values, (best + k)[:, None], axis=1)[:, 0]
                             for k in (-1, 0, 1))
    curvature = f_prev - 2.0 * f_mid + f_next
    convex = curvature > 0
    shift = jnp.where(convex, 0.5 * (f_prev - f_next) / jnp.where(convex, curvature, 1.0), 0.0)
    centre = grid[best]
    mu = centre + jnp.clip(shift, -1.0, 1.0) * step
    bracket_lo, bracket_hi = centre - step, centre + step

    # Polish: parabolic steps on ever finer three-point stencils (no nested autodiff, so the
    # compiled model stays small); each shrinks the µ error by about the stencil ratio cubed.
    spacing = step
    for _ in range(n_refine):
        spacing = 0.25 * spacing
        f_lo = search_objective(mu - spacing, depth_sg)
        f_0 = search_objective(mu, depth_sg)
        f_hi = search_objective(mu + spacing, depth_sg)
        curvature = f_lo - 2.0 * f_0 + f_hi
        convex = curvature > 0
        shift = jnp.where(convex, 0.5 * (f_lo - f_hi) / jnp.where(convex, curvature, 1.0), 0.0)
        mu = jnp.clip(mu + jnp.clip(shift, -2.0, 2.0) * spacing, bracket_lo, bracket_hi)
    mu = sg(mu)
    resistance = sign * _objective(mu, depth, wall, surf, soil,
                                   _face_delta(wall, surf, soil, sign), sign, pile)
    # Active pressure never pulls on the wall (cohesion can make the formula negative).
    resistance = jnp.where(sign > 0, resistance, jnp.maximum(resistance, 0.0))
    return resistance, mu, degenerate


def wall_resistance(depth, wall_angle, surface_angle, soil: Soil, *, passive: bool = True,
                    pile: bool = False, n_mu: int = 64, n_refine: int = 3):
    """Earth resistance on a plane wall, N per metre of wall (Reece, Eq. 26–29, MODEL.md).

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
        hold µ* fixed (envelope theorem).
    """
    if pile and not passive:
        raise ValueError("pile=True applies to passive resistance only (the bulldozed pile).")
    depth, wall_angle, surface_angle = jnp.broadcast_arrays(
        as_float_array(depth), as_float_array(wall_angle), as_float_array(surface_angle))
    shape = depth.shape
    sign = 1.0 if passive else -1.0

    def one(h, w, a):
        p, _, _ = _optimal_resistance(h[None], w, a, soil, sign, float(pile), n_mu, n_refine)
        return p[0]

    flat = jax.vmap(one)(depth.ravel(), wall_angle.ravel(), surface_angle.ravel())
    return flat.reshape(shape)
