"""Rover physics against the measured table and the simulator's rules (sim-facts §2)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rover.sim.dynamics import (BodyState, Control, SimParams, bicycle_yaw_rate, brake_target, reported_speed, rock_top,
                                settle, start_fixed_turn, transition, wheel_ground)
from rover.sim.world import flat_world

PARAMS = SimParams()
DT = PARAMS.physics_dt


@pytest.fixture(scope="module")
def world():
    return flat_world()


def run(world, state, control, seconds):
    for _ in range(int(round(seconds / DT))):
        state = transition(state, control, PARAMS, world, DT)
    return state


def at_rest(world, yaw=0.0, x=100.0, z=100.0):
    return settle(BodyState(x=x, z=z, yaw=yaw), PARAMS, world)


def moving(world, speed, yaw=0.0):
    rad = math.radians(yaw)
    return replace(at_rest(world, yaw), vx=speed * math.cos(rad), vz=speed * math.sin(rad))


@pytest.mark.parametrize("throttle, speed", [(1.0, 0.5), (1.0, 4.0), (0.3, 1.5), (0.6, 3.0)])
def test_acceleration_is_the_fitted_law_per_throttle_and_speed(world, throttle, speed):
    state = transition(moving(world, speed), Control(throttle=throttle), PARAMS, world, DT)
    expected = PARAMS.drive_accel_per_throttle * throttle - PARAMS.drive_drag_per_speed * speed
    assert (state.horizontal_speed - speed) / DT == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(0.887 * throttle - 0.068 * speed, abs=0.03)  # sim-facts §10


def test_speed_saturates_at_five_forward_and_two_in_reverse(world):
    assert run(world, at_rest(world), Control(throttle=1.0), 20.0).horizontal_speed == pytest.approx(5.0)
    backwards = run(world, at_rest(world), Control(throttle=-1.0), 10.0)
    assert backwards.horizontal_speed == pytest.approx(2.0)
    assert reported_speed(backwards, PARAMS) == pytest.approx(-2.0)


def test_negative_throttle_at_speed_cuts_to_the_reverse_cap_at_once(world):
    state = transition(moving(world, 4.0), Control(throttle=-0.1), PARAMS, world, DT)
    assert state.horizontal_speed == pytest.approx(2.0, abs=0.01)


def test_coasting_drag_grows_with_speed(world):
    decel = {speed: (speed - run(world, moving(world, speed), Control(), 1.0).horizontal_speed) for speed in (1.0, 4.5)}
    assert decel[1.0] == pytest.approx(0.058, rel=0.05)  # sim-facts §10: 0.045-0.115 at 0.4-2 m/s
    assert decel[4.5] == pytest.approx(0.058 * 4.5, rel=0.05)  # 0.296 at 4-5 m/s


def settled_braking(world, speed, brake):
    """Moving at ``speed`` with the brakes' deceleration already settled at ``brake``."""
    state = moving(world, speed)
    return replace(state, braking=brake_target(brake, speed, PARAMS))


def test_brakes_level_off_near_the_measured_deceleration_and_do_not_reverse(world):
    at = {brake: (3.0 - run(world, settled_braking(world, 3.0, brake), Control(brake=brake), 0.2).horizontal_speed)
          / 0.2 for brake in (0.2, 1.0, 10.0)}
    assert at[1.0] == pytest.approx(2.68, rel=0.1)  # sim-facts §10: 2.68 m/s^2 at brake 1
    assert at[10.0] == pytest.approx(at[1.0], rel=0.01)
    assert at[0.2] < at[1.0]
    stopped = run(world, moving(world, 3.0), Control(brake=10.0), 2.0)
    held = run(world, stopped, Control(brake=10.0), 1.0)
    assert stopped.held and held.held and (held.x, held.z) == (stopped.x, stopped.z)  # the wheels hold it


