"""Wheel forces: symmetry, signs, Fig. 11 trends, an independent reference, gradients, NaNs."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import terrajax as tj
from terrajax._sidewall import wedge_validity

from . import _numpy_reference as ref

WHEEL = tj.Wheel.el_dorado_2a()
SOILS = {
    "toyoura": tj.Soil.toyoura(),
    "cohesive_sand": tj.Soil.cohesive_sand(),
    "regolith_simulant": tj.Soil.regolith_simulant(),
}
deg = math.radians


def forces(soil, *state, **kw):
    return np.asarray(tj.wheel_forces(soil, WHEEL, *state, **kw))


def test_each_force_function_is_its_part_of_the_whole_breakdown():
    """`wheel_forces`, `bottom_forces` and `sidewall_forces` (their programs compute only
    what they return) give `contact_forces`' fields, in the states' broadcast shape, with a
    state outside the domain NaN in all of them."""
    soil = SOILS["regolith_simulant"]
    rng = np.random.default_rng(3)
    state = (rng.uniform(0.002, 0.04, (2, 1)), rng.uniform(0.0, 0.9, (1, 4)),
             np.radians(rng.uniform(-30, 30, 4)), np.radians(20.0), np.radians(20.0))
    whole = tj.contact_forces(soil, WHEEL, *state)
    for part, fn in (("total", tj.wheel_forces), ("bottom", tj.bottom_forces),
                     ("sidewall", tj.sidewall_forces)):
        got = np.asarray(fn(soil, WHEEL, *state))
        assert got.shape == (2, 4, 3)
        np.testing.assert_allclose(got, np.asarray(getattr(whole, part)), rtol=1e-13,
                                   atol=1e-12)
    outside = jax.jit(lambda h: tj.wheel_forces(soil, WHEEL, h, 0.2, 0.1))(
        jnp.array([0.01, -0.01]))  # traced: flagged, not refused
    assert np.all(np.isfinite(outside[0])) and np.all(np.isnan(outside[1]))


@pytest.mark.parametrize("name", SOILS)
def test_level_ground_symmetry_in_slip_angle(name):
    soil = SOILS[name]
    betas = np.radians([5.0, 12.0, 25.0])
    for s in (0.0, 0.3, 0.7):
        plus = forces(soil, 0.015, s, betas)
        minus = forces(soil, 0.015, s, -betas)
        np.testing.assert_allclose(plus[:, 1], -minus[:, 1], rtol=1e-12, atol=1e-12)  # odd
        np.testing.assert_allclose(plus[:, [0, 2]], minus[:, [0, 2]], rtol=1e-12)  # even
        zero = forces(soil, 0.015, s, 0.0)
        assert zero[1] == 0.0


@pytest.mark.parametrize("name", SOILS)
def test_side_force_opposes_sideslip(name):
    soil = SOILS[name]
    for slope in (0.0, deg(20)):
        for beta in (deg(-20), deg(-5), deg(5), deg(20)):
            f = tj.contact_forces(soil, WHEEL, 0.02, 0.2, beta, slope, slope)
            assert np.sign(float(f.total[1])) == -np.sign(beta)
            assert np.sign(float(f.bottom[1])) == -np.sign(beta)
            if slope == 0.0:
                # On a slope the deeper uphill face's active pressure can outweigh the
                # shallow downhill face's passive one, so only the total opposes the sideslip.
                assert np.sign(float(f.sidewall[1])) == -np.sign(beta)


def test_fig11_trends():
    """Fig. 11: Fx rises with s and falls with |β|; |Fy| falls with s and rises with |β|."""
    soil = SOILS["toyoura"]
    slips = np.linspace(0.05, 0.9, 12)
    betas = np.radians([0.0, 5.0, 10.0, 20.0, 30.0])
    s_grid, b_grid = np.meshgrid(slips, -betas, indexing="ij")
    f = forces(soil, 0.02, s_grid, b_grid)
    fx, fy = f[..., 0], np.abs(f[..., 1])
    assert np.all(np.diff(fx, axis=0) > 0)
    assert np.all(np.diff(fx, axis=1) < 0)
    assert np.all(np.diff(fy[:, 1:], axis=0) < 0)
    assert np.all(np.diff(fy, axis=1) > 0)


def test_level_vertical_wheel_has_no_sidewall_force_at_zero_slip_angle():
    f = tj.contact_forces(SOILS["toyoura"], WHEEL, 0.02, 0.3, 0.0)
    np.testing.assert_array_equal(np.asarray(f.sidewall)[:2], 0.0)


def test_partial_contact_width():
    # 5 mm central sinkage, 20° contact angle: the downhill edge is out of the soil.
    f = tj.contact_forces(SOILS["toyoura"], WHEEL, 0.005, 0.2, 0.0, deg(20), deg(20))
    expected = 0.05 + 0.005 / math.tan(deg(20))
    assert float(f.effective_width) == pytest.approx(expected, rel=1e-12)
    assert float(f.active_face) >= 0


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 48])
def test_the_mirrored_rule_is_the_full_rule_for_even_integrands(n):
    # The sidewall chord's rule evaluates each mirrored pair of Gauss nodes once.
    from terrajax._quadrature import map_nodes, map_nodes_even

    half_width = jnp.asarray([0.2, 0.9, 1.4])
    x, w = map_nodes_even(n, half_width)
    full_x, full_w = map_nodes(n, -half_width, half_width)
    assert x.shape == (3, (n + 1) // 2) and bool(jnp.all(x >= 0))

    def even(t):
        return jnp.cos(t) ** 3 + t**4 - 0.3 * t**2

    np.testing.assert_allclose(jnp.sum(w * even(x), -1), jnp.sum(full_w * even(full_x), -1),
                               rtol=1e-14)
    np.testing.assert_allclose(jnp.sum(w, -1), 2 * half_width, rtol=1e-14)


@settings(max_examples=9, deadline=None, derandomize=True)  # expensive: reproducible
@given(
    hc=st.floats(0.002, 0.04),
    slip=st.floats(0.0, 0.9),
    beta=st.floats(-30.0, 30.0),
    gamma=st.floats(0.0, 30.0),
    alpha=st.floats(0.0, 30.0),
    name=st.sampled_from(sorted(SOILS)),
)
@pytest.mark.slow
def test_against_independent_numpy_reference(hc, slip, beta, gamma, alpha, name):
    """The library at its converged rule equals an independent SciPy quadrature (1e-5 Fz) and
    the default rule stays within the documented 0.1 % of Fz, wherever docs/model.md bounds the
    shear direction's regularisation (s ≥ 0.005 or |β| ≥ 0.5°) and the face switch's (on a
    soil whose sidewalls lift the wheel, δ > 0 or c_a > 0: |β| ≥ 0.5° or β = 0), and the wall
    is valid."""
    assume(slip >= 0.005 or abs(beta) >= 0.5)
    soil = SOILS[name]
    lifts = float(soil.delta) > 0 or float(soil.ca) > 0
    assume(not lifts or abs(beta) >= 0.5 or beta == 0)
    p = ref.soil_dict(soil)
    state = (hc, slip, deg(beta), deg(gamma), deg(alpha))
    wall = state[3] - state[4] if state[2] < 0 else state[4] - state[3]
    surf = -state[4] if state[2] < 0 else state[4]
    assume(float(wedge_validity(wall, surf, soil.phi, soil.delta)) <= tj.VALIDITY_LIMIT)
    expected = ref.wheel_forces(p, 0.1, 0.1, *state)
    fine = forces(soil, *state, quadrature=tj.Quadrature.reference())
    default = forces(soil, *state)
    scale = abs(expected[2])
    np.testing.assert_allclose(fine, expected, atol=1e-5 * scale, rtol=0)
    np.testing.assert_allclose(default, expected, atol=1e-3 * scale, rtol=0)


# The edges of the domain where docs/model.md bounds the shear direction's regularisation:
# s ≥ 0.005 or |β| ≥ 0.5° (h [m], s, β, γ, α).
LOW_SLIP_STATES = [
    (0.032, 0.006, 0.0, deg(25.7), deg(12.6)),  # Fx was 10.8 N off here at ε = 1e-2
    (0.02, 0.005, 0.0, 0.0, 0.0),
    (0.018, 0.005, deg(0.1), deg(15), deg(15)),
    (0.02, 0.0, deg(-0.5), deg(10), deg(20)),
    (0.015, -0.01, deg(0.5), deg(20), deg(20)),
]


@pytest.mark.parametrize("state", LOW_SLIP_STATES)
def test_low_slip_forces_match_the_unregularised_model(state):
    """At the edge of the domain docs/model.md names (s ≥ 0.005 or |β| ≥ 0.5°) the library's
    regularised shear direction stays within 0.1 % of Fz of docs/model.md's sign function, as the
    independent reference (adaptive quadrature, integrals split where the direction jumps)
    computes it."""
    soil = SOILS["toyoura"]
    expected = ref.wheel_forces(ref.soil_dict(soil), 0.1, 0.1, *state)
    np.testing.assert_allclose(forces(soil, *state), expected, atol=1e-3 * abs(expected[2]),
                               rtol=0)


# States near the sidewall face switch (|β| ≥ 0.5°, where the reference model bounds its
# smoothing) on a soil whose sidewalls carry Fz = Fs·sinδ (δ = 15°, c_a = 250 Pa).
FACE_SWITCH_STATES = [
    (0.02, 0.0, deg(0.5), deg(20), deg(20)),  # levelled, skid-free, sliding uphill
    (0.02, 0.0, deg(-0.5), deg(20), deg(20)),  # the same sliding downhill
    (0.025, 0.05, deg(-0.5), deg(10), deg(15)),
    (0.015, -0.003, deg(0.6), deg(12), deg(12)),
]


@pytest.mark.parametrize("state", FACE_SWITCH_STATES)
def test_face_switch_forces_match_the_unregularised_model(state):
    """Where |β| ≥ 0.5° the smoothed face switch (and the skid's quadrature breakpoints) keep
    the wheel forces within 0.1 % of Fz of the reference model, whose sidewall switches faces
    exactly with the sign of β."""
    from terrajax._synthetic import true_soil

    soil = true_soil()
    expected = ref.wheel_forces(ref.soil_dict(soil), 0.1, 0.1, *state)
    np.testing.assert_allclose(forces(soil, *state), expected, atol=1e-3 * abs(expected[2]),
                               rtol=0)


def test_sidewall_forces_vanish_continuously_at_zero_slip_angle():
    """At β = 0 neither face moves into the soil: the sidewall forces are 0 exactly, they
    approach it continuously from both sides (no jump of Fzs = Fs·sinδ), the full force
    equals the reference model's bottom-only force, and its gradient is finite there."""
    from terrajax._synthetic import true_soil

    soil = true_soil()
    wheel = tj.Wheel.el_dorado_2a()
    h, s, gamma, alpha = 0.02, 0.02, deg(20), deg(20)
    side = [np.asarray(tj.sidewall_forces(soil, wheel, h, s, b, gamma, alpha))
            for b in (-1e-7, 0.0, 1e-7, deg(0.5))]
    np.testing.assert_array_equal(side[1], np.zeros(3))
    assert np.max(np.abs(side[0])) < 1e-3 * np.abs(side[3][2])
    assert np.max(np.abs(side[2])) < 1e-3 * np.abs(side[3][2])
    assert abs(side[3][2]) > 1.0  # the face carries a force once it moves (N)
    expected = ref.wheel_forces(ref.soil_dict(soil), 0.1, 0.1, h, s, 0.0, gamma, alpha)
    np.testing.assert_allclose(forces(soil, h, s, 0.0, gamma, alpha), expected,
                               atol=1e-3 * abs(expected[2]), rtol=0)
    grad = jax.jacfwd(lambda b: tj.wheel_forces(soil, wheel, h, s, b, gamma, alpha))(0.0)
    assert np.all(np.isfinite(np.asarray(grad)))


SOIL_FIELDS = ("c", "phi", "rho", "kc", "kphi", "n", "a0", "a1", "k", "ca", "delta", "lam",
               "gravity")  # every field of terrajax.Soil

AWKWARD = {
    "random": (0.018, 0.35, deg(-12), deg(8), deg(17)),
    "beta_zero_level": (0.02, 0.3, 0.0, 0.0, 0.0),
    "slip_zero": (0.015, 0.0, deg(-10), deg(10), deg(15)),
    "gamma_zero": (0.02, 0.25, deg(-8), 0.0, deg(10)),
    "partial_contact": (0.004, 0.3, deg(-10), deg(20), deg(20)),
    "face_leaving_soil": (0.0175 + 1e-4, 0.3, deg(-10), deg(19.29), deg(20)),
}


@jax.jit
def _forces_of(soil, state):
    return tj.wheel_forces(soil, WHEEL, *state)


@pytest.mark.slow
@pytest.mark.parametrize("point", AWKWARD)
def test_gradients_wrt_state(point):
    soil = tj.Soil.regolith_simulant()
    if point == "beta_zero_level":
        # With δ > 0, Eq. 31's |sin β| (and the passive face's switch on a slope) make β = 0 a
        # kink by construction; the smooth case is the level wheel with δ = 0.
        soil = soil.replace(delta=0.0)
    check_grads(lambda *x: _forces_of(soil, x), AWKWARD[point], order=1, modes=["fwd", "rev"],
                eps=1e-7, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_gradients_wrt_every_soil_field():
    """One directional check over all Soil leaves at once (each leaf perturbed at random)."""
    base = tj.Soil.regolith_simulant()
    state = AWKWARD["random"]
    # Rescale so that one eps perturbs each field by a comparable relative amount.
    scales = jax.tree_util.tree_map(lambda v: jnp.maximum(jnp.abs(v), 0.05), base)
    unit = jax.tree_util.tree_map(lambda v, s: v / s, base, scales)

    def f(u):
        soil = jax.tree_util.tree_map(lambda x, s: x * s, u, scales)
        return _forces_of(soil, state)

    check_grads(f, (unit,), order=1, modes=["fwd", "rev"], eps=1e-6, atol=1e-4, rtol=1e-4)
    # and every field has a gradient that is finite and, where the model uses it, nonzero
    jac = jax.jacfwd(lambda soil: _forces_of(soil, state))(base)
    for field in SOIL_FIELDS:
        leaf = np.asarray(getattr(jac, field))
        assert np.all(np.isfinite(leaf)), field
        assert np.any(leaf != 0), field


@jax.jit
def _whole_and_split_jacobians(soil, state):
    """(`jax.jacfwd` of the whole contact's (Fx, Fy, Fz, T) along every state argument and
    fittable field, `contact_jacobian`'s along the same, `contact_jacobian`'s along a few
    in another order)."""
    from terrajax._params import FITTABLE, field_value, with_fields
    from terrajax._wheel import DEFAULT_QUADRATURE, STATE_NAMES, contact_jacobian, contact_scalar

    names = tuple(FITTABLE)

    def whole(v):
        c = contact_scalar(with_fields(soil, names, v[5:]), WHEEL, *v[:5], DEFAULT_QUADRATURE)
        return jnp.concatenate([c.total, c.torque[None]])

    start = jnp.concatenate([jnp.stack(state), jnp.stack([field_value(soil, n) for n in names])])
    return (jax.jacfwd(whole)(start),
            contact_jacobian(soil, WHEEL, state, DEFAULT_QUADRATURE, STATE_NAMES + names)[1],
            *(contact_jacobian(soil, WHEEL, state, DEFAULT_QUADRATURE, few)[1] for few in FEW))


#: Columns in other orders: split in two passes, and one pass (the bottom reads all three).
FEW = (("slip", "k", "sinkage", "delta", "slope"), ("slip_angle", "sinkage", "slip"))


@pytest.mark.parametrize("point", AWKWARD)
def test_the_split_forward_pass_gives_the_whole_contacts_jacobian(point):
    """`contact_jacobian` pushes the bottom's and the sidewalls' tangents only along what
    each reads: along every state argument and every fittable field its Jacobian is the
    whole contact's forward mode (so neither part reads a field it is said to ignore), and
    other orders and subsets of the columns, split or in one pass, give the same columns."""
    from terrajax._params import FITTABLE
    from terrajax._wheel import STATE_NAMES

    soil = tj.Soil.regolith_simulant().replace(lam=(0.6, 0.1, 0.05))
    state = tuple(jnp.asarray(x) for x in AWKWARD[point])
    whole, split, *few = _whole_and_split_jacobians(soil, state)
    columns = STATE_NAMES + tuple(FITTABLE)
    scale = np.max(np.abs(whole), axis=1, keepdims=True)
    assert np.all(scale > 0)
    np.testing.assert_allclose(split / scale, whole / scale, rtol=0, atol=1e-13)
    for names, jacobian in zip(FEW, few, strict=True):
        picked = [columns.index(n) for n in names]
        np.testing.assert_allclose(jacobian / scale, whole[:, picked] / scale, rtol=0,
                                   atol=1e-13)


def test_jit_vmap_jacfwd_broadcast():
    soil = SOILS["toyoura"]
    hc = jnp.linspace(0.01, 0.03, 4)[:, None]
    slip = jnp.linspace(0.1, 0.6, 3)[None, :]
    out = jax.jit(lambda h, s: tj.wheel_forces(soil, WHEEL, h, s, -0.1, 0.1, 0.2))(hc, slip)
    assert out.shape == (4, 3, 3)
    one = tj.wheel_forces(soil, WHEEL, hc[2, 0], slip[0, 1], -0.1, 0.1, 0.2)
    np.testing.assert_allclose(out[2, 1], one, rtol=1e-12)
    jac = jax.jacfwd(lambda x: tj.wheel_forces(soil, WHEEL, x[0], x[1], x[2], x[3], x[4]))(
        jnp.array([0.02, 0.2, -0.1, 0.1, 0.2]))
    assert jac.shape == (3, 5) and np.all(np.isfinite(jac))


def test_bad_arguments_raise_value_error():
    soil = SOILS["toyoura"]
    with pytest.raises(ValueError, match="do not broadcast"):
        tj.wheel_forces(soil, WHEEL, jnp.ones(3) * 0.01, jnp.ones(4) * 0.1, 0.0)
    with pytest.raises(ValueError, match="slip_angle"):
        tj.wheel_forces(soil, WHEEL, 0.01, 0.1, 2.0)
    with pytest.raises(ValueError, match="finite"):
        tj.wheel_forces(soil, WHEEL, float("nan"), 0.1, 0.0)
    with pytest.raises(ValueError, match="terrajax.Soil"):
        tj.wheel_forces({"k": 1}, WHEEL, 0.01, 0.1, 0.0)
    with pytest.raises(ValueError, match="number"):
        tj.wheel_forces(soil, WHEEL, "deep", 0.1, 0.0)


@settings(max_examples=40, deadline=None)
@given(
    hc=st.floats(0.0005, 0.045),
    slip=st.floats(-0.05, 0.95),
    beta=st.floats(-35.0, 35.0),
    gamma=st.floats(-5.0, 35.0),
    alpha=st.floats(0.0, 32.0),
    soil_name=st.sampled_from(sorted(SOILS)),
)
@pytest.mark.slow
def test_no_nan_in_values_or_gradients(hc, slip, beta, gamma, alpha, soil_name):
    soil = SOILS[soil_name]
    state = (hc, slip, deg(beta), deg(gamma), deg(alpha))
    value, grads = _value_and_grads(soil, state)
    assert np.all(np.isfinite(value))
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(leaf))


def test_float32_derivatives_along_the_state_are_finite():
    """In float32 the skid boundary's smoothed positive part of q = −s/(2(1 − s)) must not
    cancel to 0 for driving slips: acos' infinite slope there made the derivatives along s
    NaN (and, taken together, the others)."""
    def f32(tree):
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), tree)

    soil, wheel = f32(SOILS["regolith_simulant"]), f32(WHEEL)
    rng = np.random.default_rng(7)
    n = 64
    state = f32((rng.uniform(0.002, 0.04, n), rng.uniform(0.0, 0.9, n),
                 np.radians(rng.uniform(-30, 30, n)), np.radians(rng.uniform(0, 30, n)),
                 np.radians(rng.uniform(0, 30, n))))
    jacobian = jax.jit(jax.vmap(jax.jacfwd(lambda *x: tj.wheel_forces(soil, wheel, *x),
                                           argnums=(0, 1, 2))))(*state)
    for column in jacobian:
        assert column.dtype == jnp.float32
        assert np.all(np.isfinite(np.asarray(column)))


