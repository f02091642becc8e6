"""Rover equilibrium: trends, robustness, result codes, implicit gradients, a SciPy reference."""

import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj

from . import _numpy_reference as ref

ROVER = tj.Rover.el_dorado_2a()
SOIL = tj.Soil.toyoura()
deg = math.radians


@pytest.fixture(scope="module")
def table2():
    rolls = np.radians(np.arange(0.0, 21.0, 1.0))
    return tj.sweep(ROVER, SOIL, np.radians([10.0, 15.0, 20.0]), rolls, [23.8, 33.8])


def test_table2_trends(table2):
    eq = table2.equilibrium
    assert np.all(np.asarray(eq.converged))
    slip, beta = np.asarray(eq.slip), np.asarray(eq.slip_angle)
    rolls = np.degrees(table2.rolls)
    for i, slope in enumerate(np.degrees(table2.slopes)):
        for k in range(len(table2.masses)):
            b = beta[i, :, k]
            s = slip[i, :, k]
            below = rolls < slope - 0.5
            # |β| falls as ψh rises, β ≈ 0 at ψh = α, β > 0 beyond
            assert np.all(np.diff(np.abs(b[below])) < 0)
            at = int(np.argmin(np.abs(rolls - slope)))
            assert abs(math.degrees(b[at])) < 0.01
            assert np.all(b[rolls > slope + 0.5] > 0)
            assert np.all(b[below] < 0)
            # s falls with ψh up to about α, then rises; at α it "becomes zero" (|s| < 0.002:
            # the unregularised model gives −0.0013 to 0) and its minimum lies within 3° of α
            assert np.all(np.diff(s[rolls < slope - 3.5]) < 0)
            assert np.all(np.diff(s[rolls > slope + 3.5]) > 0)
            assert abs(int(np.argmin(s)) - at) <= 3
            assert abs(s[at]) < 0.002


def test_residual_and_codes_on_converged(table2):
    eq = table2.equilibrium
    assert np.max(np.abs(np.asarray(eq.residual))) < 1e-9
    assert np.all(np.asarray(eq.code) == 0)


def test_levelled_rover_has_zero_slip_angle():
    for slope in (10.0, 17.0, 25.0):
        eq = tj.solve_equilibrium(ROVER, SOIL, deg(slope), deg(slope))
        assert bool(eq.converged)
        assert abs(math.degrees(float(eq.slip_angle))) < 0.01


@pytest.mark.slow
def test_hard_grid_never_returns_unflagged_nan():
    """Slope 0–30°, roll −10° to 31°, mass 15/23.8/45 kg (coarser steps than the benchmark's
    31 × 42 × 3 grid, which `benchmarks/equilibrium.py` runs in full)."""
    result = tj.sweep(ROVER, SOIL, np.radians(np.arange(0.0, 31.0, 3.0)),
                      np.radians(np.arange(-10.0, 32.0, 3.0)), [15.0, 23.8, 45.0])
    eq = result.equilibrium
    converged = np.asarray(eq.converged)
    codes = np.asarray(eq.code)
    assert np.all(np.isfinite(np.asarray(eq.slip)[converged]))
    assert np.all(np.isnan(np.asarray(eq.slip)[~converged]))
    assert np.max(np.abs(np.asarray(eq.residual)[converged])) < 1e-9
    assert set(np.unique(codes[~converged])) <= {1, 2, 3, 4}
    # where the effective slope nears the friction angle the rover cannot hold
    eff = np.degrees(result.slopes[:, None, None] - result.rolls[None, :, None])
    eff = np.broadcast_to(eff, codes.shape)
    assert np.all(converged[eff <= 30.0])
    assert np.all(codes[eff >= 37.0] == 1)


def test_tipped_rover_is_reported():
    tall = ROVER.replace(lh=0.6)  # tips when Ld·cosα ≤ Lh·sinα: α ≥ atan(0.275/0.6) ≈ 24.6°
    eq = tj.solve_equilibrium(tall, SOIL, jnp.radians(jnp.array([10.0, 28.0])), 0.0)
    assert np.asarray(eq.code).tolist() == [0, 2]
    assert np.isnan(float(eq.slip[1]))