def test_brakes_build_up_with_a_lag_and_lock_the_wheels_at_low_speed(world):
    """Above 1 m/s the recordings decelerate less than the law while a brake ramps up; below it any
    brake decelerates at 2-4.5 m/s^2 (the wheels lock and slide)."""
    onset = transition(moving(world, 3.0), Control(brake=1.0), PARAMS, world, DT)
    assert onset.braking == pytest.approx(PARAMS.brake_limit * DT / PARAMS.brake_lag)
    settled = run(world, moving(world, 3.0), Control(brake=1.0), 0.4)
    assert settled.braking == pytest.approx(PARAMS.brake_limit, rel=0.02)
    eased = transition(settled, Control(brake=0.1), PARAMS, world, DT)
    assert brake_target(0.1, 2.0, PARAMS) < eased.braking < PARAMS.brake_limit  # eases off with the lag
    coasting = transition(settled, Control(), PARAMS, world, DT)
    assert (settled.horizontal_speed - coasting.horizontal_speed) / DT == pytest.approx(
        PARAMS.coast_drag_per_speed * settled.horizontal_speed, rel=0.05)  # released: no torque at once
    slow = settled_braking(world, 1.0, 0.2)
    light = (1.0 - reported_speed(run(world, slow, Control(brake=0.2), 0.1), PARAMS)) / 0.1
    assert light > 2.0  # light brake below brake_slide_speed: the limit, not 4.5 x 0.2 = 0.9


def test_pitch_follows_the_tyre_forces_and_speed_rebounds_after_a_stop(world):
    """Unity pitches nose down (+) under drive, up under braking; its Speed is the centre of mass's,
    1 m below the origin, so after the wheels stop it swings back to about -0.2 m/s (ancabilloni, hmirzaei)."""
    driving = run(world, moving(world, 2.0), Control(throttle=1.0), 3.0)
    assert driving.pitch == pytest.approx(1.25, abs=0.25)  # logged: +1.2-1.4 deg at throttle 1, every speed
    capped = run(world, moving(world, 5.0), Control(throttle=1.0), 3.0)
    assert capped.pitch > 0.9  # the cap scales the velocity, the motor still pulls (logged 1.0-1.4)
    state, speeds, pitches = moving(world, 3.0), [], []
    for _ in range(int(2.5 / DT)):
        state = transition(state, Control(brake=1.0), PARAMS, world, DT)
        speeds.append(reported_speed(state, PARAMS))
        pitches.append(state.pitch)
    assert min(pitches) < -1.0  # nose up while braking (logged -1.4 to -3 deg)
    stop = next(i for i, held in enumerate(speeds) if held <= 0.0)
    assert -0.35 < min(speeds[stop:]) < -0.08  # the rebound (logged -0.15 to -0.24 m/s)
    assert abs(speeds[-1]) < 0.1  # and it dies away


def test_when_the_wheels_catch_the_centre_of_mass_keeps_part_of_its_speed(world):
    """The impulse that stops the origin is shared with the pitch: the centre of mass runs on and slows
    over a few steps (hmirzaei: 0.31, 0.15, 0.04 m/s frame by frame), it does not stop dead."""
    slow = moving(world, 0.4)
    assert not slow.held
    caught = transition(slow, Control(brake=0.2), PARAMS, world, DT)
    assert caught.held
    assert reported_speed(caught, PARAMS) == pytest.approx(0.4 * PARAMS.catch_speed_kept, abs=0.03)
    later = run(world, caught, Control(), 0.3)
    assert later.held and (later.x, later.z) == (caught.x, caught.z)  # the origin stays put
    assert reported_speed(later, PARAMS) < reported_speed(caught, PARAMS)  # the swing slows the centre of mass


@pytest.mark.parametrize("speed, steer, bicycle", [(5.0, 15.0, 34.7), (4.0, -15.0, -39.0)])
def test_yaw_rate_at_speed_is_a_share_of_the_kinematic_bicycle(world, speed, steer, bicycle):
    state = replace(moving(world, speed, yaw=90.0), yaw_rate=PARAMS.steer_yaw_ratio * bicycle)  # turning steadily
    after = transition(state, Control(throttle=1.0, steer=steer), PARAMS, world, DT)
    rate = ((after.yaw - state.yaw + 180) % 360 - 180) / DT
    assert rate == pytest.approx(PARAMS.steer_yaw_ratio * bicycle, rel=0.03)  # sim-facts §2's bicycle values
    assert 0.84 <= PARAMS.steer_yaw_ratio <= 0.97  # sim-facts §10: observed / bicycle 0.84-0.95


