"""Rover physics against the measured table and the simulator's rules (sim-facts §2)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rover.sim.dynamics import (BodyState, Control, SimParams, reported_speed, settle, start_fixed_turn,
                            transition)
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


@pytest.mark.parametrize("low, high, accel", [(0.0, 1.0, 0.85), (1.0, 2.0, 0.78), (2.0, 3.0, 0.71),
                                              (3.0, 4.0, 0.60), (4.0, 4.8, 0.45)])
def test_full_throttle_acceleration_follows_the_measured_bands(world, low, high, accel):
    state = moving(world, low + 0.05)
    steps = 0
    while state.horizontal_speed < high - 0.05:
        state = transition(state, Control(throttle=1.0), PARAMS, world, DT)
        steps += 1
    measured = (state.horizontal_speed - (low + 0.05)) / (steps * DT)
    assert measured == pytest.approx(accel, rel=0.05)


def test_speed_saturates_at_five_forward_and_two_in_reverse(world):
    assert run(world, at_rest(world), Control(throttle=1.0), 20.0).horizontal_speed == pytest.approx(5.0)
    backwards = run(world, at_rest(world), Control(throttle=-1.0), 10.0)
    assert backwards.horizontal_speed == pytest.approx(2.0)
    assert reported_speed(backwards, PARAMS) == pytest.approx(-2.0)


def test_negative_throttle_at_speed_cuts_to_the_reverse_cap_at_once(world):
    state = transition(moving(world, 4.0), Control(throttle=-0.1), PARAMS, world, DT)
    assert state.horizontal_speed == pytest.approx(2.0, abs=0.01)


def test_coasting_decelerates_at_the_measured_rate(world):
    state = run(world, moving(world, 5.0), Control(), 2.0)
    assert (5.0 - state.horizontal_speed) / 2.0 == pytest.approx(0.28, rel=0.02)


def test_full_brake_stops_at_the_friction_limit_and_does_not_reverse(world):
    state = run(world, moving(world, 4.0), Control(brake=1.0), 0.5)
    assert (4.0 - state.horizontal_speed) / 0.5 == pytest.approx(PARAMS.brake_decel, rel=0.02)
    assert run(world, state, Control(brake=10.0), 2.0).horizontal_speed == 0.0


@pytest.mark.parametrize("speed, steer, observed", [(5.0, 15.0, 34.7), (4.0, -15.0, -39.0)])
def test_yaw_rate_is_the_kinematic_bicycle_with_the_steering_law(world, speed, steer, observed):
    cruise = Control(throttle=0.0 if speed < 5 else 1.0, brake=0.0, steer=steer)
    state = moving(world, speed, yaw=90.0)
    after = transition(state, replace(cruise, throttle=1.0), PARAMS, world, DT)
    rate = ((after.yaw - state.yaw + 180) % 360 - 180) / DT
    assert rate == pytest.approx(observed, rel=0.03)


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


def test_acceleration_pitches_the_nose_up_and_braking_down(world):
    accelerating = run(world, at_rest(world), Control(throttle=1.0), 1.0)
    braking = run(world, moving(world, 4.0), Control(brake=1.0), 0.5)
    assert accelerating.pitch < 0 < braking.pitch