def test_bad_element_does_not_poison_the_batch():
    slopes = jnp.radians(jnp.array([15.0, 29.0, 20.0]))
    rolls = jnp.radians(jnp.array([5.0, -10.0, 10.0]))
    batch = tj.solve_equilibrium(ROVER, SOIL, slopes, rolls)
    assert np.asarray(batch.code).tolist()[1] == 1
    for i in (0, 2):
        one = tj.solve_equilibrium(ROVER, SOIL, slopes[i], rolls[i])
        assert float(batch.slip[i]) == pytest.approx(float(one.slip), rel=1e-8, abs=1e-12)


def test_warm_start_takes_fewer_iterations():
    cold = tj.solve_equilibrium(ROVER, SOIL, deg(20), deg(8))
    warm = tj.solve_equilibrium(ROVER, SOIL, deg(20), deg(8.5), init=cold)
    again = tj.solve_equilibrium(ROVER, SOIL, deg(20), deg(8.5))
    assert int(warm.iterations) < int(again.iterations)
    assert float(warm.slip) == pytest.approx(float(again.slip), rel=1e-8)


def test_input_validation():
    with pytest.raises(ValueError, match="terrajax.Rover"):
        tj.solve_equilibrium("rover", SOIL, 0.1, 0.0)
    with pytest.raises(ValueError, match="slope"):
        tj.solve_equilibrium(ROVER, SOIL, 2.0, 0.0)
    with pytest.raises(ValueError, match="broadcast"):
        tj.solve_equilibrium(ROVER, SOIL, jnp.zeros(3), jnp.zeros(2))
    with pytest.raises(ValueError, match="Rover.mass"):
        tj.Rover.el_dorado_2a(mass=-1.0)


def test_against_scipy_reference_solve():
    """fsolve on an independent plain-NumPy model agrees with the library's equilibrium."""
    p = ref.soil_dict(SOIL)
    conditions = [(10.0, 0.0), (20.0, 5.0), (15.0, 20.0)]
    slopes = jnp.radians(jnp.array([c[0] for c in conditions]))
    rolls = jnp.radians(jnp.array([c[1] for c in conditions]))
    eq = tj.solve_equilibrium(ROVER, SOIL, slopes, rolls)
    for i, (slope, roll) in enumerate(conditions):
        guess = [float(eq.sinkage_uphill[i]) * 1.1, float(eq.sinkage_downhill[i]) * 0.9,
                 float(eq.slip[i]) + 0.02, float(eq.slip_angle[i]) * 0.8]
        z, res = ref.solve_equilibrium(p, 0.1, 0.1, 23.8, 0.275, 0.275, 0.187, deg(slope),
                                       deg(roll), guess)
        assert np.max(np.abs(res)) < 1e-7
        assert z[2] == pytest.approx(float(eq.slip[i]), abs=2e-4)
        assert z[3] == pytest.approx(float(eq.slip_angle[i]), abs=deg(0.02))
        assert z[0] == pytest.approx(float(eq.sinkage_uphill[i]), abs=5e-5)
        assert z[1] == pytest.approx(float(eq.sinkage_downhill[i]), abs=5e-5)


SOIL_FIELDS = ("c", "phi", "rho", "kc", "kphi", "n", "a0", "a1", "k", "ca", "delta", "lam",
               "gravity")


@jax.jit
def _slips(soil, rover, slope, roll):
    eq = tj.solve_equilibrium(rover, soil, slope, roll)
    return jnp.stack([eq.slip, eq.slip_angle])


