"""The decision step over hand-made polar data and telemetry: beams, steering, every mode change, pickups."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover.config import DecisionConfig, MappingConfig
from rover.decision import (
    Mode, decide, drive, forward_clearance, get_steer_angle, no_obstacle_ahead, target_speed,
)
from rover.perception import Perception
from rover.protocol import Command, Telemetry
from rover.state import RoverState
from rover.supporting_functions import load_ground_truth

CONFIG = DecisionConfig()
SIGHTINGS = MappingConfig().rock_min_sightings  # a rock seen this often, from places apart, is located
BEAM = math.radians(CONFIG.beam_width)


def ground(navigable, max_range: float = 12.0, fov: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """Polar (dist [m], angle [rad]) of the navigable points of a 0.1 m ground grid in the camera's view.

    ``navigable(forward, left)`` says which ground points are open; everything else is wall.
    """
    forward, left = np.meshgrid(np.arange(0.7, max_range, 0.1), np.arange(-12.0, 12.05, 0.1), indexing="ij")
    forward, left = forward.ravel(), np.round(left.ravel(), 6)
    angles = np.arctan2(left, forward)
    keep = (np.abs(angles) <= math.radians(fov)) & navigable(forward, left)
    return np.hypot(forward[keep], left[keep]), angles[keep]


OPEN_FIELD = ground(lambda f, l: np.ones_like(f, bool))
LEFT_WALL = ground(lambda f, l: l < 1.0)
DEAD_END = ground(lambda f, l: f < 1.5)
NARROW_GAP = ground(lambda f, l: (f < 2.0) | (np.abs(l) < 0.2))
WIDE_GAP = ground(lambda f, l: (f < 1.8) | (np.abs(l) < 1.2))
LEFT_BRANCH = ground(lambda f, l: ((l > -1.0) & (l < 1.0)) | ((l > 0) & (f > 2.0) & (f < 3.5)))
RIGHT_TURN_ONLY = ground(lambda f, l: (f < 1.5) | ((l < -0.5) & (f < 4.0)))


def beams(polar):
    return no_obstacle_ahead(*polar, CONFIG.near_range, BEAM)


# ---------------------------------------------------------------- beams and steering

def test_open_field_is_open_with_one_wide_region_and_straight_steering():
    is_open, regions = beams(OPEN_FIELD)
    assert is_open
    assert len(regions) == 1
    low, high = regions[0]
    assert low < math.radians(-40) and high > math.radians(40)
    assert abs(get_steer_angle(regions)) < 3.0


def test_left_wall_keeps_a_margin_by_steering_right_of_it():
    is_open, regions = beams(LEFT_WALL)
    assert is_open
    assert len(regions) == 1
    high = regions[0][1]
    assert math.radians(15) < high < math.radians(30)  # the wall 1 m left cuts the ring at about 20-25 deg
    steer = get_steer_angle(regions)
    assert -15.0 <= steer < -3.0


def test_dead_end_has_no_region_and_is_closed():
    assert beams(DEAD_END) == (False, [])


def test_gap_narrower_than_a_beam_is_closed_and_a_wide_one_is_open():
    assert beams(NARROW_GAP) == (False, [])
    is_open, regions = beams(WIDE_GAP)
    assert is_open and len(regions) == 1


def test_regions_are_contiguous_and_at_least_a_beam_wide():
    for polar in (OPEN_FIELD, LEFT_WALL, WIDE_GAP, LEFT_BRANCH, RIGHT_TURN_ONLY):
        _, regions = beams(polar)
        for low, high in regions:
            assert high - low >= BEAM - 1e-9
        for (_, high), (low, _) in zip(regions, regions[1:]):
            assert low > high  # sorted right to left, separated by a closed bin


def test_steering_takes_the_middle_of_the_leftmost_region_within_15_degrees():
    right, left = (math.radians(-40), math.radians(-20)), (math.radians(10), math.radians(30))
    assert get_steer_angle([right, left]) == pytest.approx(15.0)  # middle 20 deg, clamped
    assert get_steer_angle([right]) == pytest.approx(-15.0)
    assert get_steer_angle([(math.radians(-4), math.radians(16))]) == pytest.approx(6.0)
    assert get_steer_angle([]) == 0.0


def test_a_way_only_to_the_right_is_closed_ahead_but_offers_a_region():
    is_open, regions = beams(RIGHT_TURN_ONLY)
    assert not is_open
    assert regions and all(high <= 0 for _, high in regions)


def test_clearance_measures_the_free_lane_ahead():
    assert forward_clearance(*OPEN_FIELD, 0.7) >= 11.0
    assert forward_clearance(*DEAD_END, 0.7) == pytest.approx(1.5, abs=0.5)
    assert forward_clearance(np.empty(0), np.empty(0), 0.7) == 0.0


def test_speed_is_higher_on_long_straight_lanes_than_near_walls_or_in_turns():
    fast = target_speed(CONFIG, 20.0, 0.0)
    assert fast == pytest.approx(CONFIG.max_speed)
    assert target_speed(CONFIG, 3.0, 0.0) < fast
    assert target_speed(CONFIG, 20.0, 15.0) < fast
    assert target_speed(CONFIG, 0.0, 0.0) == pytest.approx(CONFIG.creep_speed)


def test_drive_never_leaves_all_pedals_off_and_brakes_when_too_fast():
    slow = drive(CONFIG, 0.1, 15.0, 0.1)
    assert slow.throttle > 0 and slow.brake == 0  # all pedals off would start a turn in place
    fast = drive(CONFIG, 4.0, 0.0, 1.0)
    assert fast.brake > 0 and fast.throttle == 0


# ---------------------------------------------------------------- telemetry-driven mode changes

def telemetry(**overrides) -> Telemetry:
    values = dict(steering_angle=0.0, throttle=0.0, brake=0.0, speed=0.0, x=100.0, y=100.0, pitch=0.0,
                  yaw=0.0, roll=0.0, near_sample=False, picking_up=False, sample_count=6, samples_x=(),
                  samples_y=(), image=np.zeros((160, 320, 3), np.uint8), time=None)
    values.update(overrides)
    return Telemetry(**values)


def perception(polar, rock: tuple[float, float] | None = None) -> Perception:
    dists, angles = polar
    return Perception(vision_image=np.zeros((160, 320, 3), np.uint8), nav_dists=dists, nav_angles=angles,
                      obs_dists=np.empty(0), obs_angles=np.empty(0),
                      rock_dist=None if rock is None else rock[0], rock_angle=None if rock is None else rock[1])


class Rig:
    """Feeds frames to decide() on a fresh state with a manual clock.

    The heading follows the simulator's turn in place (45 deg/s at full steer, throttle and
    brake 0) unless a frame sets ``yaw``; position and speed are whatever each frame says.
    """

    def __init__(self, config: DecisionConfig = CONFIG):
        self.state = RoverState.fresh()
        self.state.start = (100.0, 100.0)
        self.config = config
        self.now = 0.0
        self.yaw = 0.0
        self.last = None

    def step(self, polar=OPEN_FIELD, dt: float = 0.1, rock=None, **fields):
        self.now += dt
        if self.last is not None and self.last.throttle == 0 and self.last.brake == 0 and self.last.steer:
            self.yaw = (self.yaw + 45.0 * self.last.steer / 15.0 * dt) % 360.0
        fields.setdefault("yaw", self.yaw)
        self.last = decide(self.state, telemetry(**fields), perception(polar, rock), self.config, self.now)
        return self.last

    @property
    def mode(self) -> Mode:
        return self.state.navigation.mode


def test_forward_drives_with_throttle_in_the_open():
    rig = Rig()
    command = rig.step()
    assert rig.mode is Mode.FORWARD
    assert command.throttle > 0 and command.brake == 0 and not command.pickup


def test_forward_to_stop_brakes_then_turns_in_place_then_drives_on_when_open():
    rig = Rig()
    rig.step()
    glimpse = rig.step(DEAD_END, speed=2.0, dt=0.04)  # one closed frame is not enough to stop
    assert rig.mode is Mode.FORWARD and glimpse.brake > 0  # but it slows down
    rig.step(OPEN_FIELD, speed=2.0, dt=0.04)
    rig.step(DEAD_END, speed=2.0, dt=0.04)
    braking = rig.step(DEAD_END, speed=2.0, dt=CONFIG.stop_delay)
    assert rig.mode is Mode.STOP
    assert braking.brake > 0 and braking.throttle == 0
    turning = rig.step(DEAD_END, speed=0.0)
    assert (turning.throttle, turning.brake, turning.steer) == (0.0, 0.0, CONFIG.stop_turn_steer)
    assert rig.mode is Mode.STOP
    driving = rig.step(OPEN_FIELD, speed=0.0)
    assert rig.mode is Mode.FORWARD and driving.throttle > 0


def test_a_wall_right_ahead_stops_at_once():
    rig = Rig()
    rig.step()
    rig.step(ground(lambda f, l: f < 1.0), speed=1.0, dt=0.04)
    assert rig.mode is Mode.STOP


def test_stop_turns_toward_a_branch_on_the_left():
    rig = Rig()
    rig.step()
    left_only = ground(lambda f, l: (f < 1.5) | ((l > 0.5) & (f < 4.0)))
    rig.step(left_only, speed=0.0, dt=1.0)
    rig.step(left_only, speed=0.0, dt=1.0)
    turning = rig.step(left_only, speed=0.0)
    assert rig.mode is Mode.STOP and turning.steer == 15.0 and turning.throttle == turning.brake == 0


def test_stop_needs_a_wider_way_than_forward_to_drive_on():
    narrow = ground(lambda f, l: (f < 1.5) | (np.abs(l) < 0.6))  # open for a beam, not for the go beam
    is_open, _ = beams(narrow)
    wide_open, _ = no_obstacle_ahead(*narrow, CONFIG.near_range, math.radians(CONFIG.go_beam_width))
    assert is_open and not wide_open
    rig = Rig()
    rig.step(DEAD_END, speed=0.0)
    rig.step(DEAD_END, speed=0.0, dt=1.0)
    assert rig.mode is Mode.STOP
    rig.step(narrow, speed=0.0)
    assert rig.mode is Mode.STOP
    rig.step(OPEN_FIELD, speed=0.0)
    assert rig.mode is Mode.FORWARD


def _run_until_blocked(rig: Rig, x: float = 100.0) -> float:
    """Ask for throttle in the open while not moving; returns when blocked fires."""
    started = rig.now
    while rig.mode is not Mode.BLOCKED:
        rig.step(OPEN_FIELD, speed=0.0, x=x)
        assert rig.now - started < CONFIG.blocked_time + 1.0
    return rig.now - started


def _run_recovery(rig: Rig, x: float = 100.0, backs_up: bool = True) -> list:
    """Step through a recovery facing +x; the rover moves back 0.05 m a frame under reverse
    throttle unless ``backs_up`` is False (caught behind), and never moves forward."""
    commands = []
    while rig.mode is Mode.BLOCKED:
        commands.append(rig.step(OPEN_FIELD, speed=0.0, x=x))
        if backs_up and commands[-1].throttle < 0:
            x -= 0.05
        assert len(commands) < 200
    return commands


def test_blocked_fires_after_blocked_time_without_progress_not_while_moving():
    rig = Rig()
    for i in range(100):  # 10 s of progress at 1 m/s: never blocked
        rig.step(OPEN_FIELD, speed=1.0, x=100.0 + 0.1 * i)
    assert rig.mode is Mode.FORWARD
    waited = _run_until_blocked(rig, x=115.0)
    assert CONFIG.blocked_time <= waited <= CONFIG.blocked_time + 0.5


def test_blocked_recovery_backs_up_then_turns_in_place_then_resumes_forward():
    rig = Rig()
    _run_until_blocked(rig)
    commands = _run_recovery(rig)
    reversing = [c for c in commands if c.throttle < 0]
    turning = [c for c in commands if c.throttle == 0 and c.brake == 0 and abs(c.steer) == 15.0]
    assert reversing and turning
    assert commands.index(reversing[-1]) < commands.index(turning[0])
    assert rig.mode is Mode.FORWARD


def test_a_recovery_that_cannot_back_up_drives_ahead_instead():
    """A rear corner caught on a wall: reversing moves nothing, and turning in place swings the
    corner further in, so forward is the only way out."""
    rig = Rig()
    _run_until_blocked(rig)
    commands = _run_recovery(rig, backs_up=False)
    turn = next(i for i, c in enumerate(commands) if c.throttle == 0 and c.brake == 0 and c.steer)
    reversing = [i for i, c in enumerate(commands[:turn]) if c.throttle < 0]
    ahead = [i for i, c in enumerate(commands[:turn]) if c.throttle > 0]
    assert reversing and ahead and reversing[-1] < ahead[0]
    assert len(reversing) * 0.1 == pytest.approx(CONFIG.reverse_check_time, abs=0.15)
    assert len(ahead) * 0.1 == pytest.approx(CONFIG.recovery_reverse[0], abs=0.15)
    assert rig.mode is Mode.FORWARD


def test_seed_blocked_stop_loop_escalates_instead_of_repeating():
    """The seed looped forever: blocked -> turn -> forward -> blocked at the same spot. Here each
    repeat within the recovery window backs up longer and turns the other way."""
    rig = Rig()
    signature = []
    for _ in range(3):
        _run_until_blocked(rig)
        commands = _run_recovery(rig)
        reverse_frames = sum(c.throttle < 0 for c in commands)
        turn_side = next(math.copysign(1, c.steer) for c in commands if c.throttle == 0 and c.brake == 0)
        signature.append((reverse_frames, turn_side))
    assert signature[0][1] != signature[1][1]  # tries the other side
    assert signature[2][0] > signature[0][0]  # backs up longer
    assert len(set(signature)) == 3


def test_recovery_level_resets_after_the_window():
    rig = Rig()
    _run_until_blocked(rig)
    first = _run_recovery(rig)
    for i in range(int(CONFIG.recovery_window / 0.1) + 10):
        rig.step(OPEN_FIELD, speed=1.0, x=100.0 + 0.1 * i)
    _run_until_blocked(rig, x=100.0 + 0.1 * i)
    again = _run_recovery(rig, x=100.0 + 0.1 * i)
    side = [next(math.copysign(1, c.steer) for c in cs if c.throttle == 0 and c.brake == 0) for cs in (first, again)]
    assert side[0] == side[1]


def test_a_turn_in_place_that_makes_no_headway_is_blocked():
    rig = Rig()
    rig.step(DEAD_END, speed=0.0)
    while rig.mode is Mode.STOP or rig.now < 1.0:
        rig.step(DEAD_END, speed=0.0, yaw=30.0)  # pinned against a wall: the spin does not turn it
        assert rig.now < CONFIG.stop_delay + CONFIG.turn_stall_time + 1.0
    assert rig.mode is Mode.BLOCKED
    assert rig.step(DEAD_END, speed=0.0, yaw=30.0).throttle < 0  # backs off first


def test_turning_in_place_without_finding_a_way_escalates_to_blocked():
    rig = Rig()
    rig.step(DEAD_END, speed=0.0)
    while rig.mode in (Mode.FORWARD, Mode.STOP):
        rig.step(DEAD_END, speed=0.0)
        assert rig.now < CONFIG.stop_turn_timeout + CONFIG.stop_delay + 1.0
    assert rig.mode is Mode.BLOCKED
    assert rig.now > CONFIG.stop_turn_timeout


# ---------------------------------------------------------------- samples

def test_rock_in_view_starts_an_approach_that_slows_and_steers_at_it():
    rig = Rig()
    rig.step(speed=3.0)
    command = rig.step(rock=(4.0, math.radians(10)), speed=3.0)
    assert rig.mode is Mode.APPROACH
    assert command.brake > 0 or command.throttle < 0.5  # slowing down from 3 m/s
    command = rig.step(rock=(3.5, math.radians(10)), speed=1.0)
    assert command.steer > 0


def test_pickup_sequence_brakes_until_stopped_picks_once_waits_and_resumes():
    rig = Rig()
    rig.step(speed=1.0)
    rig.step(rock=(2.0, 0.0), speed=1.0)
    assert rig.mode is Mode.APPROACH
    rolling = rig.step(rock=(1.0, 0.0), speed=0.4, near_sample=True)
    assert rig.mode is Mode.PICKUP and not rolling.pickup and rolling.brake > 0
    pick = rig.step(speed=0.0, near_sample=True)
    assert pick.pickup
    waiting = [rig.step(speed=0.0, near_sample=True, picking_up=True) for _ in range(100)]  # the 10 s
    assert not any(c.pickup for c in waiting)
    assert all(c.throttle == 0 for c in waiting)
    backing = [rig.step(speed=-0.5, sample_count=5) for _ in range(int(CONFIG.pickup_backout / 0.1) - 1)]
    assert rig.mode is Mode.PICKUP and all(c.throttle < 0 and c.steer == 0 for c in backing)
    rig.step(speed=-0.5, sample_count=5)
    rig.step(speed=-0.5, sample_count=5)  # brakes the reverse out
    resumed = rig.step(speed=0.0, sample_count=5)
    assert rig.mode is Mode.FORWARD and resumed.throttle > 0
    assert len(rig.state.navigation.collected) == 1
    rig.step(rock=(1.2, 0.0), speed=0.0, sample_count=5)  # a stale sighting of the picked rock
    assert rig.mode is Mode.FORWARD


def test_unanswered_pickup_is_retried_only_after_the_retry_interval():
    rig = Rig()
    sent = [rig.step(speed=0.0, near_sample=True).pickup for _ in range(25)]  # never answered
    assert rig.mode is Mode.PICKUP
    assert sent[0] and sum(sent) == math.ceil(25 * 0.1 / CONFIG.pickup_retry)


def test_approach_gives_a_lost_rock_up_and_ignores_it_for_a_while():
    rig = Rig()
    rig.step(rock=(5.0, 0.0), speed=1.0)  # the rock is at x = 105
    assert rig.mode is Mode.APPROACH
    x = 100.0
    while rig.mode is Mode.APPROACH:
        x += 0.05
        rig.step(speed=0.5, x=x)
        assert rig.now < CONFIG.rock_lost_time + 1.0
    assert rig.mode is Mode.FORWARD
    rig.step(rock=(105.0 - x, 0.0), speed=0.5, x=x)
    assert rig.mode is Mode.FORWARD


frames = st.fixed_dictionaries({
    "speed": st.sampled_from([0.0, 0.0, 0.05, 0.5, 2.0, -0.3]),
    "near_sample": st.booleans(),
    "picking_up": st.booleans(),
    "rock": st.sampled_from([None, (1.0, 0.0), (3.0, 0.4), (6.0, -0.3)]),
    "polar": st.sampled_from([OPEN_FIELD, DEAD_END, LEFT_WALL]),
    "dt": st.sampled_from([0.04, 0.5, 3.0]),
})


@settings(max_examples=60, deadline=None)
@given(st.lists(frames, min_size=1, max_size=60))
def test_never_a_pickup_unless_near_and_stopped_and_not_busy(stream):
    rig = Rig()
    for frame in stream:
        command = rig.step(**frame)
        if command.pickup:
            assert frame["near_sample"] and frame["speed"] == 0 and not frame["picking_up"]


# ---------------------------------------------------------------- frontiers and home

def _paint(state: RoverState, navigable: np.ndarray) -> None:
    """Write a map into the rover's own world map: navigable cells and walls around them."""
    for evidence in (state.worldmap.evidence, state.worldmap.drive_evidence):
        evidence[...] = 0
        evidence[..., 2][navigable] = 5.0
        evidence[..., 0][~navigable] = 5.0


