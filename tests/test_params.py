import math

import jax
import jax.numpy as jnp
import pytest

import terrajax as tj


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("k", 0.0, "Soil.k = 0 m is outside the allowed range (0 m, inf)"),
        ("rho", -1.0, "Soil.rho"),
        ("n", 0.0, "Soil.n"),
        ("phi", 0.0, "Soil.phi"),
        ("phi", math.pi / 2, "Soil.phi"),
        ("delta", -0.1, "Soil.delta"),
        ("delta", 0.8, "cannot exceed phi"),
        ("c", -5.0, "Soil.c"),
        ("ca", -1.0, "Soil.ca"),
        ("kphi", -2.0, "Soil.kphi"),
        ("gravity", 0.0, "Soil.gravity"),
        ("k", float("nan"), "finite"),
    ],
)
def test_soil_rejects_impossible_values(field, value, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        tj.Soil.toyoura(**{field: value})


def test_soil_lam_must_be_sequence():
    with pytest.raises(ValueError, match="sequence of polynomial coefficients"):
        tj.Soil.toyoura(lam=0.8)


@pytest.mark.parametrize("field", ["radius", "width"])
@pytest.mark.parametrize("value", [0.0, -0.1])
def test_wheel_rejects_non_positive(field, value):
    kwargs = dict(radius=0.1, width=0.1)
    kwargs[field] = value
    with pytest.raises(ValueError, match=f"Wheel.{field}"):
        tj.Wheel(**kwargs)


def test_toyoura_is_table_3():
    soil = tj.Soil.toyoura()
    assert float(soil.phi) == pytest.approx(math.radians(38))
    assert float(soil.kphi) == pytest.approx(122.73)
    assert float(soil.n) == pytest.approx(1.703)
    assert float(soil.k) == pytest.approx(0.0283)
    # λ(s) of MODEL.md: 0.82 at s = 0, minimum 0.36 near s = 0.46, 0.97 at s = 1.
    lam = soil.exit_angle_coefficient(jnp.array([0.0, 0.4634, 1.0]))
    assert float(lam[0]) == pytest.approx(0.8151)
    assert float(lam[1]) == pytest.approx(0.3634, abs=1e-3)
    assert float(lam[2]) == pytest.approx(0.969, abs=1e-3)


def test_soil_is_a_pytree_that_traces_without_validation():
    soil = tj.Soil.toyoura()

    def f(k):
        return soil.replace(k=k).k * 2.0

    assert float(jax.grad(f)(0.03)) == 2.0
    batched = jax.vmap(lambda k: soil.replace(k=k))(jnp.array([0.01, 0.02]))
    assert batched.k.shape == (2,)


def test_quadrature_validation():
    with pytest.raises(ValueError, match="Quadrature.n_y"):
        tj.Quadrature(n_y=1)
