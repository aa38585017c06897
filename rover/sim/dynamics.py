"""Rover physics: the simulator's command handling and motion as a pure step function.

The Unity rover is a PhysX rigidbody on four WheelColliders; its wheel behaviour cannot be
reproduced analytically (sim-facts §8), so this model follows what was measured instead: drive,
coasting and brake laws and a share of the kinematic bicycle's yaw rate (reached with a lag that
grows with speed), all fitted on the real recordings (rover.sim.compare_dynamics), gravity along the
terrain under the wheels, the speed caps, and the exact turn-in-place and fixed-turn rules read from
the C# sources. Contact with walls and
boulders is frictionless and pushes the body out of any penetration, as Unity's physics does
(:func:`push_out`). :func:`transition` advances one physics step (0.02 s) and returns a new
:class:`BodyState`; nothing is mutated.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from rover.sim.world import World


@dataclass(frozen=True)
class SimParams:
    """Physical constants of the simulated rover (sim-facts §2, §3); [E] marks this model's estimates."""

    physics_dt: float = 0.02  # [s] Unity fixed timestep
    # [m/s^2] DynamicsManager gravity (sim-facts §2). It pulls the rolling rover along the terrain's pitch under
    # its wheels (settle; 0 on the flat floor, so it acts on the wall feet and walls only). The recordings show it
    # where the rover climbs walls (the rollouts leave those rows out): frame to frame, driving or coasting at
    # 3-6 / 6-12 / 12-40 deg of logged pitch, what the drive laws leave unexplained is 0.89 / 1.04 / 1.21 x
    # g sin(pitch) (56 intervals of mnbf9rca and rimoune, correlation 0.69). On the wall feet the Unity heights give
    # the logged pitch (slope 0.87 / 1.18 of it in the 0.5-3 deg band on ancabilloni / rimoune), and 1 s rollouts
    # there on the Unity world slow as the recordings do (rimoune csv rows 247-251, braking 0.1 at 3.8 m/s onto a
    # wall foot: 0.08-0.20 -> 0.05-0.11 m/s); worst recordings: coasting p90 0.101 -> 0.087 (rimoune), braking p90
    # 0.182 -> 0.212 (ancabilloni, reversing into its brakes on a bumpy wall foot), accelerating 0.077 -> 0.067.
    gravity: float = 9.81
    max_forward_speed: float = 5.0  # [m/s] moveSpeed
    max_reverse_speed: float = 2.0  # [m/s] maxReverseSpeed, the cap whenever throttle < 0
    # Drive laws, fitted on every recording together (python -m rover.sim.compare_dynamics, which prints
    # them per recording beside these). With throttle or brake non-zero: a = accel_per_throttle * throttle
    # - drag_per_speed * v [m/s^2]; sim-facts §10's pooled fit, within the per-recording fits (0.85-0.93,
    # 0.057-0.079). The motor alone would give 4 x 25 N m / 0.1485 m / 750 kg = 0.90 (sim-facts §2).
    drive_accel_per_throttle: float = 0.887  # [m/s^2]
    drive_drag_per_speed: float = 0.068  # [1/s]
    # [m/s^2] throttle < 0: the pooled median of the 66 reversing intervals' (a + drag v) / throttle, gravity's
    # pull along the terrain taken out (0.76 with it left in; per recording 0.63-0.89, most on wall feet). Left out
    # in turn, the four reversing recordings give 0.69-0.84, and the held-out one's accelerating rollouts then err
    # at most 0.023 / 0.069 m/s (median / p90).
    reverse_accel_per_throttle: float = 0.81
    coast_drag_per_speed: float = 0.058  # [1/s] throttle = brake = 0: a = -0.058 v; fits 0.056-0.072
    # Brakes add min(gain * brake, limit) [m/s^2] to the centre of mass's deceleration while the wheels roll.
    # The limit puts the deceleration at brake 1, drag included, within 10% of ancabilloni's 2.94 and
    # rimoune's 2.48. The gain, with brake_hold_speed, minimised the 1 s braking rollout errors on all
    # recordings together (gain 3.6, 4.5, 6 x hold 0.05, 0.3, 0.4, 0.5, 0.8 m/s tried; 4.5 and 0.5 gave the
    # smallest worst-recording p90); frame to frame the recordings show 0.85-0.97 m/s^2 at brake 0.15-0.25
    # and 1.8-2.0 at brake 0.5 on the centre of mass (4 x 100 N m of brake torque would give 3.6 per unit).
    brake_gain: float = 4.5  # [m/s^2 per unit brake]
    brake_limit: float = 2.5  # [m/s^2]
    # While the brake is on, its deceleration follows the law with a first-order lag (the tyre force builds as the
    # wheels slow), and below brake_slide_speed (the origin's) any brake gives the limit: the wheels, of little
    # inertia and spin, lock and the tyres slide. Frame to frame above 1 m/s the recordings decelerate 0.72 (law 0.98)
    # at a brake's onset, 1.26 / 1.63 / 2.10 (law 1.45 / 2.32 / 2.67) while it ramps up to 0.35 / 0.65 / 0.95, 2.65
    # (2.68) at brake 1; below 1 m/s light brakes give 2-4.5 m/s^2. Released, the brakes stop at once (Unity zeroes
    # the torques without motor input): letting the lag's tail act on after release took the worst braking p90 from
    # 0.182 to 0.351. Braking rollouts, worst recording median / p90 [m/s]: 0.092 / 0.302 with neither; lag 0.045 /
    # 0.06 / 0.08 / 0.1 s x slide 1.0 / 1.1 / 1.3 / 1.5 m/s x brake_hold_speed 0.35 / 0.5 gave 0.086 / 0.182 at (0.06,
    # 1.3, 0.5), 0.082 / 0.198 at (0.08, 1.3, 0.5), 0.080 / 0.230 at (0.06, 1.0, 0.5). Leave-one-out over the five
    # braking recordings: the held-out one errs 0.037 / 0.107, 0.069 / 0.245, 0.082 / 0.142, 0.085 / 0.177, but 0.067
    # / 0.545 for hmirzaei when its absence lets the fit pick brake_hold_speed 0.35: keep that at 0.5.
    brake_lag: float = 0.06  # [s] [E]
    brake_slide_speed: float = 1.3  # [m/s] [E]
    # Steering at speed turns less than the kinematic bicycle: observed / model 0.82-0.97 frame to frame
    # by recording and speed band; over 1 s rollouts 0.96 gave the smallest worst-recording yaw error
    # (median 0.72 deg; 0.87, 0.90, 0.93 and 0.98 were tried: 0.93, 1.03, 1.03 and 0.76 deg).
    steer_yaw_ratio: float = 0.96
    # Turning at speed costs speed: at full throttle and steer near 4 m/s test_dataset gains 0.42 m/s^2
    # where the drive law says 0.61. Deceleration = this x the lateral acceleration v * yaw rate; 0.05
    # took the worst recording's 1 s steering speed error p90 from 0.125 to 0.055 m/s (0.08 tried: 0.076).
    cornering_drag: float = 0.05
    # The yaw rate follows the steering law with a first-order lag whose time constant grows with speed, as a
    # linear bicycle with slip-based tyres does (its time constants scale with v): the recordings turn in
    # the same frame at 1.5-1.8 m/s (hmirzaei) but one to two frames late at 4-5 m/s (rimoune, test_dataset).
    # Over all six recordings 0.015, 0.02, 0.03, 0.045 gave the worst steering yaw medians 0.41, 0.42, 0.58,
    # 1.01 deg (0.72 with none); 0.02 is lowest on four of six. Ratio 0.93 / 0.99 at 0.02: worst 0.89 / 0.59.
    yaw_lag_per_speed: float = 0.02  # [s per m/s] [E]
    max_steer: float = 15.0  # [deg] maxSteering; commands are clamped to +-this
    wheel_angle_at_rest: float = 15.0  # [deg] front wheel angle at full steer, standstill
    wheel_angle_at_top_speed: float = 5.0  # [deg] ... at max_forward_speed
    wheelbase: float = 0.722  # [m]
    track: float = 0.792  # [m]
    turn_in_place_rate: float = 45.0  # [deg/s] hRotateSpeed at full steer
    turn_in_place_max_speed_sq: float = 0.1  # [m^2/s^2] horizontal speed^2 below which it may start
    speed_report_threshold: float = 0.01  # [m/s] reported speed is 0 below this
    # [m] [E] Where the origin rests is the uncertain part of the camera height (sim-facts §8: 0.205-0.214 m).
    # The prefab geometry gives 0.0247 (camera 0.214 m up), but example_grid1.jpg's lines meet 0.8 px
    # above the image centre, so a level rover rendered at 0.214 m misses them by up to 2.4 px. At
    # 0.0296 (camera 0.2095 m up, focal kept at the asset's 70 deg) every grid line lies within 1 px
    # (tests/test_camera.py); heights 0.208-0.2115 m all stay within the 2 px.
    origin_below_ground: float = 0.0296
    camera_ahead: float = 0.4287  # [m] fpsPosition z
    camera_up: float = 0.2391  # [m] fpsPosition y
    wheel_ahead: float = 0.3861  # [m] front axle
    wheel_behind: float = 0.336  # [m] rear axle
    body_front: float = 0.535  # [m] [E] footprint incl. wheels, ahead of the origin
    body_rear: float = 0.485  # [m] [E] footprint behind the origin
    body_half_width: float = 0.425  # [m] [E] half of the ~0.85 m footprint width
    # The body pitches on its suspension as a damped spring towards an equilibrium set by the tyre forces
    # (+ nose down, Unity's sign): nose down under drive, up under braking and drag. Logged pitch on flat
    # floor at throttle 1 is +1.2-1.4 deg at every speed, even at the 5 m/s cap where the net acceleration is
    # 0, so the motor's share (throttle x accel_per_throttle) and the resisting share (drag, brakes,
    # cornering; net of the motor) have their own gains. Gains, natural frequency and damping come from a
    # grid search on all recordings' 1 s windows together, the pitch run forward from the logged pitch and
    # pitch rate under the logged commands and scored against the logged pitch of every frame: mean error
    # 0.34 deg holding the pitch; 0.18 at 0.6 Hz over all windows, 0.22 at 1.0 Hz, which fits the braking
    # windows best (0.375 deg); the braking speed errors differ by < 0.02 m/s between the two.
    pitch_per_drive: float = 1.5  # [deg per m/s^2] [E] equilibrium pitch per motor acceleration
    pitch_per_resistance: float = 0.8  # [deg per m/s^2] [E] ... per resisting acceleration (brake 1: -2 deg)
    pitch_frequency: float = 1.0  # [Hz] [E] undamped natural frequency of the pitch spring
    pitch_damping: float = 0.5  # [E] damping ratio of the pitch spring
    # Awake moves the rigidbody's centre of mass to local (0, -1, 0) (sim-facts §2), and Speed is the
    # rigidbody's (centre of mass) velocity u, on which the drive laws were fitted. The origin, at the wheels,
    # moves at u + 1 m x the pitch rate [rad/s, + nose down] (the recordings' positions confirm it): while
    # braking it runs slower than u, and once it stops the wheels hold it while the centre of mass swings
    # on, so Speed rebounds to about -0.2 m/s and oscillates with the pitch (u = -1 m x rate).
    com_below_origin: float = 1.0  # [m] [C]
    # [m/s] [E] with throttle 0 the tyres hold the origin once its speed falls below this (a 2-frame brake
    # pulse at 0.8 m/s stops hmirzaei's origin for good, brake released); throttle releases it.
    hold_speed: float = 0.05
    # [m/s] [E] with the brakes on, the wheels lock once the origin is slower than this: below 1 m/s the
    # recordings' origins (from their positions) decelerate at 1.3-5.7 m/s^2 at any brake, above it at 0.5-3
    brake_hold_speed: float = 0.5
    # When the tyres catch the origin, their impulse there is shared by the body's mass and pitch inertia, so
    # the centre of mass keeps part of its speed and the body swings about the origin instead (hmirzaei's
    # CoM speed runs on smoothly 0.31, 0.15, 0.04, -0.04, -0.15 m/s after its wheels stop). The share kept is
    # d^2 / (k^2 + d^2) for the radius of gyration k: 0.49 if Unity's inertia tensor counted the colliders
    # about the moved centre of mass, 0.94 if not. Fitted on the six recordings' braking rollouts with
    # held_pitch_damping: kept 0.3 / 0.5 / 0.7 x damping 0.2 / 0.3 / 0.45 gave worst-recording median / p90
    # 0.092 / 0.302 at (0.3, 0.2), 0.093 / 0.321 at (0.5, 0.3), 0.090 / 0.375 at (0.7, 0.45); 0 (the whole
    # change on the centre of mass, as before) with 0.12: 0.102 / 0.387. Four of five braking recordings improve.
    # Turning in place, the wheels at +-45 deg hold the origin the same way (the catch and the swing as here, with
    # the ground's tilt under the turning wheels added to the pitch rate): at (0.3, 0.2), unfitted there, the
    # turn-in-place speed error p90 went 0.175 -> 0.081 (rimoune), 0.081 -> 0.061 (mnbf9rca), medians <= 0.022.
    # Re-fitted with the turn in place holding the wheels and the sample rocks (python -m rover.sim.compare_dynamics;
    # kept 0.3 / 0.5 / 0.6 / 0.7 x damping 0.2 / 0.25 / 0.3 / 0.35, held frequency 0.75 / 0.85 / 0.95): (0.6, 0.3)
    # took the braking medians / p90 to 0.037-0.066 / 0.084-0.195 (from 0.036-0.071 / 0.092-0.212), turn in
    # place to <= 0.016 / 0.086; a plateau, 2.19-2.26 x the targets on the worst recording for (0.5-0.7,
    # 0.2-0.35) against 2.37 at (0.3, 0.2). Left out in turn, the held-out recording errs 0.034 / 0.091,
    # 0.068 / 0.195, 0.044 / 0.172, 0.065 / 0.139, 0.073 / 0.148 (Chesterfun, ancabilloni, hmirzaei, mnbf9rca,
    # rimoune; the fits pick kept 0.3-0.7, damping 0.2-0.3).
    catch_speed_kept: float = 0.6  # [E]
    held_pitch_frequency: float = 0.85  # [Hz] [E] the pitch's swing about the held wheels (period 1.1-1.3 s)
    held_pitch_damping: float = 0.3  # [E] its damping ratio (successive swings 2.6, 1.6, 1.2 deg; fit above)
    near_sample_ahead: float = 0.8435  # [m] capsule bottom sphere ahead of the origin
    near_sample_radius: float = 0.58  # [m] [E] horizontal reach of the capsule test incl. rock radius
    pickup_phases: tuple[float, ...] = (1.0, 1.5, 1.5, 1.5, 1.5, 3.0)  # [s] the coroutine's waits
    pickup_grab_time: float = 2.5  # [s] sample jumps to the arm
    pickup_stow_time: float = 7.0  # [s] sample sits on the flatbed
    flatbed_slots: int = 12
    sample_count: int = 6  # ObjectiveSpawner.spawnCount
    sample_scale: tuple[float, float] = (0.14, 0.20)  # [m] rock size range after the random scale
    # A sample is a physical rock (a convex MeshCollider, sim-facts §3), and a WheelCollider finds the ground with a
    # ray down through its centre: a wheel whose centre passes over a rock stands on it. [E] Its height, from the
    # prefabs' rock-centre heights over their widths (0.153 / 0.38, 0.135 / 0.39, 0.112 / 0.34 before the common
    # scale) with the rock resting on the ground: about 0.7 of its width, a dome. On ancabilloni (csv rows 475-480)
    # the front right wheel's centre runs onto the rock at spawn point 7 and the rover pitches 5.4 deg nose up and
    # rolls 2.8 deg as it slows from 0.61 to 0.25 m/s.
    sample_height_per_size: float = 0.7

    def __post_init__(self):
        if self.physics_dt <= 0:
            raise ValueError(f"physics_dt must be positive, got {self.physics_dt}")
        for name in ("drive_accel_per_throttle", "drive_drag_per_speed", "reverse_accel_per_throttle",
                     "coast_drag_per_speed", "brake_gain", "brake_limit", "steer_yaw_ratio", "cornering_drag"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")

    @property
    def pickup_duration(self) -> float:
        return float(sum(self.pickup_phases))


@dataclass(frozen=True)
class Control:
    """The stored command as the simulator holds it: steer clamped, CCW positive [deg]."""

    throttle: float = 0.0
    brake: float = 0.0
    steer: float = 0.0

    @property
    def motor_input(self) -> bool:
        return self.throttle != 0.0 or self.brake != 0.0


@dataclass(frozen=True)
class BodyState:
    """The rover body. yaw is the telemetry convention: degrees CCW from +x in the (x, z) plane."""

    x: float  # [m]
    z: float  # [m]
    yaw: float  # [deg] 0..360
    vx: float = 0.0  # [m/s] horizontal world velocity
    vz: float = 0.0  # [m/s]
    elevation: float = 0.0  # [m] origin height
    terrain_pitch: float = 0.0  # [deg] + nose down
    accel_pitch: float = 0.0  # [deg] + nose down, the suspension's pitch under the tyre forces
    accel_pitch_rate: float = 0.0  # [deg/s] its rate
    braking: float = 0.0  # [m/s^2] the deceleration the brakes give now (it lags the command)
    yaw_rate: float = 0.0  # [deg/s] the body's yaw rate from the tyres (a turn in place is not one)
    held: bool = False  # the tyres hold the origin still (the centre of mass swings about it)
    roll: float = 0.0  # [deg] + right side up
    turning_in_place: bool = False
    kinematic: bool = False  # frozen by a pickup or a fixed turn
    fixed_turn_target: float | None = None  # [deg] Unity yaw (clockwise) the fixed turn moves to
    fixed_turn_rate: float = 0.0  # [deg/s] MoveTowards step rate, may be negative (never arrives)
    contact: bool = False  # the last step ended against a wall or boulder

    @property
    def pitch(self) -> float:
        return self.terrain_pitch + self.accel_pitch

    @property
    def horizontal_speed(self) -> float:
        return math.hypot(self.vx, self.vz)


def reported_speed(state: BodyState, params: SimParams) -> float:
    """Speed as telemetry shows it: the centre of mass's |v|, 0 below the threshold, negative when it
    moves backwards."""
    speed = state.horizontal_speed
    if speed < params.speed_report_threshold:
        return 0.0
    yaw = math.radians(state.yaw)
    forward = state.vx * math.cos(yaw) + state.vz * math.sin(yaw)
    return -speed if forward < 0 else speed


def pitch_step(pitch: float, rate: float, target: float, frequency: float, damping: float,
               dt: float) -> tuple[float, float]:
    """(pitch [deg], rate [deg/s]) after ``dt`` of a damped spring towards ``target`` (semi-implicit Euler)."""
    omega = 2.0 * math.pi * frequency
    rate += (omega * omega * (target - pitch) - 2.0 * damping * omega * rate) * dt
    return pitch + rate * dt, rate


def origin_speed(centre_speed: float, pitch_rate: float, params: SimParams) -> float:
    """[m/s] the origin's forward speed from the centre of mass's and the pitch rate [deg/s]."""
    return centre_speed + params.com_below_origin * math.radians(pitch_rate)


def catch(centre_speed: float, pitch_rate: float, params: SimParams) -> tuple[float, float]:
    """(centre of mass speed [m/s], pitch rate [deg/s]) just after the tyres catch the origin.

    The tyres stop the origin with an impulse there. The body's inertia shares it: the centre of mass,
    ``com_below_origin`` below, keeps ``catch_speed_kept`` of the origin's speed and the body pitches about
    the origin with the rest (0: the pitch rate is kept, the centre of mass takes the whole change).
    """
    kept = centre_speed - origin_speed(centre_speed, pitch_rate, params) * (1.0 - params.catch_speed_kept)
    return kept, -math.degrees(kept / params.com_below_origin)


def brake_target(brake: float, speed: float, params: SimParams) -> float:
    """[m/s^2] the brakes' deceleration once settled at the origin's ``speed``: the law, or the limit
    once the wheels lock below ``brake_slide_speed``."""
    law = brake_deceleration(brake, params)
    return params.brake_limit if brake > 0.0 and abs(speed) < params.brake_slide_speed else law


def brake_step(braking: float, brake: float, speed: float, params: SimParams, dt: float) -> float:
    """[m/s^2] the brakes' deceleration after ``dt`` of its first-order lag towards :func:`brake_target`."""
    target = brake_target(brake, speed, params)
    if params.brake_lag <= dt:
        return target
    return braking + (target - braking) * dt / params.brake_lag


def brake_deceleration(brake: float, params: SimParams) -> float:
    """[m/s^2] deceleration the brakes add at a brake command: proportional, levelling off at the limit."""
    return min(params.brake_gain * max(brake, 0.0), params.brake_limit)


def longitudinal_speed(v: float, yaw_rate: float, control: Control, params: SimParams, dt: float,
                       braking: float | None = None, slope: float = 0.0) -> float:
    """Signed forward speed [m/s] after ``dt`` under the drive, coasting and brake laws, before the caps;
    ``yaw_rate`` [deg/s] is the body's, whose lateral acceleration costs speed while driving, and ``slope``
    [m/s^2] is gravity's pull along the heading (:func:`slope_acceleration`)."""
    if not control.motor_input:
        return v * max(1.0 - params.coast_drag_per_speed * dt, 0.0) + slope * dt
    per_throttle = params.drive_accel_per_throttle if control.throttle >= 0 else params.reverse_accel_per_throttle
    cornering = math.copysign(params.cornering_drag * abs(v * math.radians(yaw_rate)), v)
    new_v = v + (control.throttle * per_throttle - params.drive_drag_per_speed * v - cornering + slope) * dt
    stopping = (brake_deceleration(control.brake, params) if braking is None else braking) * dt
    return math.copysign(max(abs(new_v) - stopping, 0.0), new_v)


def slope_acceleration(terrain_pitch: float, params: SimParams) -> float:
    """[m/s^2] gravity's component along the heading on ground pitched ``terrain_pitch`` [deg, + nose down]."""
    return params.gravity * math.sin(math.radians(terrain_pitch)) if terrain_pitch else 0.0


def front_wheel_angle(speed: float, control: Control, params: SimParams) -> float:
    """Front wheel angle [deg, CCW +]: Lerp(15, 5, |v|/5) x s, doubled for negative throttle."""
    t = min(max(abs(speed) / params.max_forward_speed, 0.0), 1.0)
    full = params.wheel_angle_at_rest + (params.wheel_angle_at_top_speed - params.wheel_angle_at_rest) * t
    angle = full * control.steer / params.max_steer
    return 2.0 * angle if control.throttle < 0 else angle


def yaw_rate_step(rate: float, target: float, speed: float, params: SimParams, dt: float) -> float:
    """[deg/s] the yaw rate after ``dt`` of its first-order lag towards the steering law's ``target``."""
    lag = params.yaw_lag_per_speed * abs(speed)
    if lag <= dt:
        return target
    return rate + (target - rate) * dt / lag


def bicycle_yaw_rate(speed: float, control: Control, params: SimParams) -> float:
    """[deg/s] kinematic-bicycle yaw rate v tan(delta) / wheelbase with the front-wheel law."""
    delta = math.radians(front_wheel_angle(speed, control, params))
    return math.degrees(speed * math.tan(delta) / params.wheelbase)


@functools.lru_cache(maxsize=8)
def footprint(params: SimParams) -> np.ndarray:
    """(N, 2) body-frame points (forward, left) [m] on the footprint's outline, <= 0.15 m apart (a
    boulder's curve of radius >= 0.4 m reaches less than 0.01 m between two of them)."""
    front, rear, half = params.body_front, -params.body_rear, params.body_half_width
    along = np.linspace(rear, front, 8)
    across = np.linspace(-half, half, 7)
    edge = [(a, -half) for a in along] + [(a, half) for a in along]
    edge += [(front, c) for c in across[1:-1]] + [(rear, c) for c in across[1:-1]]
    return np.asarray(edge, np.float64)


def blocked_points(world: World, x: float, z: float, yaw: float, outline: np.ndarray) -> int:
    """How many outline points of a body pose lie on blocked terrain (plain floats: a dozen points
    cost less that way than numpy's per-call overhead)."""
    heading = math.radians(yaw)
    c, s = math.cos(heading), math.sin(heading)
    return sum(world.blocked_at(x + ahead * c - left * s, z + ahead * s + left * c)
               for ahead, left in outline.tolist())


@functools.lru_cache(maxsize=8)
def reach(params: SimParams) -> float:
    """[m] farthest a footprint or wheel point gets from the origin, plus one grid cell's diagonal."""
    wheel = math.hypot(max(params.wheel_ahead, params.wheel_behind), params.track / 2)
    return max(float(np.hypot(*footprint(params).T).max()), wheel) + 0.15


CONTACT_SKIN = 0.002  # [m] push-out leaves the outline this far off an obstacle edge
CONTACT_ITERATIONS = 4  # push-out passes per physics step (each re-samples the distance field)
CONTACT_SWEEPS = 4  # Gauss-Seidel sweeps over one pass's contacts


def outline_offsets(yaw: float, params: SimParams) -> tuple[np.ndarray, np.ndarray]:
    """World-frame (dx, dz) [m] of the footprint outline's points from the origin at a yaw [deg]."""
    outline = footprint(params)
    heading = math.radians(yaw)
    c, s = math.cos(heading), math.sin(heading)
    return outline[:, 0] * c - outline[:, 1] * s, outline[:, 0] * s + outline[:, 1] * c


def outline_clearance(world: World, x: float, z: float, yaw: float, params: SimParams) -> float:
    """[m] the footprint outline's least signed distance to walls and boulders (< 0: penetrating)."""
    ox, oz = outline_offsets(yaw, params)
    return float(world.obstacle_distance_at(x + ox, z + oz)[0].min())


def push_out(world: World, x: float, z: float, yaw: float, vx: float, vz: float, params: SimParams,
             rotate: bool = True) -> tuple[float, float, float, float, float, bool]:
    """Resolve the footprint's penetration of walls and boulders: (x, z, yaw, vx, vz, contact).

    Unity's body-to-terrain contact has no friction and its solver pushes a penetrating body back
    out, so the body is moved along the obstacle normals until no outline point lies inside, and
    its velocity loses the component into the obstacle while keeping the one along it (it slides).
    A push at a point off the centre line also turns the body, as an impulse there would: the
    correction is shared between translation and yaw by the body's mass and moment of inertia
    (a uniform 1.02 x 0.85 m slab [E]), so a rover scraping a wall is swung along it. With
    ``rotate`` False (a turn in place, which Unity applies to the transform directly) the yaw is
    left alone: such a turn is never refused, the push-out only translates.

    Each pass linearises the signed distance field at the outline points and solves their
    non-penetration constraints together with a few Gauss-Seidel sweeps; where nothing satisfies
    them all (a gap narrower than the body's diagonal) the best compromise stays and the next step
    tries again.
    """
    length = params.body_front + params.body_rear
    turn_weight = 12.0 / (length ** 2 + (2 * params.body_half_width) ** 2) if rotate else 0.0  # [1/m^2] m / I
    normals: list[tuple[float, float]] = []
    touching = False
    for _ in range(CONTACT_ITERATIONS):
        ox, oz = outline_offsets(yaw, params)
        distance, grad_x, grad_z = world.obstacle_distance_at(x + ox, z + oz)
        inside = np.flatnonzero(distance < 0.0)
        if not inside.size:
            touching = bool(normals) or float(distance.min()) < 2 * CONTACT_SKIN
            break
        touching = True
        norm = np.maximum(np.hypot(grad_x[inside], grad_z[inside]), 1e-9)
        nx, nz = grad_x[inside] / norm, grad_z[inside] / norm
        lever = ox[inside] * nz - oz[inside] * nx  # [m] how much a yaw (rad) moves the point along n
        rows = zip(nx.tolist(), nz.tolist(), lever.tolist(), (CONTACT_SKIN - distance[inside]).tolist())
        constraints = [(a, b, k, need, 1.0 / (1.0 + turn_weight * k * k)) for a, b, k, need in rows]
        tx = tz = turn = 0.0
        for _ in range(CONTACT_SWEEPS):
            for a, b, k, need, gain in constraints:
                short = need - (a * tx + b * tz + k * turn)
                if short > 0.0:
                    push = short * gain
                    tx, tz, turn = tx + push * a, tz + push * b, turn + push * turn_weight * k
        x, z, yaw = x + tx, z + tz, (yaw + math.degrees(turn)) % 360.0
        normals.extend((a, b) for a, b, *_ in constraints)
    for a, b in normals:
        into = vx * a + vz * b
        if into < 0.0:
            vx, vz = vx - into * a, vz - into * b
    return x, z, yaw, vx, vz, touching


Rock = tuple[float, float, float]  # a sample rock on the ground: x, z [m], size across [m]


def rock_top(rocks: tuple[Rock, ...], x: float, z: float, params: SimParams) -> float:
    """[m] the height of the sample rocks' domes at (x, z) above the ground they stand on (0 off every rock)."""
    top = 0.0
    for rock_x, rock_z, size in rocks:
        reach_sq = (size / 2) ** 2
        off_sq = (x - rock_x) ** 2 + (z - rock_z) ** 2
        if off_sq < reach_sq:
            top = max(top, params.sample_height_per_size * size * math.sqrt(1.0 - off_sq / reach_sq))
    return top


def wheel_ground(world: World, x: float, z: float) -> float:
    """[m] the ground a wheel at (x, z) rests on: the terrain's bilinear height, but beside a boulder (one of the
    four cells it interpolates between is a boulder's) the lowest of the others. A boulder is a rock standing on
    the floor, its relief here a dome with a near-vertical edge, and the body's contact keeps the footprint only
    mm off it while a wheel may stand 3 cm from its face: interpolating up that face lifted a wheel 0.3-0.4 m onto
    rock nothing rolls on (generated world 5's neck: the rover tipped 12-15 deg, and gravity then held it back).
    Walls are the terrain itself, which the wheels ride up (the recordings climb them to 29-38 deg)."""
    height = world.height_at_point(x, z)
    if height <= 0.0 or world.boulders is None:  # flat floor: no boulder among the four cells (each stands above it)
        return height
    n = world.heights.shape[0]
    col = min(max(math.floor(x / world.resolution - 0.5), 0), n - 2)
    row = min(max(math.floor(z / world.resolution - 0.5), 0), n - 2)
    boulders, heights = world.boulders, world.heights
    cells = ((row, col), (row, col + 1), (row + 1, col), (row + 1, col + 1))
    if not any(boulders.item(r, c) for r, c in cells):
        return height
    ground = [heights.item(r, c) for r, c in cells if not boulders.item(r, c)]
    return min(ground) if ground else height


def settle(state: BodyState, params: SimParams, world: World, rocks: tuple[Rock, ...] = ()) -> BodyState:
    """Elevation, terrain pitch and roll from the ground under the four wheels (:func:`wheel_ground`), sample
    ``rocks`` on the ground included (:func:`rock_top`)."""
    limit = reach(params)
    near = tuple(rock for rock in rocks if (rock[0] - state.x) ** 2 + (rock[1] - state.z) ** 2 < limit * limit)
    if not near and world.clearance_at(state.x, state.z) > limit:
        return replace(state, elevation=-params.origin_below_ground, terrain_pitch=0.0, roll=0.0)
    heading = math.radians(state.yaw)
    c, s = math.cos(heading), math.sin(heading)
    half = params.track / 2
    wheels = [(state.x + ahead * c - left * s, state.z + ahead * s + left * c)
              for ahead, left in ((params.wheel_ahead, half), (params.wheel_ahead, -half),
                                  (-params.wheel_behind, half), (-params.wheel_behind, -half))]
    fl, fr, rl, rr = (wheel_ground(world, x, z) + rock_top(near, x, z, params) for x, z in wheels)
    pitch = math.degrees(math.atan2((rl + rr) / 2 - (fl + fr) / 2, params.wheelbase))
    roll = math.degrees(math.atan2((fr + rr) / 2 - (fl + rl) / 2, params.track))
    return replace(state, elevation=float((fl + fr + rl + rr) / 4 - params.origin_below_ground),
                   terrain_pitch=pitch, roll=roll)


def _move_towards(current: float, target: float, max_delta: float) -> float:
    if abs(target - current) <= max_delta:
        return target
    return current + math.copysign(max_delta, target - current)


def _fixed_turn_step(state: BodyState, dt: float) -> BodyState:
    unity_yaw = 90.0 - state.yaw
    target = state.fixed_turn_target
    new_unity = _move_towards(unity_yaw, target, state.fixed_turn_rate * dt)
    yaw = (90.0 - new_unity) % 360.0
    if new_unity == target:
        return replace(state, yaw=yaw, kinematic=False, fixed_turn_target=None, fixed_turn_rate=0.0)
    return replace(state, yaw=yaw)


def start_fixed_turn(state: BodyState, control: Control, angle: float, duration: float | None,
                     params: SimParams) -> BodyState:
    """Begin a fixed turn if the simulator would accept it (speed 0, no input, none running)."""
    if (reported_speed(state, params) != 0.0 or control.motor_input or control.steer != 0.0
            or state.fixed_turn_target is not None or state.kinematic):
        return state
    if duration is None:
        duration = angle / params.turn_in_place_rate
    rate = math.inf if duration == 0 else angle / duration
    unity_yaw = 90.0 - state.yaw
    return replace(state, vx=0.0, vz=0.0, kinematic=True, turning_in_place=False,
                   fixed_turn_target=unity_yaw + angle, fixed_turn_rate=rate)


def transition(state: BodyState, control: Control, params: SimParams, world: World, dt: float,
               rocks: tuple[Rock, ...] = ()) -> BodyState:
    """One physics step of ``dt`` seconds under the stored ``control`` among the sample ``rocks`` on the ground;
    returns the new state."""
    if state.fixed_turn_target is not None:
        return settle(_fixed_turn_step(state, dt), params, world, rocks)
    if state.kinematic:
        return state
    s = control.steer / params.max_steer
    speed_sq = state.vx ** 2 + state.vz ** 2
    turning = state.turning_in_place
    if s != 0.0 and not control.motor_input and speed_sq < params.turn_in_place_max_speed_sq:
        turning = True
    if control.motor_input or s == 0.0:
        turning = False
    yaw = state.yaw
    held = False
    braking = 0.0
    if turning:
        # The wheels stand at +-45 deg, tangent to the turn (sim-facts §2): they roll with it but would skid sideways
        # under any translation, so they hold the origin as braked wheels do, and the centre of mass swings about it
        # (its velocity is set from the body's whole pitch rate once the ground under the turned wheels is known).
        yaw_rate = 0.0
        heading = math.radians(yaw)
        v = state.vx * math.cos(heading) + state.vz * math.sin(heading)
        pitch_rate = state.accel_pitch_rate if state.held else catch(v, state.accel_pitch_rate, params)[1]
        accel_pitch, pitch_rate = pitch_step(state.accel_pitch, pitch_rate, 0.0, params.held_pitch_frequency,
                                             params.held_pitch_damping, dt)
        held = True
        yaw = (yaw + s * params.turn_in_place_rate * dt) % 360.0
        vx = vz = 0.0
        x, z = state.x, state.z
    else:
        heading = math.radians(yaw)
        c, sn = math.cos(heading), math.sin(heading)
        v = state.vx * c + state.vz * sn
        held = control.throttle == 0.0 and (state.held or abs(origin_speed(v, state.accel_pitch_rate, params))
                                             < params.hold_speed)
        if held:
            pitch_rate = state.accel_pitch_rate if state.held else catch(v, state.accel_pitch_rate, params)[1]
            accel_pitch, pitch_rate = pitch_step(state.accel_pitch, pitch_rate, 0.0,
                                                 params.held_pitch_frequency, params.held_pitch_damping, dt)
            new_v, forward = -params.com_below_origin * math.radians(pitch_rate), 0.0
        else:
            braking = brake_step(state.braking, control.brake, origin_speed(v, state.accel_pitch_rate, params),
                                 params, dt)
            slope = slope_acceleration(state.terrain_pitch, params)
            new_v = longitudinal_speed(v, state.yaw_rate, control, params, dt, braking, slope)
            per_throttle = (params.drive_accel_per_throttle if control.throttle >= 0
                            else params.reverse_accel_per_throttle)
            drive = control.throttle * per_throttle if control.motor_input else 0.0
            # gravity pulls at the centre of mass and pitches nothing; the cap below scales the velocity, not the
            # tyre forces
            resistance = (new_v - v) / dt - drive - slope
            cap = params.max_forward_speed if control.throttle >= 0 else params.max_reverse_speed
            new_v = max(-cap, min(cap, new_v))
            target = params.pitch_per_drive * drive + params.pitch_per_resistance * resistance
            accel_pitch, pitch_rate = pitch_step(state.accel_pitch, state.accel_pitch_rate, target,
                                                 params.pitch_frequency, params.pitch_damping, dt)
            forward = origin_speed(new_v, pitch_rate, params)
            stops = abs(forward) < params.brake_hold_speed or forward * v <= 0.0 or new_v * v <= 0.0
            if control.brake > 0.0 and control.throttle == 0.0 and stops:  # the brakes stop the wheels: held
                new_v, pitch_rate = catch(new_v, pitch_rate, params)
                held, forward = True, 0.0
        yaw_rate = yaw_rate_step(state.yaw_rate, params.steer_yaw_ratio * bicycle_yaw_rate(forward, control, params),
                                 forward, params, dt)
        yaw = (yaw + yaw_rate * dt) % 360.0
        heading = math.radians(yaw)
        c, sn = math.cos(heading), math.sin(heading)
        vx, vz = new_v * c, new_v * sn
        x, z = state.x + forward * c * dt, state.z + forward * sn * dt
    contact = False
    if world.clearance_at(x, z) <= reach(params):
        x, z, yaw, vx, vz, contact = push_out(world, x, z, yaw, vx, vz, params, rotate=not turning)
    moved = settle(replace(state, x=x, z=z, yaw=yaw, vx=vx, vz=vz, turning_in_place=turning, held=held,
                           yaw_rate=yaw_rate, braking=braking, accel_pitch=accel_pitch, accel_pitch_rate=pitch_rate,
                           contact=contact), params, world, rocks)
    if not turning:
        return moved
    # Turning in place over uneven ground tilts the body with the ground under its wheels, and the centre of mass,
    # com_below_origin below the held origin, moves with the whole pitch rate (rimoune, csv rows 387-412: the origin
    # moves 1 cm in 1.7 s of turning on a wall foot while Speed swings between -0.05 and -0.25 m/s with the pitch).
    centre = -params.com_below_origin * math.radians(pitch_rate + (moved.terrain_pitch - state.terrain_pitch) / dt)
    heading = math.radians(moved.yaw)
    return replace(moved, vx=centre * math.cos(heading), vz=centre * math.sin(heading))
