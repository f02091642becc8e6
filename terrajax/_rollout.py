"""The quasi-static plant and closed-loop rollouts as `lax.scan` (§4–5).

The paper gives no plant model for its field tests; this one is chosen to use exactly the
static model the paper validates, and nothing it does not:

1. **Quasi-static.** At 50 mm/s the rover's inertia is negligible (the kinetic energy is
   under 0.1 % of the work the soil does over one wheel radius), so at each step every axle is
   in the static equilibrium of Eq. 3–8 for the terrain under it; the time step only
   integrates the pose.
2. **Two axles, one chassis.** The front and the rear axle each carry half the rover (the
   paper's equal front/rear loads), each on the slope, grade and soil under its own centre,
   with its own vertical and lateral balance and its own slip angle, so uneven soil or slope
   gives different sideslip front and rear and turns the rover. The chassis is rigid and the
   wheels turn alike, so both axles share one slip ratio, and the drawbar pull balances for
   the whole rover: an axle on firm soil pulls one on a loose patch along (solved as one
   7-unknown Newton system, warm-started from the previous step). An earlier version solved
   the axles separately, each with its own slip ratio, and flagged a rover `stuck` as soon as
   one axle alone could not climb its half of the grade.
3. **Local frame.** From the height map's gradient under an axle and the heading θ: the grade
   along the heading (positive climbing; the drawbar pull must carry W·sin(grade), see
   `solve_equilibrium`) and the cross slope about the heading (positive when the left side is
   higher). Where the right side is higher the axle is solved mirrored.
4. **Roll.** The legs' displacements give the roll relative to the terrain,
   ψh = atan((leg_right − leg_left)/tread) (toward the uphill side when the left is uphill);
   the IMU reads the absolute roll ψ = cross slope − ψh.
5. **Kinematics.** Each axle moves at u = v0·(1 − s) along the heading and u·tan β across it
   (β < 0 downhill). The body moves at the mean of the two axles; the yaw rate is the steering's
   κ·u plus the front–rear difference of lateral speed over the wheelbase. The pose integrates
   with forward Euler in the horizontal plane (velocities on the surface projected onto it).
6. **Stopping.** A rover whose equilibrium fails stops where it is and is flagged: `stuck`
   (no equilibrium for want of drawbar pull, s → 1), `slid` (the lateral balance fails, β
   running away, or the wheels cannot brake on a downhill grade: the soil cannot hold the
   rover, which would slide off; a static model cannot follow it), `tipped`,
   `off_map`, `solver_failed`;
   `arrived` when it reaches `goal_x`. Its pose and slips then stay at their last values, so
   nothing downstream sees NaN.

Units: SI and radians throughout.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._axles import solve_axles
from ._control import Measurement
from ._distributed import gather_items, my_items, own_devices
from ._equilibrium import NO_EQUILIBRIUM, TIPPED, unknowns_of
from ._errors import InputError
from ._params import Rover, as_float_array
from ._quadrature import Quadrature
from ._results import ROLLOUT_STATUS
from ._terrain import Terrain
from ._typing import ArrayLike, Callback
from ._wheel import DEFAULT_QUADRATURE

__all__ = ["Pose", "Trajectory", "rollout", "traverse", "STATUS_CODES", "downhill_deviation"]

#: Status codes of a rollout (`Trajectory.status`; their meanings: `ROLLOUT_STATUS`).
DRIVING, ARRIVED, STUCK, TIPPED_OVER, OFF_MAP, SOLVER_FAILED, SLID = (
    ROLLOUT_STATUS.code(name) for name in (
        "driving", "arrived", "stuck", "tipped", "off_map", "solver_failed", "slid"))
STATUS_CODES = ROLLOUT_STATUS.names


class Pose(eqx.Module):
    """The rover's pose in the horizontal plane: `x`, `y` [m] of its centre, `heading` θ [rad]
    (counter-clockwise from +x, the desired direction)."""

    x: jax.Array = eqx.field(converter=as_float_array)
    y: jax.Array = eqx.field(converter=as_float_array)
    heading: jax.Array = eqx.field(converter=as_float_array)


class Trajectory(eqx.Module):
    """A rollout's time series; T = steps (leading batch axes under `vmap`).

    Entry k is the step from t_k to t_{k+1}: the pose at its end, the rest during it.

    - `time`: t_{k+1} [s], (T,).
    - `x`, `y`: centre position in the horizontal plane [m], (T,); `heading` θ [rad], (T,).
    - `roll`: absolute roll ψ the IMU reads, with the legs of this step [rad], (T,).
    - `roll_relative`: ψh from the legs [rad], (T,).
    - `slope`: the terrain's inclination under the centre, atan|∇Z| [rad], (T,).
    - `cross_slope`, `grade`: about and along the heading, per axle (front, rear) [rad], (T, 2).
    - `slip`: slip ratio s per axle [-], (T, 2); `slip_angle` β per axle [rad], (T, 2)
      (β < 0: sliding downhill).
    - `looseness`: soil weight w under each axle [-], (T, 2).
    - `legs`: (right, left) displacements [m], (T, 2).
    - `steering`: δ1..δ4 [rad], (T, 4); `wheel_speed`: ω1..ω4 [rad/s], (T, 4).
    - `yaw_rate_command`: ω0 [rad/s], (T,); `yaw_rate`: the rover's yaw rate [rad/s], (T,).
    - `iterations`: Newton iterations of the coupled axle solve (the same for both), (T, 2)
      (int).
    - `status`: (T,) int, see `STATUS_CODES`; once not `driving` it stays; a solve that ran
      out of Newton steps counts as `solver_failed`.
    """

    time: jax.Array
    x: jax.Array
    y: jax.Array
    heading: jax.Array
    roll: jax.Array
    roll_relative: jax.Array
    slope: jax.Array
    cross_slope: jax.Array
    grade: jax.Array
    slip: jax.Array
    slip_angle: jax.Array
    looseness: jax.Array
    legs: jax.Array
    steering: jax.Array
    wheel_speed: jax.Array
    yaw_rate_command: jax.Array
    yaw_rate: jax.Array
    iterations: jax.Array
    status: jax.Array

    def status_names(self):
        """The final status of each rollout as strings (NumPy array of the batch shape)."""
        return ROLLOUT_STATUS.names_of(np.asarray(self.status)[..., -1])


def downhill_deviation(trajectory: Trajectory, initial: Pose):
    """Downhill deviation at the end, y0 − y_final [m] (positive: ended below the start)."""
    return initial.y - trajectory.y[..., -1]


def _local_frame(gradient, heading):
    """(forward, left) unit tangents of the surface, grade and cross slope [rad].

    The surface normal is n ∝ (−∂Z/∂X, −∂Z/∂Y, 1), the forward tangent t ∝ (cos θ, sin θ,
    ∂Z/∂f) and the left tangent n × t; the grade is asin(t_z) and the cross slope
    atan2(left_z, n_z) (positive when the left side is higher)."""
    fx, fy = jnp.cos(heading), jnp.sin(heading)
    rise = gradient[0] * fx + gradient[1] * fy
    forward = jnp.stack([fx, fy, rise]) / jnp.sqrt(1.0 + rise * rise)
    normal = jnp.stack([-gradient[0], -gradient[1], jnp.ones_like(rise)])
    normal = normal / jnp.sqrt(jnp.sum(normal * normal))
    left = jnp.cross(normal, forward)
    grade = jnp.arctan(rise)
    cross = jnp.arctan2(left[2], normal[2])
    return forward, left, grade, cross


class _Carry(NamedTuple):
    """What one plant step hands the next (under `traverse`, each field gains a leading batch
    axis)."""

    pose: Pose  # x, y [m], heading [rad], each shape ()
    controller_state: object  # the controller's own state pytree (e.g. `RollState`)
    legs: jax.Array  # (2,) leg displacements (right, left) as last commanded [m]
    warm: jax.Array  # (2, 4) each axle's last solver unknowns (`unknowns_of`), warm start
    warm_ok: jax.Array  # (2,) bool: whether `warm` holds a converged solution
    status: jax.Array  # () int: DRIVING, ARRIVED, ... (`STATUS_CODES`)
    slip: jax.Array  # (2,) last converged slip ratio per axle [-]
    slip_angle: jax.Array  # (2,) last converged slip angle per axle, left positive [rad]
    time: jax.Array  # () elapsed time [s]


def _solve_with_retry(rover, quadrature, max_steps, tol, soils, crosses, grades,
                      roll_relative, x0, has_init):
    """Both axles' equilibrium (`solve_axles`), mirrored where the right side is uphill:
    (the `Equilibrium` (2,), the mirror signs (2,)).

    Attempt 0 starts from the previous step's solution. The branch followed from there can
    end (a fold: e.g. a tilted uphill wheel barely touching); attempt 1 then starts from the
    default guess, and the rover jumps to that equilibrium. Only a rover that still needs it
    iterates (`active`); one traced solve serves both attempts."""
    sides = jnp.where(crosses >= 0, 1.0, -1.0)
    args = (rover, soils, sides * crosses, sides * roll_relative, grades)

    def attempt(done, warm):
        eq = solve_axles(*args, x0, warm & has_init, quadrature, max_steps, tol, active=~done)
        return done | jnp.all(eq.converged), eq

    # The attempts' solutions are the scan's outputs, not its carry: the carry (whether
    # attempt 0 converged) has no derivative, so differentiating the scan traces one pass.
    _, both = jax.lax.scan(attempt, jnp.zeros((), bool), jnp.array([True, False]))
    first_done = jnp.all(both.converged[0])
    eq = jax.tree_util.tree_map(lambda v: jnp.where(first_done, v[0], v[1]), both)
    return eq, sides


def _next_status(eqs, status, inside, arrived):
    """The rover's status after a step: a stopped rover keeps its status; off the map, a
    failed solve (which balance failed, from the residual on the worse axle: the lateral one,
    or the longitudinal one with too little drawbar pull, stuck, or too much, slid; tipped;
    the solver's own failure), arrived, or still driving."""
    res = jnp.where(jnp.isfinite(eqs.residual), eqs.residual, 0.0)
    worst = res[jnp.argmax(jnp.max(jnp.abs(res), axis=1))]
    lost = jnp.where((jnp.abs(worst[3]) >= jnp.abs(worst[2])) | (worst[2] > 0), SLID, STUCK)
    codes = eqs.code
    failure = jnp.where(jnp.any(codes == TIPPED), TIPPED_OVER,
                        jnp.where(jnp.any(codes == NO_EQUILIBRIUM), lost, SOLVER_FAILED))
    all_ok = jnp.all(eqs.converged)
    return jnp.where(status != DRIVING, status,
                     jnp.where(~inside, OFF_MAP,
                               jnp.where(~all_ok, failure,
                                         jnp.where(arrived, ARRIVED, DRIVING))))


def _step_fn(rover, terrain, controller, dt, goal_x, quadrature, max_steps, tol):
    half_base = 0.5 * rover.wheelbase

    def step(carry, _):
        pose, ctrl_state, legs, warm, warm_ok, status = carry[:6]
        last_slip, last_angle, time = carry.slip, carry.slip_angle, carry.time
        forward_xy = jnp.stack([jnp.cos(pose.heading), jnp.sin(pose.heading)])
        centre = jnp.stack([pose.x, pose.y])
        axles = jnp.stack([centre + half_base * forward_xy, centre - half_base * forward_xy])
        samples = jax.vmap(terrain.sample)(axles)
        frames = jax.vmap(_local_frame, in_axes=(0, None))(samples.gradient, pose.heading)
        grades, crosses = frames[2], frames[3]
        centre_sample = terrain.sample(centre)
        centre_forward, centre_left, _, centre_cross = _local_frame(centre_sample.gradient,
                                                                     pose.heading)

        # The IMU reads the roll with the legs as they are; the controller answers.
        roll_before = centre_cross - jnp.arctan((legs[0] - legs[1]) / rover.tread)
        measurement = Measurement(roll=roll_before, heading_error=pose.heading, dt=dt)
        command, new_ctrl_state = controller.step(ctrl_state, measurement)
        roll_relative = jnp.arctan((command.leg_right - command.leg_left) / rover.tread)

        eqs, sides = _solve_with_retry(rover, quadrature, max_steps, tol, samples.soil,
                                       crosses, grades, roll_relative, warm, warm_ok)
        converged = eqs.converged
        all_ok = jnp.all(converged)
        slip = jnp.where(converged, eqs.slip, last_slip)
        slip_angle = jnp.where(converged, sides * eqs.slip_angle, last_angle)  # left positive

        # Kinematics (item 5 of the module docstring).
        along = command.speed * (1.0 - slip)
        lateral = along * jnp.tan(slip_angle)
        forward_speed = jnp.mean(along)
        yaw_rate = command.curvature * forward_speed + (lateral[0] - lateral[1]) / \
            rover.wheelbase
        velocity = forward_speed * centre_forward + jnp.mean(lateral) * centre_left
        moving = (status == DRIVING) & all_ok
        new_pose = Pose(x=pose.x + jnp.where(moving, dt * velocity[0], 0.0),
                        y=pose.y + jnp.where(moving, dt * velocity[1], 0.0),
                        heading=pose.heading + jnp.where(moving, dt * yaw_rate, 0.0))

        arrived = False if goal_x is None else new_pose.x >= goal_x
        new_status = _next_status(eqs, status, jnp.all(samples.inside), arrived)
        # A stopped rover keeps its legs and controller state (it is not driving any more).
        new_ctrl_state = jax.tree_util.tree_map(
            lambda new, old: jnp.where(status == DRIVING, new, old), new_ctrl_state, ctrl_state)
        commanded_legs = jnp.stack([command.leg_right, command.leg_left])
        new_legs = jnp.where(status == DRIVING, commanded_legs, legs)
        new_warm = jnp.where(converged[:, None],
                             jax.vmap(unknowns_of, in_axes=(0, None, 0))(
                                 eqs, rover, sides * roll_relative), warm)
        new_warm = jnp.where(jnp.isfinite(new_warm), new_warm, warm)

        inclination = jnp.arctan(jnp.sqrt(jnp.sum(centre_sample.gradient**2) + 1e-30))
        record = Trajectory(
            time=time + dt, x=new_pose.x, y=new_pose.y, heading=new_pose.heading,
            roll=centre_cross - roll_relative, roll_relative=roll_relative, slope=inclination,
            cross_slope=crosses, grade=grades, slip=slip, slip_angle=slip_angle,
            looseness=samples.looseness, legs=commanded_legs,
            steering=command.steering, wheel_speed=command.wheel_speed,
            yaw_rate_command=command.yaw_rate,
            yaw_rate=jnp.where(moving, yaw_rate, 0.0), iterations=eqs.iterations.astype(int),
            status=new_status)
        carry = _Carry(new_pose, new_ctrl_state, new_legs, new_warm, warm_ok | converged,
                       new_status, slip, slip_angle, time + dt)
        return carry, record

    return step


def _initial_carry(controller, initial):
    dtype = jnp.result_type(initial.x)
    zeros2 = jnp.zeros(2, dtype)
    # The legs (right, left) [m] start at nominal; the plant keeps the last commanded ones.
    carry = _Carry(initial, controller.init(), zeros2, jnp.zeros((2, 4), dtype),
                   jnp.zeros(2, bool), jnp.asarray(DRIVING), zeros2, zeros2,
                   jnp.zeros((), dtype))
    # Strong types, as the scan returns them, so that a chunk's output carry feeds the next
    # chunk without a recompilation.
    return jax.tree_util.tree_map(lambda a: jnp.array(a, dtype=jnp.asarray(a).dtype), carry)


def _advance(rover, terrain, controller, carry, steps, dt, goal_x, quadrature, max_steps, tol):
    """`steps` plant steps from `carry`: (carry, Trajectory of `steps` entries)."""
    step = _step_fn(rover, terrain, controller, dt, goal_x, quadrature, max_steps, tol)
    return jax.lax.scan(step, carry, None, length=steps)


@eqx.filter_jit
def _rollout(rover, terrain, controller, initial, steps, dt, goal_x, quadrature, max_steps,
             tol):
    carry = _initial_carry(controller, initial)
    return _advance(rover, terrain, controller, carry, steps, dt, goal_x, quadrature,
                    max_steps, tol)[1]


def _validate(rover, terrain, controller, initial_state, steps, dt, max_steps):
    """Plain `ValueError`s before anything is traced (tracers pass)."""
    if not isinstance(rover, Rover):
        raise InputError(f"rover must be a terrajax.Rover, got {type(rover).__name__}.")
    if not isinstance(terrain, Terrain):
        raise InputError(f"terrain must be a terrajax.Terrain, got {type(terrain).__name__}.")
    if not (hasattr(controller, "init") and hasattr(controller, "step")):
        raise InputError("controller must have init() and step(state, measurement) methods, "
                         "e.g. terrajax.roll_controller().")
    if not isinstance(initial_state, Pose):
        raise InputError(f"initial_state must be a terrajax.Pose, got "
                         f"{type(initial_state).__name__}.")
    if not isinstance(steps, int) or steps < 1:
        raise InputError(f"steps must be a positive integer, got {steps!r}.")
    if not isinstance(dt, jax.core.Tracer) and not float(np.min(dt)) > 0:
        raise InputError(f"dt must be a positive time step in seconds, got {dt!r}.")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}.")


