"""Perception + rover state -> one command: the seed's forward / stop / blocked state machine, grown up.

The seed writeup's design is kept: the rover drives ``forward`` while the close-range beams
show a way ahead, steering at the middle of the leftmost navigable region (so it crawls
along the wall on its left, depth first through the canyons), ``stop``s and turns in place
when the way closes, and counts as ``blocked`` when it asks for throttle but does not move.
Added to it, each one small mode function picked from :data:`MODES`:

* ``blocked`` is an escalating recovery (back up, or drive ahead when backing up does not
  move the rover; turn one side, then the other, longer) with fixed durations, so the seed's
  endless blocked <-> stop loop cannot happen;
* ``approach`` / ``pickup``: drive to a seen rock, stop when ``near_sample``, pick it up
  (only when near and stopped: the simulator freezes otherwise), wait, resume;
* ``goto``: when crawling stops finding new ground, drive a planned path (rover's own map,
  wall margin) to a located rock no pickup took, else to the frontier cheapest by path cost
  plus the known share of the ground around it (a canyon's mouth before a pocket's end); once
  the map is swept, again to search_radius; ``home``: back to the start at the end; ``done``.

Only telemetry and the rover's own map are used, never the ground truth, so the same code
drives the real simulator. The clock is the mission clock passed in as ``now``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rover import planning
from rover.config import DecisionConfig
from rover.perception import Perception, WorldMap
from rover.protocol import Command, Telemetry
from rover.state import Mode, NavigationMemory, RoverState

log = logging.getLogger(__name__)

MAX_STEER = 15.0  # [deg] the simulator clamps steering here
ARM_REACH = 0.84  # [m] near_sample's capsule centre ahead of the rover origin (sim-facts section 3)
MIN_THROTTLE = 0.02  # keeps motor input on while driving, so a slow rover never starts turning in place
LANE_STEP, LANE_RANGE = 0.5, 20.0  # [m] forward_clearance's slices and their reach
_RING_LOW = -math.pi / 2  # [rad] the lower edge of no_obstacle_ahead's rightmost bin


DRIVING = (Mode.FORWARD, Mode.APPROACH, Mode.GOTO, Mode.HOME)  # watched for being blocked
ROCK_HUNTING = (Mode.FORWARD, Mode.STOP, Mode.GOTO)  # a seen rock interrupts these


@dataclass(frozen=True)
class Situation:
    """One frame as the mode functions see it, with the beams computed once."""

    telemetry: Telemetry
    perception: Perception
    config: DecisionConfig
    now: float  # [s] mission clock
    worldmap: WorldMap
    start: tuple[float, float]  # [m]
    samples_left: int
    open_ahead: bool
    regions: list[tuple[float, float]]  # [rad] navigable (low, high), right to left
    ring_counts: np.ndarray  # navigable points per close-range angular bin (ring_bins)
    clearance: float  # [m] free lane straight ahead

    @property
    def position(self) -> tuple[float, float]:
        return self.telemetry.x, self.telemetry.y


# ---------------------------------------------------------------- beams and steering (pure)

def no_obstacle_ahead(dist: np.ndarray, angles: np.ndarray, thresh: float, angle_thresh: float, *,
                      ring_depth: float = 1.0, bin_width: float = math.radians(2.0), fill: float = 0.4,
                      density: float = 100.0) -> tuple[bool, list[tuple[float, float]]]:
    """Is the way straight ahead open, and which angular regions are navigable at close range?

    Looks only at navigable pixels in the ring ``thresh - ring_depth <= dist <= thresh`` [m]:
    walls and boulders hide the ground behind them, so a direction is navigable when its
    angular bin holds at least ``fill`` of the pixels open ground would give there
    (``density`` px/m^2). Regions are runs of navigable bins at least ``angle_thresh`` [rad]
    wide, as (low, high) angles [rad, left positive] from right to left. The way ahead is
    open when a region reaches at least ``angle_thresh / 2`` to both sides of straight ahead.
    """
    bins = ring_bins(dist, angles, thresh, ring_depth, bin_width)
    counts = np.bincount(bins[bins >= 0], minlength=ring_bin_count(bin_width))
    return open_regions(counts, thresh, angle_thresh, ring_depth=ring_depth, bin_width=bin_width, fill=fill,
                        density=density)


def ring_bin_count(bin_width: float) -> int:
    """Angular bins of ``bin_width`` [rad] covering -90..90 deg."""
    return int(math.ceil(math.pi / bin_width))


def ring_bins(dist: np.ndarray, angles: np.ndarray, thresh: float, ring_depth: float, bin_width: float) -> np.ndarray:
    """Each point's angular bin (from -90 deg) in the ring ``thresh - ring_depth <= dist <= thresh``; -1 outside."""
    near = (dist >= thresh - ring_depth) & (dist <= thresh)
    index = np.floor((angles[near] - _RING_LOW) / bin_width).astype(np.int64)
    index[(index < 0) | (index >= ring_bin_count(bin_width))] = -1
    bins = np.full(dist.shape, -1, np.int64)
    bins[near] = index
    return bins


def open_regions(counts: np.ndarray, thresh: float, angle_thresh: float, *, ring_depth: float = 1.0,
                 bin_width: float = math.radians(2.0), fill: float = 0.4,
                 density: float = 100.0) -> tuple[bool, list[tuple[float, float]]]:
    """:func:`no_obstacle_ahead` from the navigable points per bin of :func:`ring_bins`."""
    inner = thresh - ring_depth
    # Pixels sit on a 0.1 m grid, coarser than a bin at this range: judge each bin with its neighbours.
    neighbourhood = counts.copy()
    neighbourhood[1:] += counts[:-1]
    neighbourhood[:-1] += counts[1:]
    expected = 3.0 * density * bin_width * (thresh ** 2 - inner ** 2) / 2.0
    navigable = neighbourhood >= fill * expected
    regions = []
    padded = np.concatenate(([False], navigable, [False]))
    changes = np.flatnonzero(padded[1:] != padded[:-1]).tolist()
    for first, stop in zip(changes[::2], changes[1::2]):
        low, high = _RING_LOW + first * bin_width, _RING_LOW + stop * bin_width
        if high - low >= angle_thresh - 1e-9:
            regions.append((float(low), float(high)))
    half = angle_thresh / 2.0
    is_open = any(low <= -half and high >= half for low, high in regions)
    return is_open, regions