@pytest.mark.slow
def test_implicit_gradients_match_finite_differences():
    """d(s, β)/d(every Soil field, roll, slope, mass) against central differences."""
    soil = tj.Soil.toyoura(c=150.0, ca=120.0, delta=deg(12.0), kc=10.0)
    rover = ROVER.replace(mass=26.0)
    slope, roll = deg(17.0), deg(6.0)
    jac_soil, jac_rover, jac_slope, jac_roll = jax.jacfwd(_slips, argnums=(0, 1, 2, 3))(
        soil, rover, slope, roll)
    rev = jax.jacrev(_slips, argnums=0)(soil, rover, slope, roll)

    def central(f, x, h):
        return (np.asarray(f(x + h)) - np.asarray(f(x - h))) / (2 * h)

    checks = []
    for field in SOIL_FIELDS:
        value = np.asarray(getattr(soil, field), dtype=float)
        for idx in np.ndindex(value.shape):
            h = 1e-4 * max(abs(float(value[idx])), 1e-2)

            def f(v, field=field, idx=idx, value=value):
                new = value.copy()
                new[idx] = v
                return _slips(soil.replace(**{field: new}), rover, slope, roll)

            fd = central(f, float(value[idx]), h)
            checks.append((field, fd, np.asarray(getattr(jac_soil, field))[(...,) + idx],
                           np.asarray(getattr(rev, field))[(...,) + idx]))
    checks.append(("mass", central(lambda m: _slips(soil, rover.replace(mass=m), slope, roll),
                                   26.0, 1e-4), np.asarray(jac_rover.mass), None))
    checks.append(("slope", central(lambda a: _slips(soil, rover, a, roll), slope, 1e-6),
                   np.asarray(jac_slope), None))
    checks.append(("roll", central(lambda r: _slips(soil, rover, slope, r), roll, 1e-6),
                   np.asarray(jac_roll), None))
    for name, fd, fwd, bwd in checks:
        scale = np.maximum(np.abs(fd), 1e-3 * np.max(np.abs(fd)) + 1e-12)
        assert np.all(np.abs(fwd - fd) / scale < 1e-5), (name, fd, fwd)
        if bwd is not None:
            np.testing.assert_allclose(bwd, fwd, rtol=1e-9, atol=1e-14)


@pytest.mark.slow
def test_sweep_on_two_forced_host_devices_matches_one_device():
    script = textwrap.dedent("""
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import terrajax as tj
        assert len(jax.devices()) == 2, jax.devices()
        rover, soil = tj.Rover.el_dorado_2a(), tj.Soil.toyoura()
        args = (rover, soil, np.radians([10.0, 20.0]), np.radians([0.0, 7.0, 14.0]), [23.8])
        two = tj.sweep(*args)
        one = tj.sweep(*args, devices=jax.devices()[:1])
        np.testing.assert_array_equal(np.asarray(two.equilibrium.code),
                                      np.asarray(one.equilibrium.code))
        np.testing.assert_allclose(np.asarray(two.equilibrium.slip),
                                   np.asarray(one.equilibrium.slip), rtol=1e-10)
        print("OK", two.equilibrium.slip.shape)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "OK (2, 3, 1)" in out.stdout


@pytest.mark.slow
def test_float32_path_raises_no_warnings():
    """In float32 (x64 off, as `benchmarks/equilibrium.py` runs it) the batch solve in
    chunked passes, the wheel forces and the sinkage for a load raise no warning from JAX,
    equinox or terrajax (a float64 constant truncated, a scatter of mixed types), and most
    conditions converge in float32."""
    script = textwrap.dedent("""
        import warnings
        for module in ("jax", "equinox", "terrajax"):
            warnings.filterwarnings("error", module=module)
        warnings.filterwarnings("error", category=FutureWarning)
        import jax, numpy as np
        jax.config.update("jax_enable_x64", False)
        import terrajax as tj
        rover, soil, wheel = tj.Rover.el_dorado_2a(), tj.Soil.toyoura(), tj.Wheel.el_dorado_2a()
        rng = np.random.default_rng(0)
        n = 300  # more than one pass chunk (`_newton.PASS_CHUNK`)
        cond = (np.radians(rng.uniform(0, 30, n)), np.radians(rng.uniform(-10, 31, n)),
                rng.uniform(15, 45, n))
        eq = tj.solve_conditions(rover, soil, *cond, chunk_size=n)
        assert eq.slip.dtype == np.float32, eq.slip.dtype
        h = tj.sinkage_for_load(soil, wheel, 60.0, 0.1, 0.0)
        f = tj.wheel_forces(soil, wheel, h, 0.1, -0.1)
        assert f.dtype == np.float32 and np.all(np.isfinite(f))
        print("OK", float(np.mean(eq.converged)))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=600, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout.split()[-1]) > 0.9, out.stdout


