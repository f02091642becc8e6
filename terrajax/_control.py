"""Roll and yaw controllers (§4, Eq. 32–40) as pure `init`/`step` pairs.

A controller is a frozen pytree (`eqx.Module`) that holds its parameters as array leaves and has
two pure methods, in the optax / jax-md style:

    state = controller.init()
    command, state = controller.step(state, measurement)

Because the parameters are leaves, not closure constants, one compiled rollout serves every
value of them, `jax.vmap` runs a batch of controllers (a `Controller` whose leaves carry a
leading axis) and `jax.grad` differentiates with respect to them.

Conventions (the rover frame, seen from above):
- Roll ψ, as the IMU reads it, is positive when the rover's right side is lower than its left.
  Heading along +x with the uphill side on the left, the rover lying on a slope α reads ψ = α.
- Leg displacements `leg_right`, `leg_left` [m] push that side's wheels down from the
  nominal configuration (raising that side of the body); the roll they add relative to the
  terrain is ψh = atan((leg_right − leg_left) / tread).
- Heading θ [rad] is the yaw from the desired direction (+x), positive counter-clockwise (to
  the left); the heading error is θe = θ − θd.
- Curvature κ = ω0 / v0 [1/m] is positive for a left turn. Steering angles δ [rad] are positive
  when the wheel points to the left, in the order (front left, front right, rear left, rear
  right): a left turn steers the front wheels left and the rear wheels right (Eq. 37 with the
  sign of θe, written in κ so that κ = 0 steers straight).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ._errors import InputError
from ._params import Rover, as_float_array, check_range
from ._typing import ArrayLike

__all__ = ["Measurement", "Command", "RollController", "YawController", "OpenLoop",
           "Combined", "RollState", "YawState", "CombinedState", "roll_controller",
           "yaw_controller", "open_loop", "combine", "steering_geometry", "table5_controllers"]

# Table 5 and El-Dorado-II-B (Table 4).
_DEG = math.pi / 180.0
TABLE5_C_R = 4.4e-3 / _DEG  # 4.4 mm/deg in m/rad
TABLE5_PSI_EPS = 2.5 * _DEG
TABLE5_K_P = 0.1
#: Leg travel of El-Dorado-II-B: ±31° of roll with equal and opposite displacements of the
#: 550 mm tread, i.e. ±(0.55/2)·tan 31° = ±165 mm per side.
II_B_LEG_TRAVEL = 0.5 * 0.55 * math.tan(31.0 * _DEG)
#: Linear-actuator speed [m/s]: not in the paper; 10 mm/s (about 2° of roll per second) is an
#: assumption typical of small lead-screw actuators.
II_B_LEG_SPEED = 0.010


class Measurement(eqx.Module):
    """What the controllers read each step (scalars, or arrays with a common leading shape).

    - `roll`: absolute roll ψ from the IMU [rad] (positive: right side down).
    - `heading_error`: θe = θ − θd [rad] (positive: pointing left of the desired direction).
    - `dt`: time since the previous step [s].
    """

    roll: jax.Array = eqx.field(converter=as_float_array)
    heading_error: jax.Array = eqx.field(converter=as_float_array)
    dt: jax.Array = eqx.field(converter=as_float_array)


class RollState(NamedTuple):
    """State of `RollController` (each field shape (), or the batch's shape under vmap)."""

    leg_right: jax.Array  # current right-leg displacement from nominal [m]
    leg_left: jax.Array  # current left-leg displacement from nominal [m]


class YawState(NamedTuple):
    """State of `YawController` (each field shape (), or the batch's shape under vmap)."""

    integral: jax.Array  # ∫θe dt [rad·s]
    previous_error: jax.Array  # θe of the previous step [rad]
    has_previous: jax.Array  # bool: whether there was a previous step (for dθe/dt)


class CombinedState(NamedTuple):
    """State of `Combined`: its two controllers' states."""

    roll: RollState
    yaw: YawState


class Command(eqx.Module):
    """The actuator commands of one step.

    - `leg_right`, `leg_left`: vertical wheel displacements from nominal [m], shape ().
    - `speed`: target travel speed v0 [m/s], shape ().
    - `yaw_rate`: commanded yaw rate ω0 [rad/s], shape () (Eq. 35).
    - `curvature`: κ = ω0 / v0 [1/m], shape ().
    - `steering`: δ1..δ4 [rad], shape (4,): front left, front right, rear left, rear right.
    - `wheel_speed`: ω1..ω4 [rad/s], shape (4,), same order (Eq. 38–39).
    """

    leg_right: jax.Array
    leg_left: jax.Array
    speed: jax.Array
    yaw_rate: jax.Array
    curvature: jax.Array
    steering: jax.Array
    wheel_speed: jax.Array


def steering_geometry(curvature: ArrayLike, speed: ArrayLike, wheelbase: ArrayLike,
                      tread: ArrayLike, wheel_radius: ArrayLike):
    """4WS steering angles and wheel speeds for a turn of curvature κ (Eq. 36–40).

    Eq. 37 with ρ0 = 1/κ: δ = ±atan((l/2)·κ / (1 ∓ κd/2)), front wheels towards the turn and
    rear wheels away from it; Eq. 39: v_i = (ρ_i/ρ0)·v0 / cos δ0 with δ0 = atan(l/(2ρ0)) and
    ρ_i the distance of wheel i from the turn centre. In κ, ρ_i/ρ0 = √((1 ∓ κd/2)² + (κl/2)²),
    so κ = 0 gives straight steering and v_i = v0 without a division by zero.

    Args: curvature κ [1/m], speed v0 [m/s], wheelbase l [m], tread d [m], wheel_radius r [m].
    Returns: (steering [rad], wheel_speed [rad/s]), each of shape (4,) in the order front left,
    front right, rear left, rear right.
    """
    half_l = 0.5 * wheelbase * curvature
    left = 1.0 - 0.5 * tread * curvature  # ρ_left / ρ0
    right = 1.0 + 0.5 * tread * curvature  # ρ_right / ρ0
    # atan2 keeps the angle continuous through the turn centre passing a wheel (κd/2 → 1).
    front_left = jnp.arctan2(half_l, left)
    front_right = jnp.arctan2(half_l, right)
    steering = jnp.stack([front_left, front_right, -front_left, -front_right])
    cos_delta0 = 1.0 / jnp.sqrt(1.0 + half_l**2)
    ratio_left = jnp.sqrt(left**2 + half_l**2)
    ratio_right = jnp.sqrt(right**2 + half_l**2)
    ratios = jnp.stack([ratio_left, ratio_right, ratio_left, ratio_right])
    return steering, ratios * speed / cos_delta0 / wheel_radius


def _straight(speed, wheelbase, tread, wheel_radius, dtype):
    zero = jnp.zeros((), dtype)
    steering, wheel_speed = steering_geometry(zero, speed, wheelbase, tread, wheel_radius)
    return zero, zero, steering, wheel_speed


def _abs_smooth(x, width):
    # |x| with a rounded corner of size `width`; the gradient is finite at 0.
    return jnp.sqrt(x * x + width * width) - width


class RollController(eqx.Module):
    """Roll control (Eq. 32–34): level the rover by moving the legs of each side.

    ψe = ψd − ψ; when |ψe| > ψε the target displacements move by Δp_r = −Cr·ψe and
    Δp_l = +Cr·ψe (Eq. 33), else the legs stay (the dead band, Eq. 34). The actuators move at
    most `leg_speed`·dt per step and stay within ±`leg_travel`.

    With `dead_band_width` > 0 the dead band is relaxed to a logistic gate
    σ((|ψe| − ψε)/width) (for gradients with respect to ψε); None (default) is the exact rule.

    Fields: `psi_d` [rad], `c_r` [m/rad], `psi_eps` [rad], `leg_speed` [m/s], `leg_travel` [m],
    `speed` v0 [m/s], `wheelbase`, `tread`, `wheel_radius` [m] (for the straight wheel speeds),
    `dead_band_width` [rad] (static: None or a float).
    """

    psi_d: jax.Array
    c_r: jax.Array
    psi_eps: jax.Array
    leg_speed: jax.Array
    leg_travel: jax.Array
    speed: jax.Array
    wheelbase: jax.Array
    tread: jax.Array
    wheel_radius: jax.Array
    dead_band_width: float | None = eqx.field(static=True, default=None)

    def init(self, leg_right=0.0, leg_left=0.0):
        """The `RollState` with the legs at `leg_right`, `leg_left` [m]."""
        dtype = jnp.result_type(self.c_r)
        return RollState(jnp.asarray(leg_right, dtype), jnp.asarray(leg_left, dtype))

    def step(self, state: RollState, measurement: Measurement):
        """(Command, RollState) of one step."""
        error = self.psi_d - measurement.roll  # Eq. 32
        move = -self.c_r * error  # Δp_r (Eq. 33); Δp_l = −Δp_r
        if self.dead_band_width is None:
            move = jnp.where(jnp.abs(error) > self.psi_eps, move, 0.0)  # Eq. 34
        else:
            width = self.dead_band_width
            gate = jax.nn.sigmoid((_abs_smooth(error, 0.1 * width) - self.psi_eps) / width)
            move = gate * move
        limit = self.leg_speed * measurement.dt
        move = jnp.clip(move, -limit, limit)
        leg_right = jnp.clip(state.leg_right + move, -self.leg_travel, self.leg_travel)
        leg_left = jnp.clip(state.leg_left - move, -self.leg_travel, self.leg_travel)
        yaw_rate, curvature, steering, wheel_speed = _straight(
            self.speed, self.wheelbase, self.tread, self.wheel_radius, move.dtype)
        command = Command(leg_right=leg_right, leg_left=leg_left, speed=self.speed,
                          yaw_rate=yaw_rate, curvature=curvature, steering=steering,
                          wheel_speed=wheel_speed)
        return command, RollState(leg_right, leg_left)


class YawController(eqx.Module):
    """Yaw control (Eq. 35–40): PID on the heading error, realised by 4WD/4WS.

    ω0 = −K_P·θe − K_I·∫θe dt − K_D·dθe/dt (Eq. 35), κ = ω0/v0 (Eq. 36), steering and wheel
    speeds by `steering_geometry` (Eq. 37–40). The derivative is a backward difference (zero on
    the first step). The legs stay at nominal.

    Fields: `k_p` [1/s], `k_i` [1/s²], `k_d` [-], `speed` v0 [m/s], `wheelbase`, `tread`,
    `wheel_radius` [m], `max_curvature` [1/m] (the steering's limit: |κ| ≤ this).
    """

    k_p: jax.Array
    k_i: jax.Array
    k_d: jax.Array
    speed: jax.Array
    wheelbase: jax.Array
    tread: jax.Array
    wheel_radius: jax.Array
    max_curvature: jax.Array

    def init(self):
        """The `YawState` before the first step (no integral, no previous error)."""
        dtype = jnp.result_type(self.k_p)
        zero = jnp.zeros((), dtype)
        return YawState(zero, zero, jnp.asarray(False))

    def step(self, state: YawState, measurement: Measurement):
        """(Command, YawState) of one step."""
        error = measurement.heading_error
        integral = state.integral + error * measurement.dt
        rate = jnp.where(state.has_previous, (error - state.previous_error) / measurement.dt,
                         0.0)
        yaw_rate = -self.k_p * error - self.k_i * integral - self.k_d * rate  # Eq. 35
        curvature = jnp.clip(yaw_rate / self.speed, -self.max_curvature, self.max_curvature)
        steering, wheel_speed = steering_geometry(curvature, self.speed, self.wheelbase,
                                                  self.tread, self.wheel_radius)
        zero = jnp.zeros((), error.dtype)
        command = Command(leg_right=zero, leg_left=zero, speed=self.speed,
                          yaw_rate=curvature * self.speed,
                          curvature=curvature, steering=steering, wheel_speed=wheel_speed)
        return command, YawState(integral, error, jnp.asarray(True))


class OpenLoop(eqx.Module):
    """No control: legs at nominal, straight steering at speed v0 (the paper's baseline run).

    Fields: `speed` v0 [m/s], `wheelbase`, `tread`, `wheel_radius` [m].
    """

    speed: jax.Array
    wheelbase: jax.Array
    tread: jax.Array
    wheel_radius: jax.Array

    def init(self):
        """No state: an empty tuple."""
        return ()

    def step(self, state, measurement: Measurement):
        """(Command, the unchanged empty state) of one step."""
        dtype = jnp.result_type(self.speed, measurement.roll)
        yaw_rate, curvature, steering, wheel_speed = _straight(
            self.speed, self.wheelbase, self.tread, self.wheel_radius, dtype)
        zero = jnp.zeros((), dtype)
        return Command(leg_right=zero, leg_left=zero, speed=self.speed, yaw_rate=yaw_rate,
                       curvature=curvature,
                       steering=steering, wheel_speed=wheel_speed), state


class Combined(eqx.Module):
    """Roll and yaw control together: the legs from `roll`, steering and speeds from `yaw`."""

    roll: RollController
    yaw: YawController

    def init(self):
        """The `CombinedState` of both controllers' initial states."""
        return CombinedState(self.roll.init(), self.yaw.init())

    def step(self, state: CombinedState, measurement: Measurement):
        """(Command, CombinedState) of one step."""
        roll_command, roll_state = self.roll.step(state.roll, measurement)
        yaw_command, yaw_state = self.yaw.step(state.yaw, measurement)
        command = eqx.tree_at(lambda c: (c.leg_right, c.leg_left), yaw_command,
                              (roll_command.leg_right, roll_command.leg_left))
        return command, CombinedState(roll_state, yaw_state)


def _geometry(rover, speed, wheelbase, tread, wheel_radius):
    if rover is not None:
        wheelbase = rover.wheelbase if wheelbase is None else wheelbase
        tread = rover.tread if tread is None else tread
        wheel_radius = rover.wheel.radius if wheel_radius is None else wheel_radius
    # El-Dorado-II-B (Table 4) where nothing is given.
    wheelbase = 0.60 if wheelbase is None else wheelbase
    tread = 0.55 if tread is None else tread
    wheel_radius = 0.104 if wheel_radius is None else wheel_radius
    for name, value in (("speed", speed), ("wheelbase", wheelbase), ("tread", tread),
                        ("wheel_radius", wheel_radius)):
        check_range("controller", name, value, 0.0, low_open=True)
    return (as_float_array(speed), as_float_array(wheelbase), as_float_array(tread),
            as_float_array(wheel_radius))


def roll_controller(psi_d: float = 0.0, c_r: float = TABLE5_C_R, psi_eps: float = TABLE5_PSI_EPS, *,
                    leg_speed: float = II_B_LEG_SPEED, leg_travel: float = II_B_LEG_TRAVEL,
                    speed: float = 0.05, dead_band_width: float | None = None,
                    rover: Rover | None = None, wheelbase: float | None = None,
                    tread: float | None = None,
                    wheel_radius: float | None = None) -> RollController:
    """The roll controller of Eq. 32–34 with Table 5's defaults.

    Args:
        psi_d: desired absolute roll ψd [rad] (Table 5: 0).
        c_r: gain Cr [m/rad] (Table 5: 4.4 mm/deg = 0.252 m/rad).
        psi_eps: dead band ψε [rad] (Table 5: 2.5°).
        leg_speed: actuator speed limit [m/s] (assumed 10 mm/s).
        leg_travel: displacement limit per side [m] (El-Dorado-II-B: ±165 mm, ±31° of roll).
        speed: travel speed v0 [m/s] (the wheels turn at v0/r, straight).
        dead_band_width: None for the exact dead band; a width [rad] for a smooth one.
        rover: take `wheelbase`, `tread` and `wheel_radius` from this `Rover`.

    Returns: a `RollController` (`init`, `step`).
    """
    check_range("roll_controller", "c_r", c_r, 0.0, unit=" m/rad")
    check_range("roll_controller", "psi_eps", psi_eps, 0.0, unit=" rad")
    check_range("roll_controller", "leg_speed", leg_speed, 0.0, low_open=True, unit=" m/s")
    check_range("roll_controller", "leg_travel", leg_travel, 0.0, unit=" m")
    if dead_band_width is not None and not dead_band_width > 0:
        raise InputError(f"roll_controller: dead_band_width must be None (exact dead band) or "
                         f"a positive angle in rad, got {dead_band_width!r}.")
    geometry = _geometry(rover, speed, wheelbase, tread, wheel_radius)
    # mypy cannot count `*geometry` and sees dead_band_width twice
    return RollController(as_float_array(psi_d), as_float_array(c_r), as_float_array(psi_eps),  # type: ignore[misc]
                          as_float_array(leg_speed), as_float_array(leg_travel), *geometry,
                          dead_band_width=None if dead_band_width is None
                          else float(dead_band_width))


def yaw_controller(k_p: float = TABLE5_K_P, k_i: float = 0.0, k_d: float = 0.0, speed: float = 0.05,
                   *, max_curvature: float = 2.0, rover: Rover | None = None,
                   wheelbase: float | None = None, tread: float | None = None,
                   wheel_radius: float | None = None) -> YawController:
    """The 4WD/4WS yaw controller of Eq. 35–40 with Table 5's defaults.

    Args:
        k_p, k_i, k_d: PID gains (Table 5: 0.1, 0, 0) [1/s, 1/s², -].
        speed: target travel speed v0 [m/s] (El-Dorado-II-B: about 50 mm/s).
        max_curvature: steering limit |κ| [1/m] (default 2: a 0.5 m turning radius).
        rover: take `wheelbase`, `tread` and `wheel_radius` from this `Rover`.

    Returns: a `YawController` (`init`, `step`).
    """
    for name, value in (("k_p", k_p), ("k_i", k_i), ("k_d", k_d)):
        check_range("yaw_controller", name, value, 0.0)
    check_range("yaw_controller", "max_curvature", max_curvature, 0.0, low_open=True,
                unit=" 1/m")
    geometry = _geometry(rover, speed, wheelbase, tread, wheel_radius)
    return YawController(as_float_array(k_p), as_float_array(k_i), as_float_array(k_d),
                         *geometry, as_float_array(max_curvature))


def open_loop(speed: float = 0.05, *, rover: Rover | None = None, wheelbase: float | None = None,
              tread: float | None = None, wheel_radius: float | None = None) -> OpenLoop:
    """No control: straight at `speed` [m/s], legs at nominal."""
    return OpenLoop(*_geometry(rover, speed, wheelbase, tread, wheel_radius))


def combine(roll: RollController, yaw: YawController) -> Combined:
    """Run a roll and a yaw controller together (legs from one, steering from the other)."""
    if not isinstance(roll, RollController) or not isinstance(yaw, YawController):
        raise InputError("combine(roll, yaw) takes a RollController and a YawController, got "
                         f"{type(roll).__name__} and {type(yaw).__name__}.")
    return Combined(roll, yaw)


def table5_controllers(rover: Rover | None = None, speed: float = 0.05) -> dict:
    """The paper's three traverse patterns and yaw control alone, with Table 5's values:
    {"none": open_loop, "roll": roll, "yaw": yaw, "roll+yaw": combined}, at `speed` [m/s],
    geometry from `rover` (default El-Dorado-II-B)."""
    return {
        "none": open_loop(speed, rover=rover),
        "roll": roll_controller(speed=speed, rover=rover),
        "yaw": yaw_controller(speed=speed, rover=rover),
        "roll+yaw": combine(roll_controller(speed=speed, rover=rover),
                            yaw_controller(speed=speed, rover=rover)),
    }