def _drove(rig: Rig, xs, y: float = 100.0) -> None:
    """Record a track the rover drove earlier (visited cells), as decide() itself marks them."""
    rig.step(x=xs[0], y=y)
    for x in xs:
        rig.state.navigation.visited[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2] = True


def corridor(rig: Rig) -> None:
    navigable = np.zeros((200, 200), bool)
    navigable[95:106, 90:131] = True  # 11 m wide, from x = 90 to x = 130
    _paint(rig.state, navigable)


def _find_nothing(rig: Rig, x: float, **fields) -> None:
    """Go to and fro about ``x`` for longer than stagnation_time, finding no new ground."""
    for i in range(int(CONFIG.stagnation_time / 0.5) + 3):
        rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=x + 0.5 * (i % 2), **fields)


def _goto_east_end(rig: Rig) -> None:
    corridor(rig)
    _drove(rig, range(90, 112))
    rig.state.worldmap.drive_evidence[95:106, 126:131] = 0  # the east end is still unknown
    _find_nothing(rig, 100.0)
    assert rig.mode is Mode.GOTO


def test_stagnation_sends_the_rover_to_the_nearest_unexplored_ground():
    rig = Rig()
    _goto_east_end(rig)
    goal = rig.state.navigation.goal
    assert 111 + CONFIG.explore_radius <= goal[0] <= 125 and 95 <= goal[1] <= 105
    path = rig.state.navigation.path
    assert path[0][0] == pytest.approx(100.5, abs=1.0) and path[-1][0] == pytest.approx(goal[0] + 0.5)