def rollout(rover: Rover, terrain: Terrain, controller: Any, initial_state: Pose, steps: int,
            dt: ArrayLike = 1.0, *, goal_x: float | None = None,
            quadrature: Quadrature = DEFAULT_QUADRATURE, max_steps: int = 40,
            tol: float | None = None) -> Trajectory:
    """Drive the rover across the terrain under a controller: a `lax.scan` of the plant.

    Args:
        rover: the rover (e.g. `Rover.el_dorado_2b()`).
        terrain: one `Terrain` (vmap over a batched one for several).
        controller: a controller from `roll_controller`, `yaw_controller`, `combine` or
            `open_loop` (any object with `init()` and `step(state, Measurement)`).
        initial_state: the starting `Pose`.
        steps: number of steps T (static).
        dt: time step [s].
        goal_x: stop with status `arrived` once the centre reaches x ≥ goal_x [m] (optional).
        quadrature, max_steps, tol: passed to the equilibrium solve (tol: max |residual|/W,
            default 1e-8 in float64, 1e-5 in float32; a quasi-static step of 50 mm needs no
            more, and it saves about 12 % against the solver's 1e-10).

    Returns:
        A `Trajectory` with leading shape (T,). Works under `jit`, `vmap` (over terrains,
        initial states and controllers) and `grad` (through the implicit equilibrium).
    """
    _validate(rover, terrain, controller, initial_state, steps, dt, max_steps)
    dt = as_float_array(dt)
    if tol is None:
        tol = 1e-8 if dt.dtype == jnp.float64 else 1e-5
    goal = None if goal_x is None else as_float_array(goal_x)
    return _rollout(rover, terrain, controller, initial_state, steps, dt, goal, quadrature,
                    max_steps, tol)