def test_yaw_rate_lags_the_steering_more_at_speed(world):
    """Recordings turn within the frame at 1.5-1.8 m/s but a frame or two late at 4-5 m/s."""
    share = {}
    for speed in (1.0, 5.0):
        state = moving(world, speed, yaw=90.0)
        steady = PARAMS.steer_yaw_ratio * bicycle_yaw_rate(speed, Control(throttle=1.0, steer=15.0), PARAMS)
        after = transition(state, Control(throttle=1.0, steer=15.0), PARAMS, world, DT)
        share[speed] = after.yaw_rate / steady
        settled = run(world, state, Control(throttle=0.01, steer=15.0), 0.6)
        assert settled.yaw_rate == pytest.approx(PARAMS.steer_yaw_ratio * bicycle_yaw_rate(
            settled.horizontal_speed, Control(throttle=0.01, steer=15.0), PARAMS), rel=0.02)
    assert share[1.0] == pytest.approx(1.0, rel=0.01)  # time constant 0.02 s: within one step
    assert share[5.0] == pytest.approx(DT / (PARAMS.yaw_lag_per_speed * 5.0))  # 0.1 s: a fifth per step
    assert run(world, replace(moving(world, 5.0), yaw_rate=30.0), Control(throttle=1.0), 0.5).yaw_rate < 0.3


def test_turning_at_speed_costs_acceleration(world):
    steady = PARAMS.steer_yaw_ratio * bicycle_yaw_rate(4.0, Control(throttle=1.0, steer=-15.0), PARAMS)
    straight = transition(moving(world, 4.0), Control(throttle=1.0), PARAMS, world, DT)
    turning = transition(replace(moving(world, 4.0), yaw_rate=steady), Control(throttle=1.0, steer=-15.0), PARAMS,
                         world, DT)
    lost = (straight.horizontal_speed - turning.horizontal_speed) / DT
    yaw_rate = math.radians(((turning.yaw - straight.yaw + 180) % 360 - 180) / DT)
    assert lost == pytest.approx(PARAMS.cornering_drag * 4.0 * abs(yaw_rate), rel=0.02)
    assert 0.1 < lost < 0.3  # test_dataset: 0.42 instead of 0.61 m/s^2 at full throttle and steer near 4 m/s


def test_negative_throttle_doubles_the_wheel_angle(world):
    state = moving(world, -1.0)
    forward = transition(state, Control(throttle=0.5, steer=10.0), PARAMS, world, DT)
    reverse = transition(state, Control(throttle=-0.5, steer=10.0), PARAMS, world, DT)
    assert abs(reverse.yaw - 360 * (reverse.yaw > 180)) > 1.9 * abs(forward.yaw - 360 * (forward.yaw > 180))


def test_turn_in_place_starts_at_standstill_without_motor_input_at_45_deg_per_s(world):
    state = run(world, at_rest(world, yaw=90.0), Control(steer=-15.0), 1.0)
    assert state.turning_in_place
    assert state.yaw == pytest.approx(45.0, abs=0.01)
    assert (state.x, state.z) == pytest.approx((100.0, 100.0))
    half = run(world, at_rest(world, yaw=90.0), Control(steer=7.5), 1.0)
    assert half.yaw == pytest.approx(112.5, abs=0.01)


def test_no_turn_in_place_with_any_brake_or_above_the_speed_threshold(world):
    braked = run(world, at_rest(world, yaw=90.0), Control(brake=10.0, steer=15.0), 1.0)
    assert not braked.turning_in_place and braked.yaw == pytest.approx(90.0)
    fast = transition(moving(world, 0.35, yaw=90.0), Control(steer=15.0), PARAMS, world, DT)
    assert not fast.turning_in_place
    slow = transition(moving(world, 0.3, yaw=90.0), Control(steer=15.0), PARAMS, world, DT)
    assert slow.turning_in_place