def _side_canyon_goal(obstacle: float) -> tuple[int, int]:
    """Goal of the first frontier search in the corridor swept from x = 97 east to its end, with a
    side canyon going south at x = 106..109 whose ground reads ``obstacle`` evidence; the
    corridor's unswept west end is the other ground to explore, nearer by path."""
    rig = Rig()
    corridor(rig)
    canyon = rig.state.worldmap.drive_evidence[80:95, 106:110]
    canyon[...] = 0
    canyon[..., 0] = obstacle
    _drove(rig, range(97, 131))
    _find_nothing(rig, 100.0)
    assert rig.mode is Mode.GOTO
    return rig.state.navigation.goal


def test_a_side_canyon_seen_only_from_afar_is_looked_into_before_nearer_leftovers():
    weak = 0.8 * CONFIG.weak_obstacle_evidence * MappingConfig().drive_obstacle_weight  # a wall's projection
    assert weak / MappingConfig().drive_obstacle_weight > CONFIG.min_evidence  # seen: not plain frontier
    mouth = _side_canyon_goal(weak)
    assert 105 <= mouth[0] <= 110 and mouth[1] <= 96, mouth
    west_end = _side_canyon_goal(5.0)  # the same ground seen up close as wall: no mouth
    assert west_end[0] <= 93, west_end