def traverse(rover: Rover, terrains: Terrain, controller: Any, initial_state: Pose, steps: int,
             dt: ArrayLike = 1.0, *, goal_x: float | None = None, chunk_steps: int = 20,
             group_size: int | None = None, devices: Sequence[jax.Device] | None = None,
             progress: Callback = None, quadrature: Quadrature = DEFAULT_QUADRATURE,
             max_steps: int = 40, tol: float | None = None) -> Trajectory:
    """`rollout` over a batch of terrains (one controller, one start), sharded over devices.

    The batch (the leading axis of `terrains`' leaves, e.g. from `dunes(seeds)`) runs in
    groups of `group_size` rovers; each group is vmapped and laid out over `devices` (default
    this process's, `jax.local_devices()`) with a `NamedSharding`, its steps run in chunks
    of `chunk_steps` (one compilation), and it stops early once none of its rovers is
    driving (the remaining entries repeat the final state with the clock running on).
    `progress(done, total)` is called after each chunk, counting steps over all groups
    (this process's groups under `jax.distributed`, where each process runs its share of
    the groups and every process returns the whole batch, equal to a single process's).

    `group_size` defaults to the whole batch on accelerators and to 1 on CPUs: under `vmap`
    every Newton iteration waits for the slowest rover of the batch, and on a CPU, which has
    no spare lanes to hide that, one rover at a time is faster (measured in
    `benchmarks/rollout.py`).

    Returns a `Trajectory` with leading shape (batch, steps).
    """
    if not isinstance(terrains, Terrain) or terrains.height.ndim != 3:
        raise InputError("terrains must be a batched terrajax.Terrain (leaves with a leading "
                         "batch axis), e.g. terrajax.dunes(range(64)).")
    if not isinstance(chunk_steps, int) or chunk_steps < 1:
        raise InputError(f"chunk_steps must be a positive integer, got {chunk_steps!r}.")
    _validate(rover, jax.tree_util.tree_map(lambda a: a[0], terrains), controller,
              initial_state, steps, dt, max_steps)
    batch = terrains.height.shape[0]
    devices = own_devices(devices)
    if group_size is None:
        group_size = 1 if devices[0].platform == "cpu" else batch
    if not isinstance(group_size, int) or group_size < 1:
        raise InputError(f"group_size must be a positive integer, got {group_size!r}.")
    group_size = min(group_size, batch)
    dt = as_float_array(dt)
    if tol is None:
        tol = 1e-8 if dt.dtype == jnp.float64 else 1e-5
    goal = None if goal_x is None else as_float_array(goal_x)
    groups = [(i, min(i + group_size, batch)) for i in range(0, batch, group_size)]
    mine = my_items(len(groups))  # all of them in a single process
    total = steps * len(mine)
    results = []
    for g, index in enumerate(mine):
        lo, hi = groups[index]
        part = jax.tree_util.tree_map(lambda a, lo=lo, hi=hi: a[lo:hi], terrains)

        def report(done, g=g):
            if progress is not None:
                progress(g * steps + done, total)

        results.append(_traverse_group(rover, part, controller, initial_state, steps, dt,
                                       goal, chunk_steps, devices, quadrature, max_steps, tol,
                                       report))
    results = gather_items(len(groups), results)
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=0), *results)