@pytest.mark.slow
def test_coupled_axles_share_slip_and_balance_the_whole_rover():
    """`solve_axles` (the traverses' plant): with the same terrain under both axles each
    axle satisfies Eq. 8 on its own (the single-rover equilibrium); with a loose patch under
    the rear axle the firm front axle pulls more than its half, and every per-axle equation
    and the whole-rover drawbar balance hold."""
    import equinox as eqx

    from terrajax._axles import solve_axles
    from terrajax._equilibrium import residual

    rover = tj.Rover.el_dorado_2b()
    firm = tj.Soil.toyoura()
    loose = firm.replace(kphi=0.5 * float(firm.kphi), k=1.5 * float(firm.k))
    slope, roll, grade = math.radians(20.0), math.radians(5.0), math.radians(4.0)
    soils = jax.tree_util.tree_map(lambda *v: jnp.stack([jnp.stack(v[:2]), jnp.stack(v[2:])]),
                                   firm, firm, firm, loose)  # (case, axle)
    two = jnp.full(2, 1.0)

    @jax.jit
    def solve(soil_pair):
        return solve_axles(rover, soil_pair, slope * two, roll * two, grade * two,
                            jnp.zeros((2, 4)), jnp.zeros(2, bool), tj.Quadrature(), 40, 1e-10)

    eq = jax.vmap(solve)(soils)
    assert np.all(np.asarray(eq.converged))
    np.testing.assert_array_equal(np.asarray(eq.slip[:, 0]), np.asarray(eq.slip[:, 1]))
    axle_residual = eqx.filter_jit(lambda soil, x: residual(rover, soil, slope, roll, x,
                                                            grade=grade))
    half_tilt = 0.5 * rover.wheel.width * abs(math.tan(roll))

    def residuals(case, axle, soil):
        x = jnp.array([jnp.log(eq.sinkage_uphill[case, axle] + half_tilt),
                       jnp.log(eq.sinkage_downhill[case, axle] + half_tilt),
                       eq.slip[case, axle], eq.slip_angle[case, axle]])
        return np.asarray(axle_residual(soil, x))

    for axle in range(2):  # the same terrain: each axle is the single-rover equilibrium
        assert np.max(np.abs(residuals(0, axle, firm))) < 1e-9
    front, rear = residuals(1, 0, firm), residuals(1, 1, loose)
    assert np.max(np.abs(front[[0, 1, 3]])) < 1e-9 and np.max(np.abs(rear[[0, 1, 3]])) < 1e-9
    assert front[2] > 1e-3 > -1e-3 > rear[2]  # the firm axle pulls more than its half ...
    assert abs(0.5 * (front[2] + rear[2])) < 1e-9  # ... and the rover as a whole balances
    assert float(eq.slip[1, 0]) > float(eq.slip[0, 0])  # the loose patch costs slip


@pytest.mark.slow
def test_coupled_axles_jacobian_equals_jacfwd_of_their_equations():
    """The traverses' Newton step: the 7 × 7 Jacobian of the coupled axles, assembled from
    each axle's own tangents, is `jax.jacfwd` of the coupled equations, with two different
    soils, cross slopes, rolls and grades under the axles."""
    from terrajax import _axles
    from terrajax._equilibrium import residual, residual_and_jacobian

    rover = tj.Rover.el_dorado_2b()
    firm = tj.Soil.toyoura()
    loose = firm.replace(kphi=0.5 * float(firm.kphi), k=1.5 * float(firm.k))
    soils = jax.tree_util.tree_map(lambda *v: jnp.stack(v), firm, loose)
    slopes, rolls, grades = (jnp.radians(jnp.array(v)) for v in ((20.0, 12.0), (5.0, -3.0),
                                                                   (4.0, -2.0)))
    rule = tj.Quadrature()
    z = jnp.array([math.log(0.02), math.log(0.025), -0.05, math.log(0.015), math.log(0.03),
                   0.04, 0.2])

    def equations(z):
        return _axles._coupled(_axles._per_axle(residual, rover, soils, slopes, rolls, grades,
                                                z, rule))

    per_axle, res, _ = _axles._per_axle(residual_and_jacobian, rover, soils, slopes, rolls,
                                        grades, z, rule)
    jac = _axles._coupled_jacobian(per_axle)
    reference = jax.jacfwd(equations)(z)
    np.testing.assert_allclose(jac, reference, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(jac) == 0, np.asarray(reference) == 0)
    np.testing.assert_allclose(_axles._coupled(res), equations(z), rtol=0, atol=1e-15)