def _frontier_goal_by_the_northern_canyon(ground_truth: np.ndarray, config: DecisionConfig) -> tuple[int, int]:
    """Goal of a frontier search on the Unity map as seen at Unity seed 5's pass by the northern canyon's
    mouth (nearest-first, session 6): all of the floor and the wall faces beside it seen, except the canyon
    beyond its mouth (x 95..122, y >= 129, 16 m away) and a 4 x 4 m nook of the eastern wall foot (x 138..141,
    y 112..115, 12 m away); the rover at (128.6, 117.6), one sample left, the map not growing."""
    floor = ground_truth.astype(bool)
    seen = np.ones_like(floor)
    seen[129:, 95:123] = False
    seen[112:116, 138:142] = False
    navigable = floor & seen
    beside = cv2.dilate(navigable.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    rig = Rig(config)
    evidence = rig.state.worldmap.drive_evidence
    evidence[..., 2], evidence[..., 0] = 20.0 * navigable, 20.0 * (~floor & beside & seen)
    memory = rig.state.navigation
    shape = floor.shape
    memory.visited, memory.impassable = np.zeros(shape, bool), np.zeros(shape, bool)
    memory.first_visit, memory.last_visit = np.full(shape, np.inf, np.float32), np.full(shape, -np.inf, np.float32)
    memory.gain_anchor = rig.state.worldmap.ground_cells()
    rig.now = 360.0
    memory.last_gain_time = rig.now - 2 * config.stagnation_time  # stagnating: the next frame searches
    rig.step(OPEN_FIELD, dt=0.04, speed=1.0, x=128.6, y=117.6, yaw=52.2, sample_count=1)
    assert rig.mode is Mode.GOTO
    return rig.state.navigation.goal


def test_a_canyon_mouth_passed_by_on_the_unity_map_is_explored_before_a_nearer_nook(ground_truth_path):
    ground_truth = load_ground_truth(ground_truth_path)
    goal = _frontier_goal_by_the_northern_canyon(ground_truth, CONFIG)
    assert 110 <= goal[0] <= 126 and goal[1] >= 120, goal  # towards the canyon
    nearest = _frontier_goal_by_the_northern_canyon(ground_truth, dataclasses.replace(CONFIG, frontier_gain_weight=0.0))
    assert nearest[0] >= 130 and nearest[1] <= 117, nearest  # the old order: the nook, nearer


def _path_cells(rig: Rig) -> set[tuple[int, int]]:
    return {(int(x), int(y)) for x, y in rig.state.navigation.path}


def test_a_block_on_a_path_marks_the_cell_ahead_and_the_next_path_goes_round_it():
    rig = Rig()
    _goto_east_end(rig)
    assert (107, 100) in _path_cells(rig)  # straight east along the corridor's middle
    goal = rig.state.navigation.goal
    while rig.mode is not Mode.BLOCKED:  # stopped dead at x = 105.9, heading east
        rig.step(OPEN_FIELD, speed=0.0, x=105.9, y=100.5, yaw=0.0)
        assert rig.now < 30.0
    assert rig.state.navigation.impassable[100, 107] and rig.state.navigation.impassable.sum() == 1
    _run_recovery(rig, x=105.9)
    rig.step(OPEN_FIELD, speed=0.0, x=105.9, y=100.5, yaw=0.0)
    assert rig.mode is Mode.GOTO and rig.state.navigation.goal == goal
    assert (107, 100) not in _path_cells(rig)


def test_a_goal_blocked_goal_blocked_limit_times_is_given_up():
    rig = Rig()
    _goto_east_end(rig)
    goal = rig.state.navigation.goal
    for attempt in range(CONFIG.goal_blocked_limit):
        assert rig.mode is Mode.GOTO and rig.state.navigation.goal == goal, attempt
        while rig.mode is not Mode.BLOCKED:
            rig.step(OPEN_FIELD, speed=0.0, x=105.9, y=100.5, yaw=0.0)
        _run_recovery(rig, x=105.9)
    rig.step(OPEN_FIELD, speed=0.0, x=105.9, y=100.5, yaw=0.0)
    assert (goal[0] + 0.5, goal[1] + 0.5) in rig.state.navigation.finished_goals
    assert rig.mode is not Mode.GOTO or rig.state.navigation.goal != goal


def test_remembered_blocks_that_cut_the_way_home_are_forgotten():
    rig = Rig()
    navigable = np.zeros((200, 200), bool)
    navigable[100, 100:121] = True  # a one-cell lane from the start (100, 100) east to x = 120
    _paint(rig.state, navigable)
    rig.step(speed=1.0, x=100.5, y=100.5, sample_count=0)
    _drove(rig, range(100, 121), y=100.5)
    rig.state.navigation.impassable[95:106, 110] = True  # blocks across the lane and the track beside it
    for _ in range(int(CONFIG.stagnation_time / 0.5) + 3):
        rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=119.5, y=100.5, sample_count=0)
    assert rig.mode is Mode.HOME
    assert (110, 100) in _path_cells(rig) and not rig.state.navigation.impassable.any()