def test_turning_in_place_holds_the_origin_and_the_centre_of_mass_swings_about_it(world):
    """The wheels at +-45 deg roll with the turn only: a rover turning in at 0.3 m/s stops where it is, and its
    Speed (the centre of mass's) is what is left of the swing about the held wheels."""
    first = transition(moving(world, 0.3, yaw=90.0), Control(steer=15.0), PARAMS, world, DT)
    assert first.turning_in_place and first.held and (first.x, first.z) == (100.0, 100.0)
    later = run(world, first, Control(steer=15.0), 2.0)
    assert (later.x, later.z) == (100.0, 100.0) and later.yaw == pytest.approx(90.0 + 45.0 * (2.0 + DT), abs=0.01)
    assert abs(reported_speed(first, PARAMS)) < 0.3 and abs(reported_speed(later, PARAMS)) < 0.05


def test_turn_in_place_continues_past_the_speed_threshold_until_motor_input_or_zero_steer(world):
    state = replace(transition(at_rest(world), Control(steer=15.0), PARAMS, world, DT), vx=1.0)
    state = transition(state, Control(steer=15.0), PARAMS, world, DT)
    assert state.turning_in_place
    assert not transition(state, Control(steer=0.0), PARAMS, world, DT).turning_in_place
    assert not transition(state, Control(throttle=0.1, steer=15.0), PARAMS, world, DT).turning_in_place


def test_reported_speed_threshold_and_sign(world):
    assert reported_speed(moving(world, 0.009), PARAMS) == 0.0
    assert reported_speed(moving(world, 0.011), PARAMS) == pytest.approx(0.011)
    backwards = replace(moving(world, 1.0), yaw=180.0)
    assert reported_speed(backwards, PARAMS) == pytest.approx(-1.0)


def test_fixed_turn_is_clockwise_for_positive_angles_and_only_accepted_at_rest(world):
    state = start_fixed_turn(at_rest(world, yaw=90.0), Control(), 90.0, None, PARAMS)
    assert state.kinematic
    state = run(world, state, Control(throttle=1.0), 2.5)
    assert state.yaw == pytest.approx(0.0, abs=1e-6) and not state.kinematic
    refused = start_fixed_turn(moving(world, 1.0), Control(), 90.0, None, PARAMS)
    assert not refused.kinematic
    assert not start_fixed_turn(at_rest(world), Control(steer=1.0), 90.0, None, PARAMS).kinematic


def test_fixed_turn_with_negative_angle_and_positive_time_never_finishes(world):
    state = start_fixed_turn(at_rest(world, yaw=90.0), Control(), -30.0, 1.0, PARAMS)
    state = run(world, state, Control(), 20.0)
    assert state.kinematic and state.fixed_turn_target is not None


def test_pitch_and_roll_follow_the_terrain(world):
    n = world.heights.shape[0]
    ramp = np.tile(np.linspace(0, 20, n, dtype=np.float32), (n, 1))  # rises towards +x
    sloped = replace(world, heights=ramp)
    facing_uphill = settle(BodyState(x=100.0, z=100.0, yaw=0.0), PARAMS, sloped)
    assert facing_uphill.pitch == pytest.approx(-math.degrees(math.atan(0.1)), abs=0.05)  # nose up
    across = settle(BodyState(x=100.0, z=100.0, yaw=90.0), PARAMS, sloped)
    assert across.roll == pytest.approx(math.degrees(math.atan(0.1)), abs=0.05)  # right side (+x) up


def test_acceleration_pitches_the_nose_down_and_braking_up(world):
    accelerating = run(world, at_rest(world), Control(throttle=1.0), 1.0)
    braking = run(world, moving(world, 4.0), Control(brake=1.0), 0.5)
    assert braking.pitch < 0 < accelerating.pitch  # Unity's pitch: + nose down