def _traverse_group(rover, terrains, controller, initial_state, steps, dt, goal, chunk_steps,
                    devices, quadrature, max_steps, tol, report):
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    batch = terrains.height.shape[0]
    while batch % len(devices):
        devices = devices[:-1]  # the largest device count that divides the group
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    terrains = jax.device_put(terrains, sharding)
    # The carry has the terrains' layout from the start, as the chunks return it (else the
    # second chunk would compile again for the new input sharding).
    carry = jax.device_put(_batched_start(controller, initial_state, batch), sharding)
    pieces, done = [], 0
    while done < steps:
        n = min(chunk_steps, steps - done)
        carry, piece = _advance_batch(rover, terrains, controller, carry, n, dt, goal,
                                      quadrature, max_steps, tol)
        pieces.append(piece)
        done += n
        report(done)
        if not np.any(np.asarray(piece.status[:, -1]) == DRIVING):
            break
    trajectory = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=1), *pieces)
    if done < steps:
        last = jax.tree_util.tree_map(lambda a: a[:, -1:], trajectory)
        pad = jax.tree_util.tree_map(
            lambda a: jnp.repeat(a, steps - done, axis=1), last)
        pad = eqx.tree_at(lambda t: t.time, pad,
                          last.time + dt * jnp.arange(1, steps - done + 1)[None, :])
        pad = eqx.tree_at(lambda t: (t.yaw_rate, t.yaw_rate_command), pad,
                          (jnp.zeros_like(pad.yaw_rate), pad.yaw_rate_command))
        trajectory = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=1),
                                            trajectory, pad)
        report(steps)
    return trajectory


def _batched_start(controller, initial, batch):
    carry = _initial_carry(controller, initial)
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), carry)


@eqx.filter_jit
def _advance_batch(rover, terrains, controller, carry, steps, dt, goal_x, quadrature, max_steps,
                   tol):
    def one(terrain, c):
        return _advance(rover, terrain, controller, c, steps, dt, goal_x, quadrature,
                        max_steps, tol)

    return jax.vmap(one)(terrains, carry)