def test_home_when_all_samples_are_in_and_nothing_is_left_to_explore_then_done_at_the_start():
    rig = Rig()
    corridor(rig)
    rig.step(speed=1.0, x=100.0, sample_count=0)  # the start (100, 100)
    for lane in (97.0, 103.0, 100.0):  # swept even for the closer search
        _drove(rig, range(90, 131), y=lane)
    for _ in range(int(CONFIG.stagnation_time / 0.5) + 3):
        command = rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=120.0, sample_count=0)
    assert rig.mode is Mode.HOME
    assert command.throttle > 0 or command.brake > 0 or abs(command.steer) == 15.0
    path = rig.state.navigation.path
    assert math.hypot(path[-1][0] - 100.5, path[-1][1] - 100.5) <= 1.5
    rig.step(speed=0.5, x=101.0, y=100.5, sample_count=0)
    assert rig.mode is Mode.DONE
    held = rig.step(speed=0.0, x=101.0, y=100.5, sample_count=0, near_sample=True)
    assert held.brake > 0 and held.throttle == 0 and not held.pickup


@pytest.mark.parametrize("samples_left", [2, 0])
def test_a_swept_map_is_searched_closer_with_samples_missing_or_time_left_before_going_home(samples_left):
    rig = Rig()
    corridor(rig)
    _drove(rig, range(90, 131))  # along the middle, y = 100: the 11 m wide corridor counts as swept
    for i in range(int(CONFIG.stagnation_time / 0.5) + 3):
        rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=120.0 + 0.5 * (i % 2), sample_count=samples_left)
        assert rig.mode is not Mode.HOME
    assert rig.mode is Mode.GOTO and rig.state.navigation.fine_search
    goal = rig.state.navigation.goal
    assert abs(goal[1] + 0.5 - 100.0) > CONFIG.search_radius  # toward a side of the corridor