def test_gravity_pulls_the_rolling_rover_along_the_terrain(world):
    n = world.heights.shape[0]
    ramp = replace(world, heights=np.tile(np.linspace(0, 4, n, dtype=np.float32), (n, 1)))  # 2 % up towards +x
    pull = PARAMS.gravity * math.sin(math.atan(0.02))  # 0.196 m/s^2
    for yaw, sign in ((0.0, -1.0), (180.0, 1.0)):  # uphill, downhill
        start = settle(moving(world, 2.0, yaw), PARAMS, ramp)
        flat = run(world, moving(world, 2.0, yaw), Control(), 1.0)
        sloped = run(ramp, start, Control(), 1.0)
        assert reported_speed(sloped, PARAMS) - reported_speed(flat, PARAMS) == pytest.approx(sign * pull, abs=0.01)
    parked = run(ramp, at_rest(ramp), Control(), 1.0)
    assert reported_speed(parked, PARAMS) == 0.0  # below hold_speed the tyres hold the origin: no creep


def test_a_wheel_beside_a_boulder_face_stands_on_the_floor_but_rides_up_a_wall(world):
    """Generated world 5's neck: the contact holds the footprint 1-5 mm off a boulder whose edge rises 0.4 m
    within a cell; interpolating up it lifted the front right wheel 0.31-0.38 m and tipped the rover 12-15 deg."""
    heights, blocked = world.heights.copy(), world.blocked.copy()
    heights[:, 1006:1100], blocked[:, 1006:1100] = 0.4, True  # a vertical face at x = 100.6 m
    boulder = replace(world, heights=heights, blocked=blocked, boulders=blocked)
    beside = settle(BodyState(x=100.6 - PARAMS.body_half_width - 0.003, z=100.0, yaw=90.0), PARAMS, boulder)
    assert beside.terrain_pitch == 0.0 and beside.roll == 0.0
    assert boulder.height_at_point(100.59, 100.0) > 0.1 and wheel_ground(boulder, 100.59, 100.0) == 0.0
    wall = replace(boulder, boulders=np.zeros_like(blocked))
    assert wheel_ground(wall, 100.59, 100.0) == wall.height_at_point(100.59, 100.0)


def test_a_wheel_whose_centre_passes_over_a_sample_rock_stands_on_it(world):
    """Unity's WheelCollider finds the ground with a ray through the wheel centre: over a sample rock it stands on
    the rock's dome (front right here: nose up, right side up), and off it on the floor again."""
    size = 0.17
    top = PARAMS.sample_height_per_size * size
    assert rock_top(((0.0, 0.0, size),), 0.0, 0.0, PARAMS) == pytest.approx(top)
    assert rock_top(((0.0, 0.0, size),), size / 2, 0.0, PARAMS) == 0.0
    front_right = (100.0 + PARAMS.wheel_ahead, 100.0 - PARAMS.track / 2, size)
    on_rock = settle(BodyState(x=100.0, z=100.0, yaw=0.0), PARAMS, world, (front_right,))
    assert on_rock.terrain_pitch == pytest.approx(-math.degrees(math.atan2(top / 2, PARAMS.wheelbase)))
    assert on_rock.roll == pytest.approx(math.degrees(math.atan2(top / 2, PARAMS.track)))
    assert on_rock.elevation == pytest.approx(top / 4 - PARAMS.origin_below_ground)
    driven = run(world, moving(world, 1.0), Control(throttle=0.1), 1.5)
    rocks = ((100.6, 100.0 - PARAMS.track / 2, size),)
    state, pitches = moving(world, 1.0), []
    for _ in range(75):
        state = transition(state, Control(throttle=0.1), PARAMS, world, DT, rocks)
        pitches.append(state.terrain_pitch)
    assert min(pitches) < -2.0 and max(pitches) > 2.0  # the front wheel rides over it, then the rear one
    # gravity pulls along the body's pitch (as on the wall feet): back while the front wheel is up, on while the
    # rear one is; the rover comes off the rock at its speed, 0.09 m behind
    assert pitches[-1] == 0.0 and state.horizontal_speed == pytest.approx(driven.horizontal_speed, abs=0.03)
    assert 0.0 < driven.x - state.x < 0.15
