"""The fusible sine, cosine, logarithm, 1/√x and arc cosine against NumPy's, their derivatives,
and `materialise`."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from terrajax._fusion import materialise
from terrajax._trig import (
    acos_one_minus,
    cos_half_turn,
    inverse_sqrt,
    log,
    sincos,
    sincos_half_turn,
)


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


def test_quarter_angle_sincos_and_cos_on_a_half_turn():
    x = np.concatenate([np.random.default_rng(2).uniform(-np.pi, np.pi, 200_000),
                        np.pi / 4 * np.arange(-4, 5), [0.0, 1e-300, 1e-8]])
    s, c = (np.asarray(v) for v in sincos_half_turn(jnp.asarray(x)))
    c_only = np.asarray(cos_half_turn(jnp.asarray(x)))
    # Within the wheel's angles (|x| ≤ π/2) both are within 4e-16; up to π within 8e-16.
    inner = np.abs(x) <= np.pi / 2
    assert np.max(np.abs(s - np.sin(x))[inner]) < 4e-16
    assert np.max(np.abs(c - np.cos(x))[inner]) < 4e-16
    assert np.max(np.abs(s - np.sin(x))) < 8e-16
    assert np.max(np.abs(c - np.cos(x))) < 8e-16
    assert np.max(np.abs(c_only - np.cos(x))) < 5e-16
    s32, c32 = sincos_half_turn(jnp.asarray(x, jnp.float32))
    assert s32.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(c32) - np.cos(x))) < 1e-6


def test_quarter_angle_derivatives():
    x = jnp.asarray([-3.0, -1.2, 0.0, 0.4, 1.5, 2.9])
    check_grads(lambda v: sincos_half_turn(v)[0] * (2.0 + cos_half_turn(v)), (x,), order=2,
                modes=("fwd", "rev"))
    dc = jax.vmap(jax.grad(cos_half_turn))(x)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x)), rtol=0, atol=1e-15)


def test_log_is_within_one_ulp_of_the_exact_logarithm():
    rng = np.random.default_rng(3)
    tiny = np.finfo(np.float64).tiny
    # the model's range (0, 2], every binade down to the smallest normal number, the
    # neighbourhood of 1 (where log's relative error is hardest to keep) and the reduction's
    # edges √½ and √2
    x = np.concatenate([rng.uniform(0.0, 2.0, 100_000), 10.0 ** rng.uniform(-307.5, 300, 100_000),
                        1.0 + rng.uniform(-1e-6, 1e-6, 10_000),
                        np.nextafter(np.sqrt([0.5, 0.5, 2.0, 2.0]), [0.0, 1.0, 0.0, 3.0]),
                        [tiny, 0.5, 1.0, 2.0, 1e300]])
    x = x[x >= tiny]
    got = np.asarray(jax.jit(log)(jnp.asarray(x)))
    exact = np.log(x.astype(np.longdouble))
    ulp = np.spacing(np.abs(exact).astype(np.float64)).astype(np.longdouble)
    error = np.where(exact == 0, np.abs(got), np.abs(got - exact) / ulp)
    assert np.max(error) < 1.0
    assert got[x == 1.0][0] == 0.0
    assert np.isnan(log(jnp.asarray([np.nan]))[0])
    x32 = rng.uniform(1e-30, 2.0, 1000).astype(np.float32)
    got32 = log(jnp.asarray(x32))
    assert got32.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(got32) - np.log(x32.astype(float)))) < 2e-7 * 70


def test_log_derivatives():
    x = jnp.asarray([0.1, 0.3, 0.7, 1.0, 1.3, 2.0])
    check_grads(lambda v: log(v) * (1.0 + v), (x,), order=2, modes=("fwd", "rev"))
    small = jnp.asarray([1e-300, 1e-12, 0.02, 1.5])
    np.testing.assert_allclose(jax.vmap(jax.grad(log))(small), 1.0 / np.asarray(small),
                               rtol=1e-16)


def test_inverse_sqrt_and_its_derivatives_without_rsqrt():
    x = np.concatenate([10.0 ** np.random.default_rng(4).uniform(-8, 3, 10_000), [1e-8, 1.0]])
    got = np.asarray(inverse_sqrt(jnp.asarray(x)))
    np.testing.assert_allclose(got, 1.0 / np.sqrt(x), rtol=4.5e-16, atol=0)
    points = jnp.asarray([1e-8, 0.2, 1.0, 3.0])
    check_grads(inverse_sqrt, (points[1:],), order=2, modes=("fwd", "rev"))
    np.testing.assert_allclose(jax.vmap(jax.grad(inverse_sqrt))(points),
                               -0.5 * np.asarray(points) ** -1.5, rtol=1e-15)
    # the point of it: XLA's rsqrt appears neither in the value nor in the tangent
    text = jax.jit(lambda v, t: jax.jvp(inverse_sqrt, (v,), (t,))).lower(
        points, points).compile().as_text()
    assert " rsqrt(" not in text


def _exact_acos_one_minus(u):
    """acos(1 − u) in long double, from the half-angle forms that keep its precision."""
    u = np.asarray(u, np.longdouble)
    pi = 4 * np.arctan(np.longdouble(1))
    return np.where(u < 1, 2 * np.arcsin(np.sqrt(u / 2)), pi - 2 * np.arcsin(np.sqrt(1 - u / 2)))


def test_acos_one_minus_is_within_about_one_ulp():
    rng = np.random.default_rng(5)
    # all of [0, 2], sinkages down to the smallest normal number, both ends, and the edges of
    # the three branches (u = 0.5 and 1.5)
    edges = np.nextafter(np.repeat([0.5, 1.5], 2), [0.0, 1.0, 1.0, 2.0])
    u = np.concatenate([rng.uniform(0.0, 2.0, 100_000), 10.0 ** rng.uniform(-300, 0, 50_000),
                        2.0 - 10.0 ** rng.uniform(-15, 0, 50_000), edges,
                        [0.5, 1.0, 1.5, 2.0]])
    for dtype, bound in ((np.float64, 1.1), (np.float32, 1.3)):
        x = u.astype(dtype)
        x = x[x >= 4 * np.finfo(dtype).tiny]
        got = np.asarray(acos_one_minus(jnp.asarray(x)))
        assert got.dtype == dtype
        exact = _exact_acos_one_minus(x)
        ulp = np.spacing(exact.astype(dtype)).astype(np.longdouble)
        assert np.max(np.abs(got - exact) / ulp) < bound, dtype
    assert acos_one_minus(jnp.asarray(0.0)) == 0.0


def test_acos_one_minus_derivatives():
    u = jnp.asarray([1e-6, 0.1, 0.49, 0.5, 1.0, 1.51, 1.9])
    check_grads(acos_one_minus, (u[1:],), order=2, modes=("fwd", "rev"))  # finite steps stay in
    np.testing.assert_allclose(jax.vmap(jax.grad(acos_one_minus))(u),
                               1.0 / np.sqrt(np.asarray(u) * (2.0 - np.asarray(u))), rtol=1e-15)


def test_materialise_is_the_identity_under_every_transformation():
    x = jnp.linspace(-1.0, 2.0, 7)

    def f(v):
        a, b = materialise((jnp.sin(v) * v, v**2))
        return jnp.sum(a * b)

    def g(v):
        return jnp.sum(jnp.sin(v) * v * v**2)

    np.testing.assert_array_equal(jax.jit(f)(x), g(x))
    check_grads(f, (x,), order=2, modes=("fwd", "rev"))
    np.testing.assert_allclose(jax.grad(f)(x), jax.grad(g)(x), rtol=1e-14)
    batch = jnp.stack([x, 2 * x, -x])
    np.testing.assert_allclose(jax.vmap(jax.grad(f))(batch), jax.vmap(jax.grad(g))(batch),
                               rtol=1e-14)
    np.testing.assert_allclose(jax.jacfwd(jax.vmap(f))(batch), jax.jacfwd(jax.vmap(g))(batch),
                               rtol=1e-14)
    # NaN, infinite values and negative zero pass through unchanged, bit for bit.
    odd = jnp.asarray([-0.0, jnp.nan, jnp.inf, 1.0])
    for out, expected in ((jax.jit(materialise)(odd), odd),
                          (jax.vmap(materialise)(odd[::-1]), odd[::-1])):
        np.testing.assert_array_equal(np.asarray(out).view(np.int64),
                                      np.asarray(expected).view(np.int64))


def test_materialise_survives_compilation_as_a_loop():
    # The point of materialise: XLA keeps the loop (a fusion boundary), also under vmap.
    def f(v):
        return jnp.sum(materialise(jnp.cos(v))[:, None] * jnp.arange(4.0))

    text = jax.jit(jax.vmap(f)).lower(jnp.ones((3, 5))).compile().as_text()
    assert "while" in text


def test_materialise_on_a_sharded_batch_needs_no_communication():
    # A batch split over devices: the loop must not read across the batch (every collective
    # would run once per call, inside every solver iteration).
    script = (
        "import os\n"
        "os.environ['XLA_FLAGS'] = '--xla_force_host_platform_device_count=2'\n"
        "import jax, jax.numpy as jnp, numpy as np\n"
        "from jax.sharding import Mesh, NamedSharding, PartitionSpec\n"
        "from terrajax._fusion import materialise\n"
        "mesh = Mesh(np.array(jax.devices()), ('b',))\n"
        "x = jax.device_put(jnp.ones((8, 5)), NamedSharding(mesh, PartitionSpec('b')))\n"
        "f = jax.jit(jax.vmap(lambda v: jnp.sum(materialise(jnp.cos(v)) * 2.0)))\n"
        "text = f.lower(x).compile().as_text()\n"
        "print('while' in text, sum(text.count(k) for k in ('all-reduce', 'all-gather',"
        " 'collective-permute', 'all-to-all')))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["True", "0"]