def _two_rooms(rig: Rig, band: int) -> None:
    """Two 11 m wide rooms split at x = 111 by a band ``band`` cells thick that the map reads as
    wall; the west room is swept (driven along y = 100), the east one never entered."""
    navigable = np.zeros((200, 200), bool)
    navigable[95:106, 90:111] = True
    navigable[95:106, 111 + band:135] = True
    _paint(rig.state, navigable)
    _drove(rig, range(90, 110))


def test_with_samples_missing_the_rover_crosses_a_thin_band_read_as_wall_to_unexplored_ground_slowly():
    rig = Rig()
    _two_rooms(rig, band=2)  # a floor neck the 1 m map reads as wall (its floor dark by the wall feet)
    _find_nothing(rig, 92.0, sample_count=2)
    memory = rig.state.navigation
    assert rig.mode is Mode.GOTO and memory.bridge_points is not None and memory.goal[0] >= 113
    crossing = [x for x, _ in _path_cells(rig) if 111 <= x <= 112]
    assert sorted(set(crossing)) == [111, 112]
    assert len(memory.bridge_points) == 2 and all(111 <= x < 113 for x, _ in memory.bridge_points)
    path, first = memory.path, int(np.flatnonzero(memory.path[:, 0] >= 111)[0])

    def drive_at(index: int) -> Command:
        (x, y), (ahead_x, ahead_y) = path[index], path[index + 1]
        yaw = math.degrees(math.atan2(ahead_y - y, ahead_x - x))
        return rig.step(OPEN_FIELD, dt=0.1, speed=1.0, x=x, y=y, yaw=yaw, sample_count=2)

    assert drive_at(first - 8).throttle > 0  # on the way
    near = drive_at(first - 2)
    assert near.brake > 0 and near.throttle == 0  # creeping into the band: it may be a wall