def get_steer_angle(regions: list[tuple[float, float]]) -> float:
    """[deg] The middle of the leftmost region, within the simulator's +-15 deg (0 without regions)."""
    if not regions:
        return 0.0
    low, high = max(regions, key=lambda region: region[1])
    return clamp(math.degrees((low + high) / 2.0), -MAX_STEER, MAX_STEER)


def forward_clearance(dist: np.ndarray, angles: np.ndarray, half_width: float, *, step: float = LANE_STEP,
                      fill: float = 0.4, density: float = 100.0, max_range: float = LANE_RANGE) -> float:
    """[m] How far the navigable lane ``2 * half_width`` wide reaches straight ahead.

    The lane is cut into ``step`` [m] slices; the clearance ends at the first slice with
    less than ``fill`` of open ground's pixels after the first filled one (the camera does
    not see the ground right in front of the wheels). 0 when no slice is filled.
    """
    slices = lane_slices(dist, angles, half_width, step, max_range)
    counts = np.bincount(slices[slices >= 0], minlength=lane_slice_count(step, max_range))
    return lane_clearance(counts, half_width, step=step, fill=fill, density=density)


def lane_slice_count(step: float, max_range: float) -> int:
    """Slices of ``step`` [m] up to ``max_range`` [m], the last one partial."""
    return int(max_range / step) + 1


def lane_slices(dist: np.ndarray, angles: np.ndarray, half_width: float, step: float, max_range: float) -> np.ndarray:
    """Each point's ``step`` [m] slice ahead in the lane |left| <= half_width, 0 < forward < max_range; -1 outside."""
    lane = np.flatnonzero(np.abs(dist * np.sin(angles)) <= half_width)  # forward only for the few in the lane
    forward = dist.take(lane) * np.cos(angles.take(lane))
    ahead = (forward > 0) & (forward < max_range)
    slices = np.full(dist.shape, -1, np.int64)
    slices[lane[ahead]] = (forward[ahead] / step).astype(np.int64)
    return slices


def lane_clearance(counts: np.ndarray, half_width: float, *, step: float = LANE_STEP, fill: float = 0.4,
                   density: float = 100.0) -> float:
    """:func:`forward_clearance` from the navigable points per slice of :func:`lane_slices`."""
    filled = (counts >= fill * density * step * 2.0 * half_width).tolist()
    if True not in filled:
        return 0.0
    first = filled.index(True)
    end = filled.index(False, first) if False in filled[first:] else len(filled)
    return float(end * step)


def target_speed(config: DecisionConfig, clearance: float, steer: float) -> float:
    """[m/s] Fast when the lane ahead is long and straight, slow near walls and in turns."""
    room = max(clearance - config.stop_distance, 0.0)
    speed = min(config.max_speed, math.sqrt(2.0 * config.decel * room))
    speed *= 1.0 - config.turn_slowdown * min(abs(steer) / MAX_STEER, 1.0)
    return max(speed, config.creep_speed)


def drive(config: DecisionConfig, speed: float, steer: float, target: float) -> Command:
    """Throttle or brake toward ``target`` [m/s]; never all pedals off (that would turn in place)."""
    steer = clamp(steer, -MAX_STEER, MAX_STEER)
    if speed > target + 0.3:
        return Command(brake=min(config.brake, config.brake_gain * (speed - target)), steer=steer)
    throttle = clamp(config.throttle_gain * (target - speed), MIN_THROTTLE, config.throttle)
    return Command(throttle=throttle, steer=steer)


def clamp(value: float, low: float, high: float) -> float:
    """``value`` limited to [low, high] as a float, like float(np.clip(...)) without numpy's per-call cost."""
    return float(min(max(value, low), high))


def turn_in_place(steer: float) -> Command:
    """Throttle and brake exactly 0 with full steer: the simulator spins the rover at 45 deg/s."""
    return Command(steer=math.copysign(MAX_STEER, steer))


def angle_between(to: float, frm: float) -> float:
    """[deg] The turn from heading ``frm`` to heading ``to`` [deg], wrapped to [-180, 180), left positive."""
    return (to - frm + 180.0) % 360.0 - 180.0


def heading_error(position: tuple[float, float], yaw: float, point) -> float:
    """[deg] Bearing of ``point`` relative to the heading ``yaw`` [deg] (as :func:`angle_between`)."""
    bearing = math.degrees(math.atan2(point[1] - position[1], point[0] - position[0]))
    return angle_between(bearing, yaw)


