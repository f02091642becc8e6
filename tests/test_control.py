"""Controllers (Eq. 32–40) against hand-computed cases from the equations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj

DEG = math.pi / 180.0


def measure(roll_deg=0.0, heading_deg=0.0, dt=1.0):
    return tj.Measurement(roll=roll_deg * DEG, heading_error=heading_deg * DEG, dt=dt)


def test_table5_defaults():
    roll = tj.roll_controller()
    yaw = tj.yaw_controller()
    assert float(roll.psi_d) == 0.0
    assert float(roll.c_r) == pytest.approx(4.4e-3 / DEG)  # 4.4 mm/deg
    assert float(roll.psi_eps) == pytest.approx(2.5 * DEG)
    assert (float(yaw.k_p), float(yaw.k_i), float(yaw.k_d)) == (0.1, 0.0, 0.0)


def test_roll_outside_dead_band_moves_legs_by_cr_times_error():
    # ψ = 5° (right side down): ψe = −5°, Δp_r = −Cr·ψe = +22 mm, Δp_l = −22 mm (Eq. 33).
    ctrl = tj.roll_controller(leg_speed=1.0)  # no rate limit in this case
    command, state = ctrl.step(ctrl.init(), measure(roll_deg=5.0))
    assert float(command.leg_right) == pytest.approx(0.022, rel=1e-12)
    assert float(command.leg_left) == pytest.approx(-0.022, rel=1e-12)
    assert float(state.leg_right) == pytest.approx(0.022, rel=1e-12)
    # The displacement accumulates: a second step at the same reading adds another 22 mm.
    command, _ = ctrl.step(state, measure(roll_deg=5.0))
    assert float(command.leg_right) == pytest.approx(0.044, rel=1e-12)


def test_roll_inside_dead_band_does_not_move():
    ctrl = tj.roll_controller(leg_speed=1.0)
    for roll_deg in (2.4, -2.4, 0.0):
        command, _ = ctrl.step(ctrl.init(0.01, -0.01), measure(roll_deg=roll_deg))
        assert float(command.leg_right) == 0.01 and float(command.leg_left) == -0.01


def test_roll_desired_angle_and_sign():
    # ψd = 10°, ψ = 0°: ψe = +10°, Δp_r = −44 mm (tilt the other way).
    ctrl = tj.roll_controller(psi_d=10 * DEG, leg_speed=1.0)
    command, _ = ctrl.step(ctrl.init(), measure(roll_deg=0.0))
    assert float(command.leg_right) == pytest.approx(-0.044, rel=1e-12)
    assert float(command.leg_left) == pytest.approx(0.044, rel=1e-12)


def test_roll_actuator_speed_and_travel_limits():
    ctrl = tj.roll_controller(leg_speed=0.01, leg_travel=0.05)
    command, state = ctrl.step(ctrl.init(), measure(roll_deg=20.0, dt=0.5))
    assert float(command.leg_right) == pytest.approx(0.005)  # 10 mm/s for 0.5 s
    state = ctrl.init(0.048, -0.048)
    command, _ = ctrl.step(state, measure(roll_deg=20.0, dt=1.0))
    assert float(command.leg_right) == pytest.approx(0.05)  # clipped at the travel
    assert float(command.leg_left) == pytest.approx(-0.05)


def test_default_roll_controller_saturates_at_31_degrees_on_ii_b():
    """Driven against a roll it cannot cancel (40°), Table 5's controller ramps its legs at
    10 mm/s, stops at the travel, and then tilts El-Dorado-II-B (its tread from Table 4,
    `Rover.el_dorado_2b`) by the paper's ±31°: the legs' limit and the rover agree."""
    rover = tj.Rover.el_dorado_2b()
    ctrl = tj.roll_controller(rover=rover)

    def step(state, _):
        command, state = ctrl.step(state, measure(roll_deg=40.0, dt=1.0))
        return state, command.leg_right - command.leg_left

    _, spread = jax.lax.scan(step, ctrl.init(), None, length=30)
    spread = np.asarray(spread)
    assert np.allclose(np.diff(spread[:10]), 0.020, atol=1e-12)  # both legs at 10 mm/s
    assert np.all(np.diff(spread) >= -1e-15) and spread[-1] == spread[-5]  # saturated
    tilt = math.atan(spread[-1] / float(rover.tread))
    assert tilt == pytest.approx(31 * DEG, abs=0.01 * DEG)


def test_smooth_dead_band_approaches_exact_rule():
    exact = tj.roll_controller(leg_speed=1.0)
    smooth = tj.roll_controller(leg_speed=1.0, dead_band_width=0.01 * DEG)
    for roll_deg in (0.5, 2.0, 3.0, 8.0):
        a, _ = exact.step(exact.init(), measure(roll_deg=roll_deg))
        b, _ = smooth.step(smooth.init(), measure(roll_deg=roll_deg))
        assert float(b.leg_right) == pytest.approx(float(a.leg_right), abs=1e-9)
    # and its gradient with respect to ψε is finite and non-zero near the edge of the band
    wide = 0.5 * DEG

    def leg(psi_eps):
        c = tj.roll_controller(psi_eps=psi_eps, leg_speed=1.0, dead_band_width=wide)
        return c.step(c.init(), measure(roll_deg=2.6))[0].leg_right

    g = jax.grad(leg)(2.5 * DEG)
    assert np.isfinite(g) and g < 0


def test_yaw_straight_at_zero_error():
    ctrl = tj.yaw_controller(speed=0.05, wheel_radius=0.104)
    command, _ = ctrl.step(ctrl.init(), measure(heading_deg=0.0))
    np.testing.assert_array_equal(np.asarray(command.steering), 0.0)
    np.testing.assert_allclose(np.asarray(command.wheel_speed), 0.05 / 0.104, rtol=1e-14)
    assert float(command.curvature) == 0.0


def test_yaw_hand_computed_turn():
    # θe = 10°: ω0 = −0.1·(10°) = −0.017453 rad/s (Eq. 35), ρ0 = v0/ω0 = −2.8648 m (Eq. 36),
    # a right turn. With l = 0.6, d = 0.55 (Eq. 37 in the left-positive convention):
    #   front left  δ = atan(0.3 / (ρ0 − 0.275)) = atan(0.3 / −3.1398) → −5.458°
    #   front right δ = atan(0.3 / (ρ0 + 0.275)) = atan(0.3 / −2.5898) → −6.608°
    # (angles of the wheels pointing right), rear wheels the opposite.
    ctrl = tj.yaw_controller(k_p=0.1, speed=0.05, wheelbase=0.6, tread=0.55, wheel_radius=0.104)
    command, _ = ctrl.step(ctrl.init(), measure(heading_deg=10.0))
    omega0 = -0.1 * 10 * DEG
    rho0 = 0.05 / omega0
    assert float(command.yaw_rate) == pytest.approx(omega0, rel=1e-12)
    assert float(command.curvature) == pytest.approx(1 / rho0, rel=1e-12)
    fl = -math.atan(0.3 / abs(rho0 - 0.275))  # magnitudes of Eq. 37, signed to the right
    fr = -math.atan(0.3 / abs(rho0 + 0.275))
    np.testing.assert_allclose(np.asarray(command.steering), [fl, fr, -fl, -fr], rtol=1e-12)
    assert math.degrees(fl) == pytest.approx(-5.458, abs=1e-3)
    # Eq. 38–40: v_i = (ρ_i/ρ0)·v0/cos δ0, ρ_i = √((ρ0 ∓ d/2)² + (l/2)²), δ0 = atan(l/(2ρ0)).
    delta0 = math.atan(0.3 / rho0)
    rho_left = math.hypot(rho0 - 0.275, 0.3)
    rho_right = math.hypot(rho0 + 0.275, 0.3)
    v = [abs(r / rho0) * 0.05 / math.cos(delta0) for r in (rho_left, rho_right)]
    np.testing.assert_allclose(np.asarray(command.wheel_speed),
                               np.array([v[0], v[1], v[0], v[1]]) / 0.104, rtol=1e-12)
    # turning right, the left wheels are outside and run faster
    assert v[0] > v[1]


def test_yaw_pid_integral_and_derivative():
    ctrl = tj.yaw_controller(k_p=0.0, k_i=0.02, k_d=0.5, speed=0.05)
    state = ctrl.init()
    command, state = ctrl.step(state, measure(heading_deg=4.0, dt=2.0))
    # first step: ∫ = 4°·2 s, no derivative
    assert float(command.yaw_rate) == pytest.approx(-0.02 * 8 * DEG, rel=1e-12)
    command, state = ctrl.step(state, measure(heading_deg=6.0, dt=2.0))
    # ∫ = 8 + 12 deg·s, dθe/dt = 1 deg/s
    expected = -0.02 * 20 * DEG - 0.5 * 1 * DEG
    assert float(command.yaw_rate) == pytest.approx(expected, rel=1e-12)


def test_yaw_curvature_limit():
    ctrl = tj.yaw_controller(k_p=10.0, speed=0.05, max_curvature=1.0)
    command, _ = ctrl.step(ctrl.init(), measure(heading_deg=30.0))
    assert float(command.curvature) == pytest.approx(-1.0)


def test_combined_takes_legs_from_roll_and_steering_from_yaw():
    roll = tj.roll_controller(leg_speed=1.0)
    yaw = tj.yaw_controller()
    both = tj.combine(roll, yaw)
    m = measure(roll_deg=5.0, heading_deg=10.0)
    c, _ = both.step(both.init(), m)
    c_roll, _ = roll.step(roll.init(), m)
    c_yaw, _ = yaw.step(yaw.init(), m)
    assert float(c.leg_right) == float(c_roll.leg_right)
    np.testing.assert_array_equal(np.asarray(c.steering), np.asarray(c_yaw.steering))
    with pytest.raises(ValueError, match="RollController and a YawController"):
        tj.combine(yaw, roll)


def test_controllers_vmap_over_parameters():
    gains = jnp.array([0.05, 0.1, 0.2])
    ctrls = jax.vmap(lambda k: tj.yaw_controller(k_p=k))(gains)
    commands, _ = jax.vmap(lambda c: c.step(c.init(), measure(heading_deg=10.0)))(ctrls)
    np.testing.assert_allclose(np.asarray(commands.yaw_rate), -gains * 10 * DEG, rtol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(c_r=-1.0), "c_r"),
    (dict(psi_eps=-0.1), "psi_eps"),
    (dict(leg_speed=0.0), "leg_speed"),
    (dict(dead_band_width=0.0), "dead_band_width"),
    (dict(speed=0.0), "speed"),
])
def test_roll_controller_rejects_impossible_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tj.roll_controller(**kwargs)


def test_yaw_controller_rejects_negative_gain():
    with pytest.raises(ValueError, match="k_p"):
        tj.yaw_controller(k_p=-0.1)