def test_a_bridge_that_is_a_true_wall_stops_the_rover_and_bars_the_cell_for_the_next_plan():
    rig = Rig()
    _two_rooms(rig, band=2)
    _find_nothing(rig, 92.0, sample_count=2)
    memory = rig.state.navigation
    bx, by = memory.bridge_points[0]
    x, y = bx - CONFIG.impassable_ahead, by  # the wall's face: the cell impassable_ahead in front is the bridge
    while rig.mode is not Mode.BLOCKED:
        command = rig.step(OPEN_FIELD, speed=0.0, x=x, y=y, yaw=0.0, sample_count=2)
        assert command.throttle <= CONFIG.throttle and rig.now < 60.0
    assert memory.impassable[int(by), int(bx)]
    while rig.mode is Mode.BLOCKED:
        rig.step(OPEN_FIELD, speed=0.0, x=x, y=y, yaw=0.0, sample_count=2)
        assert rig.now < 90.0
    rig.step(OPEN_FIELD, speed=0.0, x=x, y=y, yaw=0.0, sample_count=2)
    assert (int(bx), int(by)) not in _path_cells(rig)


@pytest.mark.parametrize("band, samples", [(4, 2), (2, 0)])
def test_no_crossing_of_a_thick_wall_nor_with_every_sample_aboard(band, samples):
    rig = Rig()
    _two_rooms(rig, band=band)
    _find_nothing(rig, 105.0, sample_count=samples)
    assert rig.state.navigation.bridge_points is None
    assert rig.mode in (Mode.HOME, Mode.GOTO, Mode.FORWARD, Mode.STOP)
    if rig.state.navigation.path is not None and rig.mode in (Mode.GOTO, Mode.HOME):
        assert all(x <= 110 for x, _ in _path_cells(rig))


def test_with_samples_missing_and_nothing_left_to_search_the_rover_revisits_the_stalest_ground_not_home():
    rig = Rig()
    navigable = np.zeros((200, 200), bool)
    navigable[98:103, 90:131] = True  # 5 m wide: the track along y = 100 covers it at any radius
    _paint(rig.state, navigable)
    _drove(rig, range(90, 131))
    memory = rig.state.navigation
    memory.last_visit[98:103, 90:131] = np.linspace(0.0, 40.0, 41, dtype=np.float32)  # west end driven longest ago
    modes = []
    for i in range(int(CONFIG.stagnation_time / 0.5) + 3):
        rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=120.0 + 0.5 * (i % 2), sample_count=2)
        modes.append(rig.mode)
    assert Mode.HOME not in modes and rig.mode is Mode.GOTO and memory.revisiting
    assert memory.goal[0] <= 91 and 98 <= memory.goal[1] <= 102  # the stalest cell, over revisit_distance away
    x, y = memory.path[-1]
    assert math.hypot(x - 120.0, y - 100.0) >= CONFIG.revisit_distance


def _sight(rig: Rig, x: float, y: float, sightings: int) -> None:
    """``sightings`` sightings of a rock at (x, y), from viewpoints a metre apart along a line 5 m west."""
    for i in range(sightings):
        rig.state.worldmap.add_rock(x, y, (x - 5.0, y - 2.0 + i))


def _stagnate_in_swept_corridor(rig: Rig, rock_sightings: int) -> None:
    """A swept corridor with a rock located (seen ``rock_sightings`` times) near its west end,
    and the rover going to and fro at its east end, finding nothing."""
    corridor(rig)
    _drove(rig, range(90, 131))
    _sight(rig, 92.0, 104.0, rock_sightings)
    _find_nothing(rig, 120.0, sample_count=2)


def test_a_located_rock_no_pickup_took_gets_a_trip_that_ends_in_an_approach():
    rig = Rig()
    _stagnate_in_swept_corridor(rig, SIGHTINGS)
    memory = rig.state.navigation
    assert rig.mode is Mode.GOTO and memory.sought_rock == pytest.approx((92.0, 104.0))
    goal = memory.goal
    assert math.hypot(goal[0] + 0.5 - 92.0, goal[1] + 0.5 - 104.0) <= CONFIG.rock_seek_radius
    rig.step(OPEN_FIELD, speed=0.5, x=goal[0] + 0.5, y=goal[1] + 0.5, sample_count=2)
    assert rig.mode is Mode.APPROACH and memory.rock == pytest.approx((92.0, 104.0))
    assert [rock for rock, _ in memory.rock_trips] == [pytest.approx((92.0, 104.0))]


def test_a_trip_that_finds_no_rock_at_its_end_drops_that_rock():
    """A mis-ranged sighting leaves a located rock where there is none: after a trip there shows
    nothing, no further trip goes there."""
    rig = Rig()
    _stagnate_in_swept_corridor(rig, SIGHTINGS)
    memory = rig.state.navigation
    x, y = memory.goal[0] + 0.5, memory.goal[1] + 0.5
    rig.step(OPEN_FIELD, speed=0.0, x=x, y=y, sample_count=2)
    assert rig.mode is Mode.APPROACH
    while rig.mode is Mode.APPROACH:  # nothing yellow in view
        rig.step(OPEN_FIELD, speed=0.0, x=x, y=y, sample_count=2)
        assert rig.now < 100.0
    assert memory.rocks_absent == [pytest.approx((92.0, 104.0))]
    rig.now += CONFIG.rock_ignore_time  # long after the approach's ignore has run out
    _find_nothing(rig, 120.0, sample_count=2)
    assert len(memory.rock_trips) == 1 and memory.sought_rock is None