@jax.jit
def _value_and_grads(soil, state):
    def total(soil, state):
        return jnp.sum(tj.wheel_forces(soil, WHEEL, *state))

    return total(soil, state), jax.grad(total, argnums=(0, 1))(soil, state)


def test_stress_field_grid():
    field = tj.stress_field(SOILS["toyoura"], WHEEL, 0.01, 0.3, -0.2, deg(15))
    assert field.sigma.shape == (41, 121)
    assert float(jnp.max(field.sigma)) > 0
    # the downhill edge is out of the soil at this contact angle
    assert float(jnp.max(field.sigma[0])) == 0.0
    assert np.all(np.asarray(field.tau_l) >= 0)  # β < 0 gives uphill lateral shear


@pytest.mark.slow
def test_sinkage_for_load_has_the_implicit_gradients():
    """The bisection's root differentiated as the implicit function Fz(h) = load: checked
    against float64 finite differences in the load, the state and Soil and Wheel fields."""
    soil = SOILS["cohesive_sand"]

    # One jitted program for every state and limit below, so that the checks share its
    # compiled primal, forward and reverse passes.
    @jax.jit
    def solve(load, slip, slip_angle, contact_angle, slope, kphi, radius, top):
        return tj.sinkage_for_load(soil.replace(kphi=kphi), WHEEL.replace(radius=radius), load,
                                   slip, slip_angle, contact_angle, slope, max_sinkage=top)

    def sinkage(load, slip, kphi, radius):  # at the default limit, the wheel's radius
        return solve(load, slip, deg(-8), deg(10), deg(15), kphi, radius, 0.1)

    args = (60.0, 0.2, float(soil.kphi), 0.1)
    assert float(WHEEL.radius) == 0.1
    np.testing.assert_array_equal(
        sinkage(*args), tj.sinkage_for_load(soil, WHEEL, 60.0, 0.2, deg(-8), deg(10), deg(15)))
    check_grads(sinkage, args, order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-4)
    # and they are not the bisection's zeros
    assert abs(float(jax.grad(sinkage, argnums=(0, 1, 2, 3))(*args)[0])) > 1e-5

    # a load beyond Fz at the limit has no sinkage: NaN (from the jitted program), and zero
    # gradients
    def beyond(load, slip, kphi, radius):
        return solve(load, slip, 0.0, 0.0, 0.0, kphi, radius, 0.01)

    over = (1e5, 0.2, float(soil.kphi), 0.1)
    assert np.isnan(float(beyond(*over)))
    assert [float(g) for g in jax.grad(beyond, argnums=(0, 1, 2, 3))(*over)] == [0.0] * 4
    assert np.isfinite(float(beyond(10.0, *over[1:])))