def own_map(worldmap: WorldMap, passable_share: float = 0.5,
            min_evidence: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(passable, known) boolean grids of the rover's own map.

    Passable: at least ``passable_share`` of the cell's evidence is navigable (0.5 is the
    metrics' "navigable >= obstacle"; lower admits narrow canyons seen only from afar, whose
    cells are part wall). Known: more than ``min_evidence`` frames' worth of votes, weighted by
    nearness, so ground glimpsed only from afar (a side canyon's mouth past a wall) stays unexplored.
    """
    votes = worldmap.drive_evidence
    nav, obs = votes[..., 2], votes[..., 0]
    return (nav > 0) & (nav >= passable_share * (nav + obs)), worldmap.drive_certainty() > min_evidence


# ---------------------------------------------------------------- the state machine

def decide(state: RoverState, telemetry: Telemetry, perception: Perception, config: DecisionConfig,
           now: float) -> Command:
    """Pick the command for this frame; updates ``state.navigation`` in place."""
    memory = state.navigation
    bin_width = math.radians(config.bin_width)
    ring_counts = perception.nav_histogram(ring_bins, (config.near_range, config.ring_depth, bin_width),
                                           ring_bin_count(bin_width))
    is_open, regions = open_regions(
        ring_counts, config.near_range, math.radians(config.beam_width), ring_depth=config.ring_depth,
        bin_width=bin_width, fill=config.bin_fill, density=config.pixel_density)
    lane_counts = perception.nav_histogram(lane_slices, (config.corridor_half_width, LANE_STEP, LANE_RANGE),
                                           lane_slice_count(LANE_STEP, LANE_RANGE))
    situation = Situation(
        telemetry=telemetry, perception=perception, config=config, now=now, worldmap=state.worldmap,
        start=state.start or (telemetry.x, telemetry.y), samples_left=telemetry.sample_count,
        open_ahead=is_open, regions=regions, ring_counts=ring_counts,
        clearance=lane_clearance(lane_counts, config.corridor_half_width, step=LANE_STEP, fill=config.bin_fill,
                                 density=config.pixel_density))
    _remember_ground(memory, situation)
    _interrupt(memory, situation)
    command = MODES[memory.mode](memory, situation)
    _watch_progress(memory, situation, command)
    return command


def _remember_ground(memory: NavigationMemory, s: Situation) -> None:
    """Mark the rover's cell visited and note when the map last found new ground."""
    size = s.worldmap.size
    if memory.visited is None or memory.visited.shape != (size, size):
        memory.visited = np.zeros((size, size), bool)
        memory.impassable = np.zeros((size, size), bool)
        memory.first_visit = np.full((size, size), np.inf, np.float32)
        memory.last_visit = np.full((size, size), -np.inf, np.float32)
        memory.last_gain_time = s.now
    x, y = int(s.telemetry.x), int(s.telemetry.y)
    if 0 <= x < size and 0 <= y < size:
        if s.now - memory.first_visit[y, x] < s.config.revisit_age:
            memory.old_ground_since = None
        elif memory.old_ground_since is None:
            memory.old_ground_since = s.now
        block = (slice(max(y - 1, 0), y + 2), slice(max(x - 1, 0), x + 2))
        memory.visited[block] = True
        np.minimum(memory.first_visit[block], np.float32(s.now), out=memory.first_visit[block])
        memory.last_visit[block] = s.now
    memory.known_cells = s.worldmap.ground_cells()  # far walls are not new ground
    if memory.known_cells >= memory.gain_anchor + s.config.min_new_cells:
        memory.gain_anchor = memory.known_cells
        memory.last_gain_time = s.now


def _interrupt(memory: NavigationMemory, s: Situation) -> None:
    """Events that override the current mode: a pickup under way, a sample in reach, a rock in view."""
    t = s.telemetry
    if t.picking_up and memory.mode is not Mode.PICKUP:
        _leave_for(memory, Mode.PICKUP, s.now, "lifting")
    elif t.near_sample and s.samples_left > 0 and memory.mode not in (Mode.PICKUP, Mode.DONE):
        _leave_for(memory, Mode.PICKUP, s.now, "stopping")
    elif memory.mode in ROCK_HUNTING and s.samples_left > 0:
        rock = _rock_in_view(memory, s)
        if rock is not None:
            memory.rock, memory.rock_seen, memory.rock_sighted = rock, s.now, True
            _leave_for(memory, Mode.APPROACH, s.now)


def _leave_for(memory: NavigationMemory, mode: Mode, now: float, phase: str = "") -> None:
    """Switch to an errand (approach, pickup, recovery) that returns to the current travel mode."""
    if memory.mode in (Mode.FORWARD, Mode.GOTO, Mode.HOME):
        memory.resume = memory.mode
    elif memory.mode is Mode.STOP:
        memory.resume = Mode.FORWARD
    memory.enter(mode, now, phase)


def _resume(memory: NavigationMemory, s: Situation) -> Command:
    mode = memory.resume
    memory.enter(mode, s.now)
    memory.planned_at = -math.inf  # the map moved on while away: re-plan any path first
    memory.progress_xy = None
    return MODES[mode](memory, s)


def _rock_in_view(memory: NavigationMemory, s: Situation) -> tuple[float, float] | None:
    """World position [m] of the nearest visible rock worth approaching, if any."""
    p = s.perception
    if p.rock_dist is None or p.rock_angle is None or p.rock_dist > s.config.rock_range:
        return None
    heading = math.radians(s.telemetry.yaw) + p.rock_angle
    rock = (s.telemetry.x + p.rock_dist * math.cos(heading), s.telemetry.y + p.rock_dist * math.sin(heading))
    radius = s.config.rock_merge_radius
    memory.rock_ignored = [entry for entry in memory.rock_ignored if entry[2] > s.now]
    skip = [(x, y) for x, y, _ in memory.rock_ignored] + memory.collected
    if any(math.hypot(rock[0] - x, rock[1] - y) < radius for x, y in skip):
        return None
    return rock


def _watch_progress(memory: NavigationMemory, s: Situation, command: Command) -> None:
    """Blocked = throttle requested while moving less than blocked_distance for blocked_time.

    The seed's rule (speed < 0.05 m/s for 10 s) generalised to progress over the ground, so
    sliding along a wall at a crawl counts too. A turn in place that makes no headway (a
    corner against a wall stops the spin) is blocked as well.
    """
    _watch_turning(memory, s, command)
    here = s.position
    if command.throttle <= 0 or memory.progress_xy is None or memory.mode not in DRIVING or \
            math.hypot(here[0] - memory.progress_xy[0], here[1] - memory.progress_xy[1]) >= s.config.blocked_distance:
        memory.progress_xy, memory.progress_time = here, s.now
    elif s.now - memory.progress_time > s.config.blocked_time:
        level = memory.recovery_level + 1 if s.now - memory.recovery_end < s.config.recovery_window else 0
        memory.recovery_level = level % len(s.config.recovery_reverse)
        _mark_impassable(memory, s)
        _enter_blocked(memory, s)
        memory.progress_xy = None


def _enter_blocked(memory: NavigationMemory, s: Situation) -> None:
    if memory.mode in (Mode.GOTO, Mode.HOME):
        memory.goal_blocks += 1
    _leave_for(memory, Mode.BLOCKED, s.now, "reverse")


def _mark_impassable(memory: NavigationMemory, s: Situation) -> None:
    """Remember the cell just ahead as impassable for paths: the camera saw floor there (a gap
    too narrow, a low boulder), yet the rover could not get through, and planning would send
    it back the same way."""
    heading = math.radians(s.telemetry.yaw)
    ahead = s.config.impassable_ahead
    x, y = int(s.telemetry.x + ahead * math.cos(heading)), int(s.telemetry.y + ahead * math.sin(heading))
    size = memory.impassable.shape[0]
    if (x, y) != _rover_cell(s) and 0 <= x < size and 0 <= y < size:
        memory.impassable[y, x] = True


def _watch_turning(memory: NavigationMemory, s: Situation, command: Command) -> None:
    """A turn in place that gains less than 10 deg in turn_stall_time is blocked (escalating the recovery)."""
    spinning = command.throttle == 0 and command.brake == 0 and abs(command.steer) >= MAX_STEER
    yaw = s.telemetry.yaw
    if not spinning or memory.turn_yaw is None or abs(angle_between(yaw, memory.turn_yaw)) >= 10.0:
        memory.turn_yaw, memory.turn_time = (yaw if spinning else None), s.now
        return
    if s.now - memory.turn_time > s.config.turn_stall_time:
        memory.recovery_level = (memory.recovery_level + 1) % len(s.config.recovery_reverse)
        if memory.mode is not Mode.BLOCKED:
            _enter_blocked(memory, s)
        else:
            memory.set_phase("reverse", s.now)
        memory.turn_yaw = None
        memory.progress_xy = None


def _forward(memory: NavigationMemory, s: Situation) -> Command:
    """Crawl: steer at the leftmost region; stop when the way closes; seek a frontier when nothing new shows."""
    if s.open_ahead:
        memory.closed_since = None
    elif memory.closed_since is None:
        memory.closed_since = s.now
    if memory.closed_since is not None and (s.now - memory.closed_since >= s.config.stop_delay
                                            or s.clearance < s.config.stop_distance):
        memory.closed_since = None
        if s.now >= memory.next_frontier_search:  # a dead end: the map may know a better way on than turning
            command = _seek_frontier(memory, s)
            if command is not None:
                return command
        memory.enter(Mode.STOP, s.now, "braking")
        return _stop(memory, s)
    if _time_to_go_home(memory, s) and _plan_home(memory, s):
        return _travel(memory, s)
    if _stagnating(memory, s) and s.now >= memory.next_frontier_search:
        command = _seek_frontier(memory, s)
        if command is not None:
            return command
    steer = get_steer_angle(s.regions)
    return drive(s.config, s.telemetry.speed, steer, target_speed(s.config, s.clearance, steer))


def _time_to_go_home(memory: NavigationMemory, s: Situation) -> bool:
    """Every sample aboard and just time enough left to be home by return_by, or past give_up_by.

    The way home is the planned path's length times return_detour at return_speed, re-planned every
    replan_interval (so counted one interval early): a fixed detour on the straight distance
    overestimates a straight way home and underestimates a winding one."""
    cfg = s.config
    if s.now >= cfg.give_up_by:
        return True
    if s.samples_left > 0 or s.now < memory.home_check_at:
        return False
    memory.home_check_at = s.now + cfg.replan_interval
    cells = _path_home(memory, s, (int(s.start[0]), int(s.start[1])))
    if cells is None:
        return True  # no way home on the map as it is: leave now, _plan_home forgets remembered blocks
    centres = planning.cell_centres(cells)
    way = float(np.hypot(*np.diff(centres, axis=0).T).sum()) + math.dist(s.position, centres[0]) + math.dist(
        centres[-1], s.start)
    return s.now + cfg.replan_interval + cfg.return_detour * way / cfg.return_speed >= cfg.return_by


def _stagnating(memory: NavigationMemory, s: Situation) -> bool:
    """No new ground for a while, or driving over ground crossed long ago for a while."""
    cfg = s.config
    if s.now - memory.last_gain_time > cfg.stagnation_time:
        return True
    return memory.old_ground_since is not None and s.now - memory.old_ground_since > cfg.stagnation_time


def _stop(memory: NavigationMemory, s: Situation) -> Command:
    """Brake to a standstill, then turn in place until a way wide enough opens ahead."""
    cfg = s.config
    if memory.phase == "braking":
        if abs(s.telemetry.speed) > cfg.stop_speed:
            return Command(brake=cfg.brake)
        memory.set_phase("turning", s.now)
    wide_open, _ = open_regions(
        s.ring_counts, cfg.near_range, math.radians(cfg.go_beam_width), ring_depth=cfg.ring_depth,
        bin_width=math.radians(cfg.bin_width), fill=cfg.bin_fill, density=cfg.pixel_density)
    if wide_open:
        memory.enter(Mode.FORWARD, s.now)
        memory.progress_xy = None
        return _forward(memory, s)
    if s.now - memory.phase_since > cfg.stop_turn_timeout:
        memory.recovery_level = (memory.recovery_level + 1) % len(cfg.recovery_reverse)
        memory.resume = Mode.FORWARD
        memory.enter(Mode.BLOCKED, s.now, "reverse")
        return _blocked(memory, s)
    return turn_in_place(_stop_turn_side(memory, s))


def _stop_turn_side(memory: NavigationMemory, s: Situation) -> float:
    """Turn toward the leftmost region when one shows (a branch), else the configured side; keep the side."""
    if memory.phase_since == s.now or memory.turn_side == 0.0:
        memory.turn_side = math.copysign(1.0, get_steer_angle(s.regions)) if s.regions else \
            math.copysign(1.0, s.config.stop_turn_steer)
    return memory.turn_side


def _blocked(memory: NavigationMemory, s: Situation) -> Command:
    """Escalating recovery: back up (straight, then curving; ahead instead when backing up does not
    move the rover), settle, turn in place (side and length by level), then resume."""
    cfg = s.config
    level = memory.recovery_level
    elapsed = s.now - memory.phase_since
    if memory.phase == "reverse":
        if memory.reverse_from is None or memory.reverse_from[2] != memory.phase_since:
            memory.reverse_from = (*s.position, memory.phase_since)
        backed = math.hypot(s.position[0] - memory.reverse_from[0], s.position[1] - memory.reverse_from[1])
        if elapsed >= cfg.reverse_check_time and backed < cfg.reverse_min_progress:
            memory.set_phase("ahead", s.now)  # a corner caught behind: only forward frees it
            elapsed = 0.0
        elif elapsed < cfg.recovery_reverse[level]:  # the later levels back out on a curve (wedged straight)
            return Command(throttle=-cfg.reverse_throttle, steer=cfg.recovery_reverse_steer[level])
        else:
            memory.set_phase("settle", s.now)
            elapsed = 0.0
    if memory.phase == "ahead":
        if elapsed < cfg.recovery_reverse[level]:
            return Command(throttle=cfg.reverse_throttle, steer=cfg.recovery_reverse_steer[level])
        memory.set_phase("settle", s.now)
        elapsed = 0.0
    if memory.phase == "settle":
        if abs(s.telemetry.speed) > cfg.stop_speed and elapsed < 2.0:
            return Command(brake=cfg.brake)
        memory.set_phase("turn", s.now)
        elapsed = 0.0
    if elapsed < cfg.recovery_turn[level]:
        return turn_in_place(cfg.recovery_steer[level])
    memory.recovery_end = s.now
    return _resume(memory, s)


def _approach(memory: NavigationMemory, s: Situation) -> Command:
    """Drive to the rock slowly, bringing the arm's reach onto it; give up after a timeout."""
    cfg = s.config
    sighting = _rock_in_view(memory, s)
    if sighting is not None and math.hypot(sighting[0] - memory.rock[0], sighting[1] - memory.rock[1]) < 3.0:
        memory.rock = ((memory.rock[0] + sighting[0]) / 2.0, (memory.rock[1] + sighting[1]) / 2.0)
        memory.rock_seen, memory.rock_sighted = s.now, True
    lost = s.now - memory.rock_seen > cfg.rock_lost_time
    if lost or s.now - memory.mode_since > cfg.approach_timeout:
        if not memory.rock_sighted:  # a trip's end with nothing in view: a mis-ranged sighting, no rock
            memory.rocks_absent.append(memory.rock)
        memory.rock_ignored.append((*memory.rock, s.now + cfg.rock_ignore_time))
        memory.rock = None
        return _resume(memory, s)
    error = heading_error(s.position, s.telemetry.yaw, memory.rock)
    distance = math.hypot(memory.rock[0] - s.telemetry.x, memory.rock[1] - s.telemetry.y)
    if memory.phase == "turning" or (abs(error) > cfg.approach_turn_angle and distance < 4.0):
        if abs(s.telemetry.speed) > cfg.stop_speed:
            return Command(brake=cfg.brake)
        if abs(error) > 5.0:
            if memory.phase != "turning":
                memory.set_phase("turning", s.now)
            return turn_in_place(error)
        memory.set_phase("", s.now)
    speed = clamp(cfg.approach_gain * (distance - ARM_REACH), cfg.creep_speed / 2, cfg.approach_speed)
    return drive(cfg, s.telemetry.speed, error, speed)


def _pickup(memory: NavigationMemory, s: Situation) -> Command:
    """Stop at the sample, send pickup only when near and stopped, wait the 10 s out, back out, resume."""
    t, cfg = s.telemetry, s.config
    if t.picking_up:
        if memory.phase != "lifting":
            memory.set_phase("lifting", s.now)
        return Command(brake=cfg.brake)
    if memory.phase == "lifting":
        yaw = math.radians(t.yaw)
        memory.collected.append((t.x + ARM_REACH * math.cos(yaw), t.y + ARM_REACH * math.sin(yaw)))
        memory.rock = None
        memory.set_phase("backing", s.now)
    if memory.phase == "backing":  # samples lie by walls: retrace the approach before turning anywhere
        if s.now - memory.phase_since < cfg.pickup_backout:
            return Command(throttle=-cfg.reverse_throttle)
        if abs(t.speed) > cfg.stop_speed and s.now - memory.phase_since < cfg.pickup_backout + 2.0:
            return Command(brake=cfg.brake)
        return _resume(memory, s)
    if not t.near_sample:
        if memory.rock is not None:
            memory.enter(Mode.APPROACH, s.now)
            return _approach(memory, s)
        return _resume(memory, s)
    if t.speed != 0:
        return Command(brake=cfg.brake)
    if s.now - memory.pickup_sent >= cfg.pickup_retry:
        memory.pickup_sent = s.now
        return Command(pickup=True)
    return Command(brake=cfg.brake)


def _travel(memory: NavigationMemory, s: Situation) -> Command:
    """Follow the planned path (goto a frontier, or home); re-plan as the map grows."""
    cfg = s.config
    goal_centre = _centre(memory.goal)
    arrive = cfg.home_radius if memory.mode is Mode.HOME else cfg.arrive_radius
    if math.hypot(goal_centre[0] - s.telemetry.x, goal_centre[1] - s.telemetry.y) <= arrive:
        return _arrive(memory, s)
    if s.now - memory.planned_at >= cfg.replan_interval:
        if not _replan(memory, s):
            return _give_up_goal(memory, s)
    if memory.mode is Mode.GOTO and (s.now - memory.goal_since > cfg.goal_timeout
                                     or memory.goal_blocks >= cfg.goal_blocked_limit):
        return _give_up_goal(memory, s)
    if memory.mode is Mode.GOTO and _time_to_go_home(memory, s) and _plan_home(memory, s):
        return _travel(memory, s)
    point, memory.path_index = planning.pursuit_point(memory.path, s.position, cfg.lookahead, memory.path_index)
    error = heading_error(s.position, s.telemetry.yaw, point)
    if memory.phase == "turning" or abs(error) > cfg.path_turn_angle:
        if abs(error) > cfg.path_turn_done:
            if abs(s.telemetry.speed) > cfg.stop_speed:
                return Command(brake=cfg.brake)
            if memory.phase != "turning":
                memory.set_phase("turning", s.now)
            return turn_in_place(error)
        memory.set_phase("", s.now)
    steer = clamp(error, -MAX_STEER, MAX_STEER)
    run = planning.straight_run(memory.path, s.position, memory.path_index, cfg.lookahead, cfg.path_bend)
    if memory.mode is Mode.HOME:
        run = min(run, math.hypot(goal_centre[0] - s.telemetry.x, goal_centre[1] - s.telemetry.y))
    # The path is planned clear of walls, so its straight run sets the pace; the camera can still
    # slow the rover for what the map lacks, but not below a walking pace in a badly lit canyon.
    clearance = min(run + cfg.stop_distance, max(s.clearance, cfg.camera_trust))
    speed = target_speed(cfg, clearance, steer)
    if _near_bridge(memory, s):
        speed = cfg.creep_speed  # into ground the camera reads as wall: slowly, it may be one
    return drive(cfg, s.telemetry.speed, steer, speed)


def _near_bridge(memory: NavigationMemory, s: Situation) -> bool:
    """Within bridge_slow_radius of a bridge cell on the current path."""
    points = memory.bridge_points
    if points is None or not len(points):
        return False
    gaps = np.hypot(points[:, 0] - s.telemetry.x, points[:, 1] - s.telemetry.y)
    return bool(gaps.min() <= s.config.bridge_slow_radius)


def _arrive(memory: NavigationMemory, s: Situation) -> Command:
    if memory.mode is Mode.HOME:
        memory.enter(Mode.DONE, s.now)
        return _done(memory, s)
    if memory.sought_rock is not None:  # next to a located rock: approach it as if just seen
        memory.finished_goals.append(_centre(memory.goal))
        memory.rock, memory.rock_seen, memory.rock_sighted = memory.sought_rock, s.now, False
        memory.resume = Mode.FORWARD
        memory.enter(Mode.APPROACH, s.now)
        return _approach(memory, s)
    return _finish_goal(memory, s)


def _give_up_goal(memory: NavigationMemory, s: Situation) -> Command:
    if memory.mode is Mode.HOME:
        memory.planned_at = s.now  # keep trying home; crawl meanwhile would lose it
        return _forward_step(s)
    return _finish_goal(memory, s)


def _finish_goal(memory: NavigationMemory, s: Situation) -> Command:
    """A goto goal reached or given up: never again a goal, and crawling starts afresh from here."""
    memory.finished_goals.append(_centre(memory.goal))
    memory.enter(Mode.FORWARD, s.now)
    memory.last_gain_time = s.now
    memory.old_ground_since = None
    return _forward(memory, s)


def _forward_step(s: Situation) -> Command:
    """One frame of plain crawling, without any mode change."""
    if not s.open_ahead:
        return turn_in_place(s.config.stop_turn_steer) if abs(s.telemetry.speed) <= s.config.stop_speed \
            else Command(brake=s.config.brake)
    steer = get_steer_angle(s.regions)
    return drive(s.config, s.telemetry.speed, steer, target_speed(s.config, s.clearance, steer))


def _done(memory: NavigationMemory, s: Situation) -> Command:
    """Home with every sample: hold still."""
    return Command(brake=s.config.brake)


# ---------------------------------------------------------------- planning glue

def _planning_grids(memory: NavigationMemory, s: Situation,
                    bridged: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(navigable, known, cost) on the own map; where the rover has driven counts as passable,
    where it was stopped dead does not. ``bridged``: the "wall" next to passable ground may be
    crossed at bridge_cost a cell (:func:`planning.bridge_cells`)."""
    cfg = s.config
    navigable, known = own_map(s.worldmap, cfg.passable_share, cfg.min_evidence)
    navigable &= ~memory.impassable
    passable = (navigable | memory.visited) & ~memory.impassable
    cost = planning.traversal_cost(planning.clearance_map(passable), cfg.wall_margin, cfg.wall_weight)
    if bridged:
        cost[planning.bridge_cells(passable, memory.impassable, cfg.bridge_reach)] = cfg.bridge_cost
    return navigable, known | memory.visited, cost


def _rover_cell(s: Situation) -> tuple[int, int]:
    return int(s.telemetry.x), int(s.telemetry.y)


def _centre(cell: tuple[int, int]) -> tuple[float, float]:
    """[m] World (x, y) of a map cell's centre."""
    return cell[0] + 0.5, cell[1] + 0.5


def _exploration_goals(memory: NavigationMemory, s: Situation, navigable: np.ndarray, known: np.ndarray,
                       weak: np.ndarray, cost: np.ndarray, min_cells: int) -> np.ndarray:
    """Reachable-looking ground still to explore: classic frontier cells (passable next to unknown)
    and passable ground the rover has not yet been within explore_radius (search_radius in
    the fine search) of.

    The second kind matters because walls hide what lies around a bend, and their projection
    paints that hidden ground as (weak) obstacle, so a canyon's continuation rarely shows up
    as unknown on the map. For the same reason obstacle seen only from afar (``weak``,
    :func:`_weak_obstacle`) counts as unknown for the frontier: the mouth of a side canyon the
    rover drove past touches it, a wall's foot touches wall seen up close.
    """
    cfg = s.config
    radius = cfg.search_radius if memory.fine_search else cfg.explore_radius
    unexplored = navigable & (planning.distance_to(memory.visited) > radius)
    goals = planning.frontier_mask(navigable, known & ~weak, 1) | unexplored
    goals = planning.drop_small_clusters(goals, min_cells) & np.isfinite(cost)
    return goals & ~planning.disk_mask(goals.shape, memory.finished_goals, cfg.explored_radius)


def _weak_obstacle(memory: NavigationMemory, s: Situation, navigable: np.ndarray) -> np.ndarray:
    """Cells not passable, not driven over, whose evidence is below weak_obstacle_evidence: unseen
    ground, or obstacle seen only from afar (maybe a wall's projection over hidden floor)."""
    return ~navigable & ~memory.visited & (s.worldmap.drive_certainty() < s.config.weak_obstacle_evidence)


def _path_to_near_mouth(s: Situation, navigable: np.ndarray, weak: np.ndarray, goals: np.ndarray,
                        cost: np.ndarray, arrival: np.ndarray | None) -> list[tuple[int, int]] | None:
    """Path to the nearest of ``goals`` within mouth_radius of the rover that touches unseen or
    far-seen ground (``weak``, :func:`_weak_obstacle`), if it is at most twice mouth_radius long
    (nearest counting the ``arrival`` cost, :func:`_frontier_arrival`).

    Goals are many and the nearest by path is often just the next stretch of a canyon, so a side
    canyon's mouth passed on the way stays a leftover that grows ever farther; looked into while
    the rover is near, it costs a short detour."""
    radius = s.config.mouth_radius
    mouths = goals & planning.frontier_mask(navigable, ~weak, 1)
    mouths &= planning.disk_mask(goals.shape, [s.position], radius)
    cells = planning.shortest_path(cost, _rover_cell(s), mouths, arrival=arrival) if mouths.any() else None
    return cells if cells is not None and len(cells) <= 2.0 * radius else None


def _frontier_arrival(s: Situation, navigable: np.ndarray, known: np.ndarray,
                      weak: np.ndarray) -> np.ndarray | None:
    """Arrival cost [m] of each exploration goal (:func:`planning.shortest_path`): frontier_gain_weight
    times the known share of the ground around it (walls seen up close left out), so of two frontiers
    the one opening onto more unexplored ground wins unless it is that much farther (None: nearest first)."""
    cfg = s.config
    if cfg.frontier_gain_weight <= 0:
        return None
    seen = known & ~weak
    return cfg.frontier_gain_weight * planning.known_share(seen, cfg.frontier_gain_radius, walls=seen & ~navigable)


def _seek_frontier(memory: NavigationMemory, s: Situation) -> Command | None:
    """Plan to a located rock no pickup took, else to the reachable frontier cheapest by path and
    arrival cost (:func:`_frontier_arrival`); with none left, search closer (samples missing, or
    time left before return_by), then revisit old ground while samples are missing, or plan home
    when none are."""
    cfg = s.config
    navigable, known, cost = _planning_grids(memory, s)
    if s.samples_left > 0 and _plan_rock(memory, s, cost):
        return _travel(memory, s)
    weak = _weak_obstacle(memory, s, navigable)
    frontier = _exploration_goals(memory, s, navigable, known, weak, cost, cfg.frontier_min_cells)
    arrival = _frontier_arrival(s, navigable, known, weak) if frontier.any() else None
    cells = _path_to_near_mouth(s, navigable, weak, frontier, cost, arrival) if frontier.any() else None
    if cells is None and frontier.any():
        cells = planning.shortest_path(cost, _rover_cell(s), frontier, arrival=arrival)
    log.debug("t=%.1f frontier search at (%.1f, %.1f): %d frontier cells, %s", s.now, *s.position,
              np.count_nonzero(frontier), f"goal {cells[-1]}, {len(cells)} cells away" if cells else "none reachable")
    if cells is not None:
        _set_path(memory, s, Mode.GOTO, cells)
        return _travel(memory, s)
    if s.samples_left > 0 and frontier.any() and _plan_bridge(memory, s, frontier):
        return _travel(memory, s)
    if not memory.fine_search:
        # Samples hide in pockets the sweep only glanced into; with every sample aboard, the time
        # left before return_by maps the wall feet from closer: either way, look closer.
        memory.fine_search = True
        return _seek_frontier(memory, s)
    if s.samples_left > 0 and _plan_revisit(memory, s, navigable, cost):
        return _travel(memory, s)
    if s.samples_left == 0 and _plan_home(memory, s):
        return _travel(memory, s)
    memory.next_frontier_search = s.now + cfg.frontier_retry
    memory.last_gain_time = s.now
    memory.old_ground_since = None
    return None


def _plan_rock(memory: NavigationMemory, s: Situation, cost: np.ndarray) -> bool:
    """Drive next to the nearest located rock that no pickup took, up to rock_seek_trips times per
    rock, each trip from a side the earlier ones did not end on.

    An approach given up (lost from view behind a bend, timed out, blocked on the way in) or a
    sample glimpsed while busy is left on the map; crawling rarely brings it into view again,
    and a sample by a boulder may be reachable from one side only. A located rock within
    rock_done_radius of a pickup is a mis-ranged sighting of that sample, not worth a trip, and so
    is one a trip reached without seeing a rock.
    """
    cfg = s.config
    radius = cfg.rock_seek_radius
    passed_over = [(x, y) for x, y, until in memory.rock_ignored if until > s.now] + memory.rocks_absent
    candidates = []  # (distance [m], rock, goals of its earlier trips)
    for rock in s.worldmap.rock_positions():  # the located set replay scores: a ghost gets no trip
        trip_goals = [goal for sought, goal in memory.rock_trips if math.dist(sought, rock) < radius]
        if (len(trip_goals) < cfg.rock_seek_trips
                and all(math.dist(rock, spot) >= cfg.rock_done_radius for spot in memory.collected)
                and all(math.dist(rock, spot) >= radius for spot in passed_over)):
            candidates.append((math.dist(rock, s.position), rock, [goal for goal in trip_goals if goal is not None]))
    for _, rock, earlier in sorted(candidates, key=lambda candidate: candidate[0]):
        goals = planning.disk_mask(cost.shape, [rock], radius) & np.isfinite(cost)
        goals &= ~planning.disk_mask(cost.shape, earlier, radius)
        cells = planning.shortest_path(cost, _rover_cell(s), goals) if goals.any() else None
        memory.rock_trips.append((rock, None if cells is None else _centre(cells[-1])))
        if cells is not None:
            _set_path(memory, s, Mode.GOTO, cells)
            memory.sought_rock = rock
            return True
    return False


def _plan_bridge(memory: NavigationMemory, s: Situation, goals: np.ndarray) -> bool:
    """A sample is missing and the map holds ground to explore (``goals``) that no path reaches:
    plan across a thin band the map reads as wall (a floor neck too narrow for the 1 m map,
    :func:`planning.bridge_cells`) to the nearest of it. The rover creeps through the band; where it
    is a true wall the block bars the cell and the goal is given up after goal_blocked_limit blocks."""
    _, _, cost = _planning_grids(memory, s, bridged=True)
    cells = planning.shortest_path(cost, _rover_cell(s), goals)
    log.debug("t=%.1f bridge search at (%.1f, %.1f): %s", s.now, *s.position,
              f"goal {cells[-1]}, {len(cells)} cells away" if cells else "none")
    if cells is None:
        return False
    _set_path(memory, s, Mode.GOTO, cells)
    memory.bridge_points = _bridge_points(cells, cost, s.config)
    return True


def _bridge_points(cells: list[tuple[int, int]], cost: np.ndarray, cfg: DecisionConfig) -> np.ndarray:
    """(N, 2) [m] centres of the path's cells that cross a bridge (entered at bridge_cost)."""
    centres = planning.cell_centres(cells)
    index = np.asarray(cells, np.int64).reshape(-1, 2)
    return centres[cost[index[:, 1], index[:, 0]] >= cfg.bridge_cost]


def _plan_revisit(memory: NavigationMemory, s: Situation, navigable: np.ndarray, cost: np.ndarray) -> bool:
    """Everything is explored and a sample is still missing: drive to the ground driven over least
    recently, at least revisit_distance away. The camera sees little to the side, so a sample
    passed close by on the first sweep shows up when the rover comes at it from elsewhere."""
    cfg = s.config
    far = ~planning.disk_mask(cost.shape, [s.position], cfg.revisit_distance)
    done = planning.disk_mask(cost.shape, memory.finished_goals, cfg.explored_radius)
    candidates = navigable & memory.visited & far & ~done & np.isfinite(cost)
    if not candidates.any():
        return False
    ages = np.where(candidates, memory.last_visit, np.inf)
    y, x = np.unravel_index(int(np.argmin(ages)), ages.shape)
    goals = np.zeros_like(candidates)
    goals[y, x] = True
    cells = planning.shortest_path(cost, _rover_cell(s), goals, target=(int(x), int(y)))
    if cells is None:
        memory.finished_goals.append(_centre((int(x), int(y))))
        return False
    _set_path(memory, s, Mode.GOTO, cells)
    memory.revisiting = True
    return True


def _plan_home(memory: NavigationMemory, s: Situation) -> bool:
    """Plan the way home; if remembered blocks cut it off, forget them (home matters more)."""
    home = (int(s.start[0]), int(s.start[1]))
    cells = _path_home(memory, s, home)
    if cells is None and memory.impassable.any():
        memory.impassable[...] = False
        cells = _path_home(memory, s, home)
    if cells is None:
        return False
    _set_path(memory, s, Mode.HOME, cells)
    memory.goal = home
    return True


def _path_home(memory: NavigationMemory, s: Situation, home: tuple[int, int]) -> list[tuple[int, int]] | None:
    _, _, cost = _planning_grids(memory, s)
    goals = planning.disk_mask(cost.shape, [s.start], 1.0) & np.isfinite(cost)
    return planning.shortest_path(cost, _rover_cell(s), goals, target=home)


def _set_path(memory: NavigationMemory, s: Situation, mode: Mode, cells: list[tuple[int, int]]) -> None:
    memory.enter(mode, s.now)
    memory.path = planning.cell_centres(cells)
    memory.path_index = 0
    memory.goal = cells[-1]
    memory.goal_since = s.now
    memory.goal_blocks = 0
    memory.revisiting = False
    memory.bridge_points = None
    memory.sought_rock = None
    memory.planned_at = s.now
    memory.progress_xy = None


def _replan(memory: NavigationMemory, s: Situation) -> bool:
    """Re-plan to the same goal on the grown map; False when it became unreachable or (goto) explored."""
    navigable, known, cost = _planning_grids(memory, s, bridged=memory.bridge_points is not None)
    goal = memory.goal
    if memory.mode is Mode.GOTO and not memory.revisiting and memory.sought_rock is None:
        frontier = _exploration_goals(memory, s, navigable, known, _weak_obstacle(memory, s, navigable), cost, 1)
        near = planning.disk_mask(frontier.shape, [_centre(goal)], 1.5)
        if not (frontier & near).any():
            return False
    goals = np.zeros_like(navigable)
    goals[goal[1], goal[0]] = True
    cells = planning.shortest_path(cost, _rover_cell(s), goals, target=goal)
    if cells is None:
        return memory.mode is Mode.HOME and _plan_home(memory, s)
    memory.path = planning.cell_centres(cells)
    memory.path_index = 0
    memory.planned_at = s.now
    if memory.bridge_points is not None:
        memory.bridge_points = _bridge_points(cells, cost, s.config)
    return True


MODES: dict[Mode, Callable[[NavigationMemory, Situation], Command]] = {
    Mode.FORWARD: _forward,
    Mode.STOP: _stop,
    Mode.BLOCKED: _blocked,
    Mode.APPROACH: _approach,
    Mode.PICKUP: _pickup,
    Mode.GOTO: _travel,
    Mode.HOME: _travel,
    Mode.DONE: _done,
}
