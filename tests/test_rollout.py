"""Rollouts: closed-form plane cases, failure statuses, batches, implicit gradients."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj

DEG = math.pi / 180.0
ROVER = tj.Rover.el_dorado_2b()
SOIL = tj.Soil.toyoura()
STEPS = 6


def plane(slope_deg, soil=SOIL, uphill=+1):
    """A uniform plane, uphill towards +Y (uphill=+1) or −Y, on a small grid."""
    xs = np.linspace(-2.0, 8.0, 21)
    ys = np.linspace(-5.0, 5.0, 21)
    height = uphill * ys[:, None] * math.tan(slope_deg * DEG) + 0.0 * xs[None, :]
    return tj.Terrain.from_maps(height, origin=(-2.0, -5.0), spacing=(0.5, 0.5),
                                soil_firm=soil, soil_loose=soil)


def run(terrain, rover=ROVER, controller=None, pose=None, steps=STEPS, goal_x=100.0):
    # A goal out of reach by default: every plane test shares one compilation.
    controller = tj.open_loop(0.05, rover=rover) if controller is None else controller
    pose = tj.Pose(0.0, 0.0, 0.0) if pose is None else pose
    return tj.rollout(rover, terrain, controller, pose, steps, 1.0, goal_x=goal_x)


@pytest.mark.slow
def test_plane_side_slope_matches_the_static_equilibrium():
    # Open loop on a uniform 15° plane: every step is the equilibrium of Eq. 3–8 at α = 15°,
    # so the rover moves u = v0(1 − s) along X and u·tanβ across the slope, i.e.
    # u·tanβ·cos α in horizontal Y, and does not turn.
    tr = run(plane(15.0))
    eq = tj.solve_equilibrium(ROVER, SOIL, 15 * DEG, 0.0)
    u = 0.05 * (1 - float(eq.slip))
    k = np.arange(1, STEPS + 1)
    np.testing.assert_allclose(np.asarray(tr.x), k * u, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(tr.y),
                               k * u * math.tan(float(eq.slip_angle)) * math.cos(15 * DEG),
                               rtol=1e-7)
    np.testing.assert_allclose(np.asarray(tr.heading), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.slip), float(eq.slip), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(tr.roll), 15 * DEG, rtol=1e-12)  # IMU: lying on it
    np.testing.assert_allclose(np.asarray(tr.cross_slope), 15 * DEG, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.grade), 0.0, atol=1e-14)
    assert np.all(np.asarray(tr.status) == 0)


def test_mirrored_plane_slides_the_other_way():
    a = run(plane(15.0, uphill=+1))
    b = run(plane(15.0, uphill=-1))
    np.testing.assert_allclose(np.asarray(b.y), -np.asarray(a.y), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=1e-9)


def test_flat_ground_goes_straight():
    tr = run(plane(0.0))
    np.testing.assert_allclose(np.asarray(tr.y), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.slip_angle), 0.0, atol=1e-9)


def test_heading_uphill_adds_grade_and_slip():
    # Heading 20° uphill on a 15° plane: grade = atan(tan15°·sin20°), cross slope
    # atan2 of the left tangent: the equilibrium needs more drawbar pull than on the contour.
    tr = run(plane(15.0), pose=tj.Pose(0.0, 0.0, 20 * DEG), steps=STEPS)
    grade = math.atan(math.tan(15 * DEG) * math.sin(20 * DEG))
    assert float(tr.grade[0, 0]) == pytest.approx(grade, rel=1e-9)
    flat = run(plane(15.0))
    assert float(tr.slip[0, 0]) > float(flat.slip[0, 0]) + 0.02


def test_too_steep_slides_and_stops_without_nan():
    # Toyoura sand cannot hold the rover across 40° (no equilibrium: β runs away).
    tr = run(plane(40.0))
    assert tr.status_names() == "slid"
    for leaf in jax.tree_util.tree_leaves(tr):
        assert np.all(np.isfinite(np.asarray(leaf)))
    np.testing.assert_allclose(np.asarray(tr.x), 0.0, atol=0)  # it stopped where it was


def test_tipping_rover_is_flagged():
    # The COG so high that the uphill wheels lift at 25° (Ld·cosα ≤ Lh·sinα).
    rover = ROVER.replace(lh=0.7)
    tr = run(plane(25.0), rover=rover)
    assert tr.status_names() == "tipped"
    assert np.all(np.isfinite(np.asarray(tr.y)))


def test_arrives_at_the_goal_and_stops():
    tr = run(plane(10.0), goal_x=0.1)
    status = np.asarray(tr.status)
    assert tr.status_names() == "arrived"
    first = int(np.argmax(status == 1))
    assert np.all(status[first:] == 1)
    assert np.all(np.asarray(tr.x[first:]) == float(tr.x[first]))


@pytest.mark.slow
def test_roll_control_levels_the_rover_on_a_plane():
    # 15° plane, exact dead band: the legs move at 10 mm/s until |ψ| < ψε = 2.5°.
    ctrl = tj.roll_controller(rover=ROVER)
    tr = run(plane(15.0), controller=ctrl, steps=12)
    roll = np.degrees(np.asarray(tr.roll))
    assert roll[0] == pytest.approx(15 - math.degrees(math.atan(0.02 / 0.55)), abs=1e-9)
    assert abs(roll[-1]) <= 2.5
    assert abs(float(tr.slip_angle[-1, 0])) < abs(float(tr.slip_angle[0, 0]))


def test_rollout_rejects_bad_arguments():
    with pytest.raises(ValueError, match="steps"):
        run(plane(10.0), steps=0)
    with pytest.raises(ValueError, match="controller"):
        tj.rollout(ROVER, plane(10.0), object(), tj.Pose(0.0, 0.0, 0.0), 3)
    with pytest.raises(ValueError, match="Pose"):
        tj.rollout(ROVER, plane(10.0), tj.open_loop(), (0.0, 0.0, 0.0), 3)
    with pytest.raises(ValueError, match="dt"):
        tj.rollout(ROVER, plane(10.0), tj.open_loop(), tj.Pose(0.0, 0.0, 0.0), 3, dt=0.0)


@pytest.mark.slow
def test_traverse_batch_on_dunes_has_no_nan_and_equals_single_rollouts():
    # The steep half of four dunes (x from 4 m), uncontrolled: some rovers may lose
    # equilibrium; each is flagged, nothing is NaN, and the batch equals the single runs.
    terrains = tj.dunes(jnp.arange(4))
    ctrl = tj.open_loop(rover=ROVER)
    start = tj.Pose(4.0, -1.0, 0.0)
    tr = tj.traverse(ROVER, terrains, ctrl, start, 30, 1.0, chunk_steps=10)  # one by one
    vmapped = tj.traverse(ROVER, terrains, ctrl, start, 30, 1.0, chunk_steps=10, group_size=4)
    for leaf in jax.tree_util.tree_leaves(tr):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert set(tr.status_names()) <= set(tj.STATUS_CODES.values())
    single = tj.rollout(ROVER, tj.dune(3), ctrl, start, 30, 1.0)
    np.testing.assert_allclose(np.asarray(tr.y[3]), np.asarray(single.y), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(vmapped.y), np.asarray(tr.y), rtol=0, atol=1e-10)
    np.testing.assert_array_equal(np.asarray(vmapped.status), np.asarray(tr.status))


@pytest.mark.slow
def test_gradients_of_deviation_match_finite_differences():
    """d(final Y)/d(every controller parameter) through 8 steps of the closed loop, by the
    implicit equilibrium, against float64 central differences of the whole rollout."""
    terrain = tj.dune(3)
    ctrl = tj.combine(
        tj.roll_controller(leg_speed=0.05, rover=ROVER, dead_band_width=0.5 * DEG),
        tj.yaw_controller(k_p=0.1, k_i=0.005, k_d=0.2, rover=ROVER))
    pose = tj.Pose(4.0, -0.5, 0.1)

    def final_y(c):
        return tj.rollout(ROVER, terrain, c, pose, 8, 1.0).y[-1]

    grads = eqx.filter_grad(final_y)(ctrl)
    checked = 0
    for part, names in (("roll", ("psi_d", "c_r", "psi_eps")),
                        ("yaw", ("k_p", "k_i", "k_d", "speed"))):
        for name in names:
            value = float(getattr(getattr(ctrl, part), name))
            h = 1e-6 * max(abs(value), 1e-2)

            def at(v, part=part, name=name):
                # a strongly typed leaf like the original: no recompilation per call
                c = eqx.tree_at(lambda c: getattr(getattr(c, part), name), ctrl,
                                jnp.array(v, dtype=float))
                return float(final_y(c))

            fd = (at(value + h) - at(value - h)) / (2 * h)
            g = float(getattr(getattr(grads, part), name))
            assert np.isfinite(g)
            assert g == pytest.approx(fd, rel=1e-5, abs=1e-9), (part, name)
            checked += abs(g) > 1e-6
    assert checked >= 6  # the deviation really depends on them


@pytest.mark.slow
def test_controllers_vmap_inside_rollouts():
    gains = jnp.array([0.0, 0.3])
    terrain = plane(15.0)

    def final_heading(k):
        c = tj.yaw_controller(k_p=k, rover=ROVER)
        return tj.rollout(ROVER, terrain, c, tj.Pose(0.0, 0.0, 10 * DEG), STEPS, 1.0).heading

    headings = jax.vmap(final_heading)(gains)
    # without gain the heading stays at 10°, with it the yaw error decays
    np.testing.assert_allclose(np.asarray(headings[0]), 10 * DEG, atol=1e-12)
    assert float(headings[1, -1]) < 10 * DEG


@pytest.mark.slow
def test_a_levelled_axle_whose_branch_folds_away_finds_the_other_equilibrium():
    """Dune 12 with roll + yaw control, step 109: the front axle on a 20.5° cross slope,
    tilted 3° beyond level, slides uphill at β ≈ 0.1°, inside the sidewall face switch's band.
    There the branch the continuation stages follow folds away as the band narrows, but the
    equilibrium past the band (β ≈ 0.65°, the passive uphill face lifting the wheel) exists;
    the solver's restart from the cold start at the last stage reaches it (without it this
    solve ended in `no_equilibrium` and the rover stopped as `slid`)."""
    from terrajax._axles import solve_axles
    from terrajax._terrain import dune_soils
    from terrajax._wheel import DEFAULT_QUADRATURE

    rover = tj.Rover.el_dorado_2b()
    firm, loose = dune_soils()
    soils = jax.tree_util.tree_map(
        lambda a, b: jnp.stack([(1 - 0.00024752) * a + 0.00024752 * b,
                                (1 - 0.0002607) * a + 0.0002607 * b]), firm, loose)
    crosses = jnp.radians(jnp.array([20.51668647, 24.22565781]))
    grades = jnp.radians(jnp.array([1.8531871, 3.08040918]))
    rolls = jnp.radians(jnp.array([23.575, 23.575]))
    eq = solve_axles(rover, soils, crosses, rolls, grades, jnp.zeros((2, 4)),
                     jnp.zeros(2, bool), DEFAULT_QUADRATURE, 40, 1e-9)
    assert bool(jnp.all(eq.converged))
    assert 0.5 < math.degrees(float(eq.slip_angle[0])) < 1.0
    assert np.max(np.abs(np.asarray(eq.residual))) < 1e-9
