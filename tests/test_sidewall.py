"""Sidewall earth pressure against closed-form theory (docs/model.md, Eq. 26-29)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import terrajax as tj
from terrajax._sidewall import wedge_factors, wedge_validity

PHI = math.radians(38.0)


def coulomb_ka(phi, delta, wall, surf):
    root = math.sqrt(math.sin(phi + delta) * math.sin(phi - surf)
                     / (math.cos(delta + wall) * math.cos(wall - surf)))
    return math.cos(phi - wall) ** 2 / (
        math.cos(wall) ** 2 * math.cos(delta + wall) * (1 + root) ** 2)


def coulomb_kp(phi, delta, wall, surf):
    root = math.sqrt(math.sin(phi + delta) * math.sin(phi + surf)
                     / (math.cos(delta - wall) * math.cos(wall - surf)))
    return math.cos(phi + wall) ** 2 / (
        math.cos(wall) ** 2 * math.cos(delta - wall) * (1 - root) ** 2)


#: A wall tilt, a surface slope (both within ±30°, ±25°) and a wall friction δ ≤ 2φ/3 [rad].
wall_cases = st.tuples(st.floats(math.radians(-30), math.radians(30)),
                       st.floats(math.radians(-25), math.radians(25)),
                       st.floats(0.0, 2 * PHI / 3))


@settings(max_examples=60, deadline=None)
@given(case=wall_cases)
def test_active_equals_coulomb(case):
    wall, surf, delta = case
    soil = tj.Soil.toyoura(delta=delta)
    depth = 0.03
    p = float(tj.wall_resistance(depth, wall, surf, soil, passive=False))
    expected = 0.5 * coulomb_ka(PHI, delta, wall, surf) * 1490 * 9.81 * depth**2
    assert p == pytest.approx(expected, rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(case=wall_cases)
@example(case=(-0.515625, 0.40625, 0.0))  # no admissible plane: was −8.3e6 N/m (CI, 17:12)
def test_passive_equals_coulomb_inside_validity(case):
    wall, surf, delta = case
    soil = tj.Soil.toyoura(delta=delta)
    depth = 0.03
    p = float(tj.wall_resistance(depth, wall, surf, soil, passive=True))
    if float(wedge_validity(wall, surf, PHI, delta)) > tj.VALIDITY_LIMIT:
        # Outside the documented domain: finite and positive where a failure plane is
        # admissible above the surface (room below µ = π/2 − φ − δ + θw, with the face's δ
        # saturated at most to 0), NaN where none is (no room even with δ = 0). In between,
        # where it depends on the saturated δ, either.
        room_without_delta = math.pi / 2 - PHI + wall - surf
        room_with_delta = room_without_delta - delta
        if room_without_delta <= 0:
            assert math.isnan(p)
        elif room_with_delta > 1e-3:
            assert math.isfinite(p) and p > 0
        else:
            assert math.isnan(p) or (math.isfinite(p) and p > 0)
        return
    expected = 0.5 * coulomb_kp(PHI, delta, wall, surf) * 1490 * 9.81 * depth**2
    assert p == pytest.approx(expected, rel=1e-6)


def printed_passive_factor(mu, wall, surf, phi, delta):
    """The printed Eq. 27 with braces (docs/model.md): C / (2 Cp sin(mu - a) cos g') {1 + ...}."""
    c_num = math.cos(mu - wall) * math.cos(wall - surf)
    cp = math.cos(wall) * (math.sin(wall - delta) + math.cos(wall - delta) / math.tan(mu + phi))
    braces = 1 + math.cos(mu - wall) * math.sin(phi + surf) / (
        math.cos(wall + phi) * math.sin(mu - surf))
    return c_num / (2 * cp * math.sin(mu - surf) * math.cos(wall)) * braces


@settings(max_examples=20, deadline=None)
@given(case=wall_cases)
def test_passive_with_pile_equals_printed_factor(case):
    from scipy.optimize import minimize_scalar

    wall, surf, delta = case
    assume(float(wedge_validity(wall, surf, PHI, delta)) <= 0.8)  # the passive wedge's domain
    hi = min(math.pi / 2 + min(wall, 0), math.pi / 2 - PHI - delta + wall)
    res = minimize_scalar(lambda m: printed_passive_factor(m, wall, surf, PHI, delta),
                          bounds=(surf + 1e-6, hi - 1e-6), method="bounded",
                          options={"xatol": 1e-10})
    soil = tj.Soil.toyoura(delta=delta)
    depth = 0.04
    p = float(tj.wall_resistance(depth, wall, surf, soil, passive=True, pile=True))
    assert p == pytest.approx(res.fun * 1490 * 9.81 * depth**2, rel=1e-6)


@pytest.mark.parametrize("mu_deg", [20.0, 35.0, 50.0])
def test_cohesion_and_adhesion_limits(mu_deg):
    mu = math.radians(mu_deg)
    phi = math.radians(30.0)
    _, nc_p, nca_p = wedge_factors(mu, 0.0, 0.0, phi, 0.0, 1.0, 0.0)
    _, nc_a, nca_a = wedge_factors(mu, 0.0, 0.0, phi, 0.0, -1.0, 0.0)
    assert float(nc_p) == pytest.approx(1 / math.tan(mu) + math.tan(mu + phi), rel=1e-12)
    assert float(nca_p) == pytest.approx(math.tan(mu + phi), rel=1e-12)
    assert float(nc_a) == pytest.approx(-(1 / math.tan(mu) + math.tan(mu - phi)), rel=1e-12)
    assert float(nca_a) == pytest.approx(-math.tan(mu - phi), rel=1e-12)


def test_active_never_negative_with_cohesion():
    soil = tj.Soil.toyoura(c=2000.0, ca=1000.0)
    p = tj.wall_resistance(jnp.array([0.001, 0.01, 0.05]), 0.0, 0.0, soil, passive=False)
    assert np.all(np.asarray(p) >= 0)
    assert float(p[0]) == 0.0  # shallow: cohesion holds the soil up


def test_cohesion_raises_passive_resistance():
    base = tj.Soil.toyoura()
    p0 = float(tj.wall_resistance(0.03, 0.0, 0.0, base))
    p1 = float(tj.wall_resistance(0.03, 0.0, 0.0, base.replace(c=500.0)))
    p2 = float(tj.wall_resistance(0.03, 0.0, 0.0, base.replace(ca=500.0)))
    assert p1 > p0 and p2 > p0


def test_invalid_passive_wedge_is_finite():
    soil = tj.Soil.toyoura(delta=math.radians(25))
    wall, surf = math.radians(-25), math.radians(25)
    assert float(wedge_validity(wall, surf, PHI, soil.delta)) > 1
    p = float(tj.wall_resistance(0.03, wall, surf, soil))
    assert math.isfinite(p) and p > 0


@pytest.mark.parametrize("passive", [True, False])
def test_gradients_by_envelope_theorem(passive):
    soil = tj.Soil.toyoura(c=300.0, ca=200.0, delta=0.2)

    def f(depth, wall, surf, phi, delta, c, ca):
        s = soil.replace(phi=phi, delta=delta, c=c, ca=ca)
        return tj.wall_resistance(depth, wall, surf, s, passive=passive, pile=passive)

    args = (0.03, 0.1, -0.15, soil.phi, soil.delta, soil.c, soil.ca)
    check_grads(f, args, order=1, modes=["fwd", "rev"], atol=1e-6, rtol=1e-5, eps=1e-6)


def test_pile_requires_passive():
    with pytest.raises(ValueError, match="passive"):
        tj.wall_resistance(0.03, 0.0, 0.0, tj.Soil.toyoura(), passive=False, pile=True)


def test_wall_resistance_jit_vmap():
    soil = tj.Soil.toyoura()
    depths = jnp.linspace(0.01, 0.05, 5)
    direct = tj.wall_resistance(depths, 0.1, 0.2, soil)
    mapped = jax.jit(jax.vmap(lambda h: tj.wall_resistance(h, 0.1, 0.2, soil)))(depths)
    np.testing.assert_allclose(direct, mapped, rtol=1e-12)
    # P grows with the square of depth for a cohesionless soil.
    np.testing.assert_allclose(direct / depths**2, direct[0] / depths[0] ** 2, rtol=1e-9)