def test_trips_to_a_rock_end_on_new_sides_and_stop_after_rock_seek_trips():
    """A sample by a boulder may be reachable from one side only: each new trip ends away from the
    earlier trips' goals, and after rock_seek_trips trips the rock is left alone."""
    rig = Rig()
    navigable = np.zeros((200, 200), bool)
    navigable[90:111, 80:131] = True  # 21 m wide: room on every side of the rock
    _paint(rig.state, navigable)
    _drove(rig, range(80, 131))
    _sight(rig, 100.0, 100.0, SIGHTINGS)
    memory = rig.state.navigation
    goals = []
    for trip in range(CONFIG.rock_seek_trips + 1):
        for i in range(int(CONFIG.stagnation_time / 0.5) + 3):  # finding nothing, well away from the rock
            rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=120.0 + 0.5 * (i % 2), sample_count=2)
            if memory.sought_rock is not None:
                break
        if trip == CONFIG.rock_seek_trips:
            assert memory.sought_rock is None and len(memory.rock_trips) == CONFIG.rock_seek_trips
            break
        assert memory.sought_rock == pytest.approx((100.0, 100.0))
        goal = memory.rock_trips[-1][1]
        assert math.dist(goal, (100.0, 100.0)) <= CONFIG.rock_seek_radius + 0.8
        assert all(math.dist(goal, earlier) >= CONFIG.rock_seek_radius for earlier in goals)
        goals.append(goal)
        memory.enter(Mode.FORWARD, rig.now)  # the trip ends without the sample (blocked on the way in)
        memory.sought_rock = None


@pytest.mark.parametrize("collected", [False, True])
def test_no_trip_to_a_rock_seen_too_rarely_or_already_picked_up(collected):
    """Picked up counts within rock_done_radius: a sample's mis-ranged sightings are no other sample."""
    rig = Rig()
    if collected:
        rig.state.navigation.collected.append((92.0 + CONFIG.rock_done_radius - 0.5, 104.0))
    _stagnate_in_swept_corridor(rig, SIGHTINGS if collected else SIGHTINGS - 1)
    assert rig.state.navigation.sought_rock is None and not rig.state.navigation.rock_trips


@pytest.mark.parametrize("samples_left, home_at", [(0, 12.0), (2, 30.0)])
def test_a_full_rover_leaves_in_time_to_be_home_by_return_by_and_any_rover_after_give_up_by(samples_left, home_at):
    """Driving away at 1 m/s from 10 m out, 2 m/s home, the way home checked every 2 s and counted
    2 s early: t + 2 + (10 + t) / 2 >= 25 from t = 12 s, so it leaves at the first check from then."""
    config = dataclasses.replace(CONFIG, return_by=25.0, return_speed=2.0, return_detour=1.0, give_up_by=30.0,
                                 stagnation_time=100.0, replan_interval=2.0)
    rig = Rig(config)
    corridor(rig)
    rig.step(speed=1.0, x=100.0, sample_count=samples_left)
    started = rig.now
    while rig.mode is Mode.FORWARD:
        rig.step(OPEN_FIELD, speed=1.0, x=110.0 + rig.now - started, sample_count=samples_left)
        assert rig.now < 40.0
    assert rig.mode is Mode.HOME
    late = config.replan_interval if samples_left == 0 else 0.0
    assert home_at - 0.15 <= rig.now - started <= home_at + late + 0.15


def test_a_full_rover_leaves_by_the_way_home_it_plans_not_the_straight_distance():
    """Home at (100, 100) is 10 m north of the rover, but a wall between them leaves the way round
    by x = 130 (about 70 m): at 2 m/s the rover must leave by return_by - 35 s - 2 s."""
    config = dataclasses.replace(CONFIG, return_by=60.0, return_speed=2.0, return_detour=1.0, stagnation_time=100.0)
    rig = Rig(config)
    navigable = np.zeros((200, 200), bool)
    navigable[97:104, 95:133] = navigable[87:94, 95:133] = True  # two 7 m corridors, y = 100 and y = 90
    navigable[87:104, 126:133] = True  # joined at the east end
    _paint(rig.state, navigable)
    rig.step(speed=1.0, x=100.0, y=100.0, sample_count=0)  # the start
    _drove(rig, range(100, 130), y=100.0)
    _drove(rig, range(100, 130), y=90.0)
    for i in range(60):  # to and fro at the west end of the y = 90 corridor
        rig.step(OPEN_FIELD, dt=0.5, speed=1.0, x=100.5 + 0.5 * (i % 2), y=90.5, sample_count=0)
        if rig.mode is not Mode.FORWARD:
            break
    assert rig.mode is Mode.HOME and 20.0 <= rig.now <= config.return_by - 60.0 / config.return_speed
    assert max(y for _, y in rig.state.navigation.path) == pytest.approx(100.5, abs=1.0)
    assert max(x for x, _ in rig.state.navigation.path) >= 126.0