@pytest.mark.slow
def test_structured_jacobian_equals_jacfwd_of_the_residual():
    from terrajax._equilibrium import residual, residual_and_jacobian

    soil = tj.Soil.regolith_simulant()
    x = jnp.array([math.log(0.02), math.log(0.025), 0.2, -0.05])
    for slope, roll, grade in ((0.3, 0.1, 0.0), (0.2, 0.3, 0.05), (0.1, -0.1, 0.0)):
        reference = jax.jacfwd(lambda z, a=slope, p=roll, g=grade: residual(
            ROVER, soil, a, p, z, grade=g))(x)
        jac, res, _ = residual_and_jacobian(ROVER, soil, slope, roll, x, tj.Quadrature(),
                                            grade)
        np.testing.assert_allclose(jac, reference, rtol=0, atol=1e-12)
        # The same residual, compiled as another program (inside the tangent computation):
        # XLA may order its sums differently there, so equal to a few ulp, not bit for bit.
        np.testing.assert_allclose(res, residual(ROVER, soil, slope, roll, x, grade=grade),
                                   rtol=0, atol=1e-15)


@pytest.mark.slow
def test_chunked_batch_follows_each_condition_alone():
    """A batch larger than one pass chunk: every condition takes the iterations and
    reaches the root it would in a plain vmapped loop."""
    from terrajax._newton import PASS_CHUNK as _PASS_CHUNK

    rng = np.random.default_rng(3)
    n = _PASS_CHUNK + 44
    slope, roll = np.radians(rng.uniform(0, 30, n)), np.radians(rng.uniform(-10, 31, n))
    mass = rng.uniform(15, 45, n)
    batch = tj.solve_conditions(ROVER, SOIL, slope, roll, mass)
    # 4–6 iterations at the smoothest regularisation, 1–3 for each later stage
    assert np.median(np.asarray(batch.iterations)) <= 9

    def alone(a, p, m):
        rover = tj.Rover.el_dorado_2a(mass=m)
        return tj.solve_equilibrium(rover, SOIL, a, p)

    single = jax.jit(jax.vmap(alone))(jnp.asarray(slope[:64]), jnp.asarray(roll[:64]),
                                      jnp.asarray(mass[:64]))
    np.testing.assert_array_equal(np.asarray(batch.code)[:64], np.asarray(single.code))
    np.testing.assert_array_equal(np.asarray(batch.iterations)[:64],
                                  np.asarray(single.iterations))
    np.testing.assert_allclose(np.asarray(batch.slip)[:64], np.asarray(single.slip),
                               rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("mass,slope,soil_name", [(23.8, 10.0, "toyoura"),
                                                   (33.8, 20.0, "sandbox")])
def test_levelled_rover_reaches_the_unregularised_limit(mass, slope, soil_name):
    """At ψh = α no sidewall face moves into the soil (β = 0): the reference model's sidewall
    forces vanish, and its levelled equilibrium is the balance of the bottom stresses alone,
    solved by bisection in the independent reference. The library's regularised model (shear
    direction and face switch smoothed, the skid's breakpoints ±θ0 in the quadrature) must
    land within 5e-4 of it, also on a soil with δ = 15° and c_a = 250 Pa, where the one-sided
    limits β → 0∓ differ from it by up to 0.0018 in s."""
    from terrajax._synthetic import true_soil

    soil = SOIL if soil_name == "toyoura" else true_soil()
    p = ref.soil_dict(soil)
    _, _, limit = ref.levelled_equilibrium(p, 0.1, 0.1, mass, 0.275, 0.275, 0.187, deg(slope))
    eq = tj.solve_equilibrium(ROVER.replace(mass=mass), soil, deg(slope), deg(slope))
    assert bool(eq.converged)
    assert abs(float(eq.slip) - limit) < 5e-4, (float(eq.slip), limit)
    assert abs(math.degrees(float(eq.slip_angle))) < 0.02
