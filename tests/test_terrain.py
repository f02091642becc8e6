"""Terrain maps and the procedural dune."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj


def test_dune_is_reproducible_and_seeds_differ():
    a, b, c = tj.dune(7), tj.dune(7), tj.dune(8)
    np.testing.assert_array_equal(np.asarray(a.height), np.asarray(b.height))
    np.testing.assert_array_equal(np.asarray(a.looseness), np.asarray(b.looseness))
    assert not np.allclose(np.asarray(a.height), np.asarray(c.height))


def test_dune_inclination_rises_as_in_the_paper():
    for seed in range(6):
        t = tj.dune(seed)
        near = t.sample(jnp.array([0.0, -1.5]))
        far = t.sample(jnp.array([9.5, -1.5]))
        near_deg = math.degrees(math.atan(float(jnp.linalg.norm(near.gradient))))
        far_deg = math.degrees(math.atan(float(jnp.linalg.norm(far.gradient))))
        # 10–15° near and 25–32° far, give or take the waviness (RMS 30 mm)
        assert 8.0 < near_deg < 18.0, near_deg
        assert 23.0 < far_deg < 35.0, far_deg


def test_dune_looseness_covers_about_the_requested_fraction():
    fractions = [float(np.mean(np.asarray(tj.dune(s).looseness) > 0.5)) for s in range(8)]
    assert 0.2 < np.mean(fractions) < 0.5
    for s in range(3):
        w = np.asarray(tj.dune(s).looseness)
        assert w.min() >= 0.0 and w.max() <= 1.0


def test_dunes_batch_equals_single_dunes():
    batch = tj.dunes(jnp.arange(3))
    assert batch.height.shape[0] == 3
    np.testing.assert_allclose(np.asarray(batch.height[2]), np.asarray(tj.dune(2).height),
                               rtol=0, atol=1e-12)


def test_plane_is_interpolated_exactly():
    xs = np.linspace(0.0, 4.0, 21)
    ys = np.linspace(-2.0, 2.0, 11)
    height = 0.3 * xs[None, :] - 0.5 * ys[:, None] + 1.0
    t = tj.Terrain.from_maps(height, origin=(0.0, -2.0), spacing=(0.2, 0.4))
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = np.array([rng.uniform(0, 4), rng.uniform(-2, 2)])
        s = t.sample(jnp.asarray(p))
        assert float(s.height) == pytest.approx(0.3 * p[0] - 0.5 * p[1] + 1.0, abs=1e-12)
        np.testing.assert_allclose(np.asarray(s.gradient), [0.3, -0.5], atol=1e-12)
        assert bool(s.inside)
    assert not bool(t.sample(jnp.array([4.5, 0.0])).inside)


def test_soil_blends_field_by_field():
    firm, loose = tj.dune_soils()
    height = np.zeros((3, 3))
    weight = np.full((3, 3), 0.25)
    t = tj.Terrain.from_maps(height, weight, spacing=(1.0, 1.0))
    soil = t.sample(jnp.array([1.0, 1.0])).soil
    assert float(soil.kphi) == pytest.approx(0.75 * float(firm.kphi) + 0.25 * float(loose.kphi))
    assert float(soil.c) == pytest.approx(0.75 * float(firm.c) + 0.25 * float(loose.c))


def test_sample_is_differentiable_in_position():
    t = tj.dune(1)
    g = jax.grad(lambda p: t.sample(p).height)(jnp.array([3.05, -1.02]))
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("kwargs, match", [
    (dict(height=np.zeros(5)), "2-D array"),
    (dict(height=np.full((4, 4), np.nan)), "NaN"),
    (dict(height=np.zeros((4, 4)), spacing=(0.1, 0.0)), "spacing"),
    (dict(height=np.zeros((4, 4)), looseness=np.zeros((3, 4))), "shape"),
    (dict(height=np.zeros((4, 4)), looseness=np.full((4, 4), 1.5)), r"\[0, 1\]"),
    (dict(height=np.zeros((4, 4)), soil_firm=tj.Soil.toyoura(),
          soil_loose=tj.Soil.cohesive_sand()), "same length"),
])
def test_from_maps_rejects_bad_maps(kwargs, match):
    height = kwargs.pop("height")
    with pytest.raises(ValueError, match=match):
        tj.Terrain.from_maps(height, **kwargs)


def test_dune_rejects_bad_fraction():
    with pytest.raises(ValueError, match="loose_fraction"):
        tj.dune(0, loose_fraction=1.0)


def test_dunes_take_the_users_soils(monkeypatch, capsys):
    """`dune(seed, soils=(firm, loose))` puts those soils on the same geometry (the default
    is `dune_soils()`); `traverse --soil`/`--loose-soil` pass them, and a bad one is refused
    in one line before any work."""
    from terrajax.cli import main

    default = tj.dune(0)
    same = tj.dune(0, soils=tj.dune_soils())
    for a, b in zip(jax.tree_util.tree_leaves(default), jax.tree_util.tree_leaves(same),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    firm = tj.Soil.regolith_simulant()
    other = tj.dune(0, soils=(firm, tj.dune_soils()[1]))
    np.testing.assert_array_equal(np.asarray(other.height), np.asarray(default.height))
    # where the dune is firm its soil is the user's (c: 600 Pa against the default's 500)
    ys, xs = np.nonzero(np.asarray(default.looseness) < 1e-3)
    point = jnp.array([float(default.origin[0] + xs[0] * default.spacing[0]),
                       float(default.origin[1] + ys[0] * default.spacing[1])])
    assert float(other.sample(point).soil.c) == pytest.approx(600.0, rel=1e-3)
    assert float(default.sample(point).soil.c) == pytest.approx(500.0, rel=1e-3)
    monkeypatch.setenv("TERRAJAX_CACHE_DIR", "")
    assert main(["traverse", "--seeds", "1", "--soil", "nope", "--out", "/tmp/unused"]) == 2
    assert "--soil: unknown soil 'nope'" in capsys.readouterr().err
