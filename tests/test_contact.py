"""Contact with walls and boulders as Unity has it: frictionless sliding, push-out, turns never refused.

The property test draws random poses touching a wall or a boulder on the Unity world and on
generated worlds and checks, from every one, that turning in place turns exactly as commanded and
that some command frees the rover (>= 0.1 m away or >= 10 deg turned, without penetrating).
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rover.sim.dynamics import (BodyState, Control, SimParams, footprint, outline_clearance, push_out, settle,
                                transition)
from rover.sim.world import flat_world, generate_world, unity_world

PARAMS = SimParams()
DT = PARAMS.physics_dt
PENETRATION_TOLERANCE = 0.01  # [m] deepest an outline point may sit inside an obstacle and count as free
FREED_DISTANCE, FREED_TURN = 0.1, 10.0  # [m], [deg] the stuck-span thresholds of rover mission
TRY_SECONDS = 3.0
BOULDER_AREA = 20.0  # [m^2] blocked patches smaller than this are boulders, the rest walls


@pytest.fixture(scope="module")
def flat():
    return flat_world()


@pytest.fixture(scope="module")
def unity(unity_dir, ground_truth_path):
    return unity_world(ground_truth_path, unity_dir / "terrain_height_zx_513.npy",
                       unity_dir / "sample_spawn_points_xz.csv")


def run(world, state, control, seconds):
    for _ in range(int(round(seconds / DT))):
        state = transition(state, control, PARAMS, world, DT)
    return state


def turned(before: float, after: float) -> float:
    return (after - before + 180.0) % 360.0 - 180.0


def frees(world, state: BodyState, control: Control) -> bool:
    """Does holding ``control`` from ``state`` get the rover clear within TRY_SECONDS?"""
    moved = state
    for _ in range(int(TRY_SECONDS / DT)):
        moved = transition(moved, control, PARAMS, world, DT)
        far = math.hypot(moved.x - state.x, moved.z - state.z) >= FREED_DISTANCE
        if (far or abs(turned(state.yaw, moved.yaw)) >= FREED_TURN) and \
                outline_clearance(world, moved.x, moved.z, moved.yaw, PARAMS) >= -PENETRATION_TOLERANCE:
            return True
    return False


COMMANDS = (Control(steer=15.0), Control(steer=-15.0), Control(throttle=-1.0), Control(throttle=1.0))


def test_a_head_on_rover_stops_at_the_wall_and_backs_off_freely(flat):
    state = run(flat, settle(BodyState(x=190.0, z=100.0, yaw=0.0), PARAMS, flat), Control(throttle=1.0), 10.0)
    assert state.contact and state.horizontal_speed < 0.05 and abs(turned(0.0, state.yaw)) < 0.1
    assert 194.9 < state.x + PARAMS.body_front <= 195.0
    backed = run(flat, state, Control(throttle=-1.0), 2.0)
    assert backed.x < state.x - 1.0 and not backed.contact


def test_a_glancing_rover_slides_along_the_wall_and_is_swung_parallel(flat):
    state = settle(BodyState(x=190.0, z=100.0, yaw=60.0), PARAMS, flat)
    state = run(flat, state, Control(throttle=1.0), 6.0)
    assert state.z > 106.0 and 70.0 < state.yaw < 90.0  # kept going along it, heading swung towards it
    assert outline_clearance(flat, state.x, state.z, state.yaw, PARAMS) >= -PENETRATION_TOLERANCE


def test_a_boulder_hit_at_speed_off_centre_does_not_stop_the_rover_dead(flat):
    boulder = np.zeros(flat.blocked.shape, np.uint8)
    cv2.circle(boulder, (1100, 1003), 6, 1, -1)  # a 1.3 m boulder at (110, 100.3)
    blocked = flat.blocked | (boulder > 0)
    world = replace(flat, blocked=blocked, heights=np.where(blocked, 1.0, flat.heights).astype(np.float32))
    state = settle(BodyState(x=105.0, z=99.4, yaw=0.0, vx=3.0), PARAMS, world)  # 0.9 m off its centre
    hit = False
    for _ in range(int(2.0 / DT)):
        state = transition(state, Control(throttle=1.0), PARAMS, world, DT)
        hit |= state.contact
        assert outline_clearance(world, state.x, state.z, state.yaw, PARAMS) >= -PENETRATION_TOLERANCE
    assert hit and state.x > 111.0 and state.horizontal_speed > 2.5  # past the boulder, still moving


def contact_poses(world, count: int, rng: np.random.Generator):
    """Random non-penetrating rover poses whose outline touches an obstacle: (state, is_boulder)."""
    _, labels, stats, _ = cv2.connectedComponentsWithStats(world.blocked.astype(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] * world.resolution ** 2 < BOULDER_AREA
    small[0] = False
    edge = world.blocked & (cv2.dilate((~world.blocked).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    rows, cols = np.nonzero(edge)
    is_boulder = small[labels[rows, cols]]
    outline = footprint(PARAMS)
    poses = []
    for want_boulder in (True, False):
        pool = np.flatnonzero(is_boulder == want_boulder)
        attempts = 0
        while sum(b == want_boulder for _, b in poses) < count // 2 and attempts < 20 * count:
            attempts += 1
            i = pool[rng.integers(len(pool))]
            qx, qz = (cols[i] + 0.5) * world.resolution, (rows[i] + 0.5) * world.resolution
            yaw = float(rng.uniform(0.0, 360.0))
            ahead, left = outline[rng.integers(len(outline))]
            heading = math.radians(yaw)
            x = qx - ahead * math.cos(heading) + left * math.sin(heading)
            z = qz - ahead * math.sin(heading) - left * math.cos(heading)
            x, z, yaw, _, _, _ = push_out(world, x, z, yaw, 0.0, 0.0, PARAMS, rotate=False)
            clearance = outline_clearance(world, x, z, yaw, PARAMS)
            if -PENETRATION_TOLERANCE <= clearance <= 0.05 and world.obstacle_distance_at(
                    np.array([x]), np.array([z]))[0][0] > 0.3:
                poses.append((settle(BodyState(x=x, z=z, yaw=yaw), PARAMS, world), want_boulder))
    return poses


@pytest.mark.parametrize("name", ["unity", "generated:1", "generated:3"])
def test_no_wall_or_boulder_contact_pose_traps_the_rover_and_turns_are_never_refused(name, request):
    world = request.getfixturevalue("unity") if name == "unity" else generate_world(int(name.split(":")[1]))
    count = 400 if name == "unity" else 300  # 1,000 poses in all, half of them at boulders
    poses = contact_poses(world, count, np.random.default_rng(10))
    assert len(poses) == count and sum(b for _, b in poses) == count // 2
    trapped, refused = [], []
    for state, _ in poses:
        for steer in (15.0, -15.0):
            after = run(world, state, Control(steer=steer), 0.5)
            if abs(turned(state.yaw, after.yaw) - steer / 15.0 * PARAMS.turn_in_place_rate * 0.5) > 1e-6:
                refused.append((state.x, state.z, state.yaw, steer))
        if not any(frees(world, state, command) for command in COMMANDS):
            trapped.append((round(state.x, 2), round(state.z, 2), round(state.yaw, 1)))
    assert not refused and not trapped


@pytest.mark.parametrize("x, z, yaw", [(89.56, 81.95, 11.5), (121.97, 122.35, 154.0)])
def test_issue_poses_turn_and_free(unity, x, z, yaw):
    """Issue 10: at the first, steer -15 turned nothing for 5 s; at the second a footprint corner on a
    0.1 m step of the wall cancelled forward, reverse and both turns."""
    state = settle(BodyState(x=x, z=z, yaw=yaw), PARAMS, unity)
    turning = run(unity, state, Control(steer=-15.0), 5.0)
    assert turned(yaw, turning.yaw) == pytest.approx(turned(0.0, -225.0), abs=1e-6)
    assert outline_clearance(unity, turning.x, turning.z, turning.yaw, PARAMS) >= -PENETRATION_TOLERANCE
    freeing = [frees(unity, state, command) for command in COMMANDS]
    assert freeing[:3] == [True, True, True]  # both turns and reverse (forward may face the wall)
