"""The fusible sine and cosine against NumPy's, and their derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from terrajax._trig import sincos


def test_sincos_matches_numpy_to_a_few_ulp():
    x = np.concatenate([np.random.default_rng(0).uniform(-4 * np.pi, 4 * np.pi, 200_000),
                        np.pi / 4 * np.arange(-16, 17), [0.0, -0.0, 1e-300, 1e-8]])
    s, c = (np.asarray(v) for v in jax.jit(sincos)(jnp.asarray(x)))
    assert np.max(np.abs(s - np.sin(x))) < 5e-16
    assert np.max(np.abs(c - np.cos(x))) < 5e-16


def test_sincos_float32():
    x = np.random.default_rng(1).uniform(-7, 7, 10_000).astype(np.float32)
    s, c = sincos(jnp.asarray(x))
    assert s.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(s) - np.sin(x.astype(float)))) < 3e-7
    assert np.max(np.abs(np.asarray(c) - np.cos(x.astype(float)))) < 3e-7


def test_sincos_derivatives():
    x = jnp.asarray([-2.9, -0.8, 0.0, 0.3, 1.5, 3.3])
    check_grads(lambda v: sincos(v)[0] * (1.0 + sincos(v)[1]), (x,), order=2,
                modes=("fwd", "rev"))
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x)), rtol=0, atol=5e-16)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x)), rtol=0, atol=5e-16)
