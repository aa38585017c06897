"""Typed configuration: frozen dataclasses with shipped defaults, overlaid from a TOML file.

Every section is a dataclass whose field defaults are the shipped configuration; a user's
TOML file overrides any subset. Unknown keys, wrong types and impossible values raise
:class:`ConfigError` naming the key (and the file), so a typo never silently falls back.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """A configuration problem; the message names the key and, when known, the file."""


def _check_range(key: str, low: tuple, high: tuple) -> None:
    if any(lo > hi for lo, hi in zip(low, high)):
        raise ConfigError(f"{key}_low {list(low)} exceeds {key}_high {list(high)} in some channel")
    if any(not 0 <= v <= 255 for v in (*low, *high)):
        raise ConfigError(f"{key}_low/{key}_high: channel values must be within 0..255")


# Upper bounds on what a configuration may make the server hold in memory.
MAX_MESSAGE_BYTES = 32 << 20  # [bytes] a telemetry message is about 30 kB
MAX_CONNECTIONS = 10_000
MAX_WORLD_SIZE = 2_000  # [cells] 1 m each; the Unity world is 200 m across (a 2000 x 2000 map is ~100 MB)
MAX_SEQUENCE_LENGTH = 1_000  # entries of any list-valued key


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother, _REPR.maxlong = 3, 60, 60, 40


def _short(value, quoted: bool = True) -> str:
    """A value for an error message: bounded in length and depth whatever the file holds."""
    text = _REPR.repr(value)
    return text if quoted or not isinstance(value, str) else text[1:-1]


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 4567
    status_interval: float = 1.0  # [s] wall time between status lines
    warning_interval: float = 5.0  # [s] rate limit of bad-telemetry warnings
    max_message_bytes: int = 8_000_000  # [bytes] largest websocket message accepted; larger closes the line
    max_connections: int = 1000  # open connections; at the cap the least active one is closed (telemetry last)
    handshake_timeout: float = 10.0  # [s] a connection sends a complete request within this, or is closed
    send_queue_limit: int = 32  # [packets] unread replies queued for one client before it is disconnected

    def __post_init__(self):
        _require(0 <= self.port < 65536, f"server.port: {self.port} is not a TCP port (0 = any free port)")
        _require(100_000 <= self.max_message_bytes <= MAX_MESSAGE_BYTES,
                 f"server.max_message_bytes must be within 100000..{MAX_MESSAGE_BYTES}, got {self.max_message_bytes}")
        _require(self.status_interval > 0, "server.status_interval must be positive")
        _require(self.warning_interval >= 0, "server.warning_interval must not be negative")
        _require(8 <= self.max_connections <= MAX_CONNECTIONS,
                 f"server.max_connections must be within 8..{MAX_CONNECTIONS}, got {self.max_connections}")
        _require(0.5 <= self.handshake_timeout <= 3600, "server.handshake_timeout must be within [0.5, 3600] s")
        _require(4 <= self.send_queue_limit <= 10_000, "server.send_queue_limit must be within 4..10000")


@dataclass(frozen=True)
class PerceptionConfig:
    # Colour thresholds, inclusive, in RGB channel order. Terrain: the sandy floor is bright in
    # every channel; rock: yellow (strong red and green, little blue). Obstacle = in view, neither.
    terrain_low: tuple[int, int, int] = (160, 160, 160)
    terrain_high: tuple[int, int, int] = (255, 255, 255)
    # Floor in shade: a pixel at least shade_low in every channel (and within terrain_high) is
    # terrain too where a terrain pixel lies within shade_reach px of it (a square of side 2·reach
    # + 1; 0 = off). The sand darkens towards the walls' feet: in the floor cells of map_bw next
    # to a wall, seen from within 4 m, only 43-88% of the pixels pass 160 on the six real
    # recordings; a dim pixel next to bright floor is that floor, a dim pixel on its own is wall
    # (README, "Perception on real recordings").
    shade_low: tuple[int, int, int] = (140, 140, 140)
    shade_reach: int = 4  # [px]
    rock_low: tuple[int, int, int] = (118, 100, 0)  # `rover calibrate --rock example_rock2.jpg`
    rock_high: tuple[int, int, int] = (255, 255, 81)
    # Perspective calibration: image points of a 1 m grid square and the map scale.
    source_points: tuple[tuple[float, float], ...] = ((14, 140), (301, 140), (200, 96), (118, 96))
    grid_square_px: float = 10.0  # [px] size of 1 m in the warped image
    bottom_offset_px: float = 6.0  # [px] warped image rows between image bottom and grid square
    grid_near_edge: float = 0.83  # [m] calibration square's near edge ahead of the rover origin
    # Camera model (sim-facts §1): pinhole, principal point at the image centre.
    focal_px: float = 114.25  # [px] 160 / 2 / tan(35 deg)
    camera_forward: float = 0.4287  # [m] camera ahead of the rover origin
    camera_mount_height: float = 0.2391  # [m] camera above the rover origin
    origin_below_ground: float = 0.0247  # [m] rover origin under the floor
    # Ground warp: "model" = the camera model at the frame's pitch and roll; "calibrated" = the
    # source_points transform with the model's tilt correction (identical to it at zero tilt).
    # On the Udacity test_dataset "model" wins: 23.5% mapped at 98.5% fidelity against 9.2% at 100%
    # (the calibrated transform puts the horizon 1 px low, which ruins the far field).
    geometry: str = "model"
    pose_aware: bool = True  # correct the warp for the frame's pitch and roll
    tilt_quantum: float = 0.05  # [deg] pitch/roll step of the cached homographies; 0 = exact, no cache
    max_tilt: float = 3.0  # [deg] frames tilted more than this are not mapped
    map_range: float = 16.0  # [m] ground farther from the rover origin is not mapped
    map_stride: int = 2  # [px] map every n-th top-down row and column (2: a 0.2 m lattice, as good as 1, 4x cheaper)
    rock_min_pixels: int = 3  # [px] smallest yellow blob counted as a rock
    rock_range: float = 10.0  # [m] rocks farther than this are ignored
    rock_size: float = 0.17  # [m] a sample's width (sim-facts §3: 0.14-0.20), to range one lying off the floor
    rock_ground_rows: int = 10  # [px] image rows under a rock blob looked at for the floor it lies on
    rock_ground_share: float = 0.25  # share of those pixels that must be terrain for the blob's base to range it
    rock_width_min_px: int = 4  # [px] narrowest blob ranged by its width (where its base cannot be); narrower: dropped

    def __post_init__(self):
        _check_range("perception.terrain", self.terrain_low, self.terrain_high)
        _check_range("perception.rock", self.rock_low, self.rock_high)
        _require(all(0 <= s <= t for s, t in zip(self.shade_low, self.terrain_low)),
                 f"perception.shade_low {list(self.shade_low)}: each channel must be within 0..perception.terrain_low "
                 f"{list(self.terrain_low)}")
        _require(0 <= self.shade_reach <= 32, f"perception.shade_reach must be within 0..32 px, got {self.shade_reach}")
        _require(len(self.source_points) == 4, "perception.source_points needs exactly 4 points")
        _require(all(len(p) == 2 for p in self.source_points), "perception.source_points: each point is [u, v]")
        _require(self.grid_square_px > 0, "perception.grid_square_px must be positive")
        _require(self.focal_px > 0, "perception.focal_px must be positive")
        _require(self.camera_mount_height > self.origin_below_ground,
                 "perception.camera_mount_height must exceed perception.origin_below_ground")
        _require(self.geometry in ("calibrated", "model"),
                 f"perception.geometry: {self.geometry!r} is not 'calibrated' or 'model'")
        _require(self.tilt_quantum >= 0, "perception.tilt_quantum must not be negative")
        _require(self.max_tilt >= 0, "perception.max_tilt must not be negative")
        _require(self.map_range > 0, "perception.map_range must be positive")
        _require(self.map_stride >= 1, "perception.map_stride must be at least 1")
        _require(self.rock_min_pixels >= 1, "perception.rock_min_pixels must be at least 1")
        _require(self.rock_range > 0, "perception.rock_range must be positive")
        _require(self.rock_size > 0, "perception.rock_size must be positive")
        _require(self.rock_ground_rows >= 1, "perception.rock_ground_rows must be at least 1")
        _require(0 <= self.rock_ground_share <= 1, "perception.rock_ground_share must be within [0, 1]")
        _require(self.rock_width_min_px >= 1, "perception.rock_width_min_px must be at least 1")


@dataclass(frozen=True)
class MappingConfig:
    world_size: int = 200  # [m] the world map is world_size x world_size cells of 1 m
    # [m] sightings this close to a rock's mean are that rock. At 1.5 the udacity test_dataset's three
    # sightings ranged 2.1-2.4 m off joined its rock and drew it 1.2 m off its spawn point.
    rock_merge_radius: float = 1.0
    # A rock counts as located (for replay's metrics, the map and the decision's trips alike) once
    # seen this often, from viewpoints this far apart, its sightings this close (RMS) to their mean.
    rock_min_sightings: int = 3
    rock_min_baseline: float = 1.0  # [m]
    rock_max_spread: float = 1.0  # [m]
    rock_exclusion_radius: float = 5.0  # [m] of located rocks this close only the most seen counts (spawns >= 7 m apart)
    # Weight of a frame's obstacle vote against its navigable vote: each frame adds a cell's floor
    # share to its navigable evidence and obstacle_weight x the rest to its obstacle evidence, so
    # (votes alike) a cell is navigable when its floor share is >= obstacle_weight / (1 +
    # obstacle_weight): 0.52 at 1.1, a little more than half of what was seen of it. map_bw marks a cell navigable only
    # when the whole of it is floor, so its edge cells, partly floor, must not win on a minority.
    # Chosen on all six real recordings together (README, "Perception on real recordings"): 0.3
    # mapped more edge cells, at 92.3-97.4% fidelity.
    obstacle_weight: float = 1.1
    # [m] e-folding distance of a frame's vote with the cell's distance from the rover (0: equal
    # votes). A pitch error of 1 deg moves ground seen r m away by about r^2 / 12 m (camera 0.21 m
    # up), so near ground is placed sharply and far ground is smeared across the walls' feet.
    vote_range: float = 1.5
    # A cell is floor in map_bw only when the whole of it is. With wall_part_share > 0 each cell's
    # four 0.5 m quarters also gather votes (their floor share, faded as vote_range), and a cell is
    # not navigable while any quarter's floor share is below wall_part_share: a quarter that is
    # wall vetoes the cell however much of the rest is floor (0: off). With the shaded floor
    # (perception.shade_low) the seen floor reaches the walls' feet, and 0.3 keeps fidelity >= 97.3%
    # and every mapped target on all six real recordings; 0.27-0.33 with obstacle_weight 0.9-1.3
    # all do, with Chesterfun at exactly its target at 0.33 (README, "Perception on real recordings").
    wall_part_share: float = 0.3
    # The quarters gather the votes of every wall_part_every-th mapped frame only (counted per map):
    # frames follow each other within centimetres (25 a second), and a quarter's floor share is a
    # ratio of votes, so thinning them changes it little (2: the same targets met, lowest fidelity
    # 97.3%) and halves the map's cost of the rule per frame on average.
    wall_part_every: int = 2
    # The same two for the evidence the decision plans paths and exploration on (decision's
    # passable_share and min_evidence read it): a path may cross a cell partly floor, and the
    # missions were tuned on these.
    drive_obstacle_weight: float = 0.3
    drive_vote_range: float = 3.0  # [m]

    def __post_init__(self):
        _require(0 < self.world_size <= MAX_WORLD_SIZE,
                 f"mapping.world_size must be within 1..{MAX_WORLD_SIZE}, got {self.world_size}")
        _require(self.vote_range >= 0, "mapping.vote_range must not be negative")
        _require(0 <= self.wall_part_share < 1,
                 f"mapping.wall_part_share must be in [0, 1), got {self.wall_part_share}")
        _require(1 <= self.wall_part_every <= 1000,
                 f"mapping.wall_part_every must be within 1..1000, got {self.wall_part_every}")
        _require(self.drive_vote_range >= 0, "mapping.drive_vote_range must not be negative")
        _require(0 < self.drive_obstacle_weight <= 4,
                 f"mapping.drive_obstacle_weight must be in (0, 4], got {self.drive_obstacle_weight}")
        _require(self.rock_merge_radius >= 0, "mapping.rock_merge_radius must not be negative")
        _require(self.rock_min_sightings >= 1, "mapping.rock_min_sightings must be at least 1")
        _require(self.rock_min_baseline >= 0, "mapping.rock_min_baseline must not be negative")
        _require(self.rock_max_spread >= 0, "mapping.rock_max_spread must not be negative")
        _require(self.rock_exclusion_radius >= 0, "mapping.rock_exclusion_radius must not be negative")
        _require(0 < self.obstacle_weight <= 4,
                 f"mapping.obstacle_weight must be in (0, 4], got {self.obstacle_weight}")


@dataclass(frozen=True)
class DecisionConfig:
    # Pedals and speed.
    throttle: float = 1.0  # largest forward throttle
    throttle_gain: float = 1.0  # throttle per m/s below the target speed
    brake: float = 10.0  # brake applied to stop
    brake_gain: float = 2.0  # brake per m/s above the target speed
    max_speed: float = 4.0  # [m/s] target on open stretches
    creep_speed: float = 0.5  # [m/s] slowest driving target
    decel: float = 1.5  # [m/s^2] deceleration the speed limit from clearance plans for
    stop_distance: float = 1.5  # [m] clearance ahead at which the speed limit reaches creep speed
    turn_slowdown: float = 0.5  # share of the target speed removed at full steer
    stop_speed: float = 0.2  # [m/s] counts as stopped (turning in place needs < 0.316)
    # Beams over close-range navigable pixels (no_obstacle_ahead).
    near_range: float = 3.0  # [m] outer radius of the ring the beams look at
    ring_depth: float = 1.0  # [m] depth of that ring
    beam_width: float = 20.0  # [deg] narrowest navigable region worth steering into
    go_beam_width: float = 30.0  # [deg] region straight ahead needed to drive on after a stop
    bin_width: float = 2.0  # [deg] angular resolution of the beams
    bin_fill: float = 0.4  # share of an open bin's expected pixels that makes it navigable
    pixel_density: float = 100.0  # [px/m^2] navigable pixels per square metre of open ground
    corridor_half_width: float = 0.7  # [m] half width of the lane the clearance ahead is measured in
    # Blocked detection and recovery.
    blocked_time: float = 3.0  # [s] throttle requested with < blocked_distance progress before "blocked"
    blocked_distance: float = 0.3  # [m]
    stop_delay: float = 0.25  # [s] the way ahead stays closed this long (or clearance < stop_distance) to stop
    stop_turn_steer: float = -15.0  # [deg] turn-in-place side from stop without regions (right keeps the wall left)
    stop_turn_timeout: float = 9.0  # [s] turning in place without finding a way before "blocked"
    turn_stall_time: float = 1.5  # [s] turning in place without 10 deg of headway before "blocked"
    reverse_throttle: float = 0.6  # throttle magnitude when backing up
    recovery_reverse: tuple[float, ...] = (1.0, 1.5, 2.5, 2.0, 2.0)  # [s] back-up time per escalation level
    recovery_reverse_steer: tuple[float, ...] = (0.0, 0.0, 0.0, 15.0, -15.0)  # [deg] steer while backing up
    recovery_turn: tuple[float, ...] = (1.5, 2.0, 4.0, 1.5, 1.5)  # [s] turn-in-place time per level
    recovery_steer: tuple[float, ...] = (-15.0, 15.0, -15.0, -15.0, 15.0)  # [deg] turn direction per level
    recovery_window: float = 20.0  # [s] a new block this soon after the last recovery escalates
    reverse_check_time: float = 0.75  # [s] backing up that has moved the rover less than reverse_min_progress by
    reverse_min_progress: float = 0.05  # [m] ... then drives it ahead instead (a rear corner caught on a wall)
    # Samples.
    rock_range: float = 10.0  # [m] rocks seen farther away are ignored
    approach_speed: float = 1.2  # [m/s] fastest approach to a rock
    approach_gain: float = 0.6  # [1/s] approach speed per metre of remaining distance
    approach_turn_angle: float = 30.0  # [deg] bearing beyond which the rover turns in place toward a rock
    approach_timeout: float = 30.0  # [s] give a rock up after this long
    rock_lost_time: float = 4.0  # [s] unseen this long, the rock is dropped
    rock_ignore_time: float = 60.0  # [s] a given-up rock is ignored this long
    rock_merge_radius: float = 1.5  # [m] sightings this close are the same rock
    rock_seek_radius: float = 3.0  # [m] trips to a located rock end this close to it
    rock_done_radius: float = 5.0  # [m] a located rock this close to a pickup is that sample (spawns >= 7 m apart)
    rock_seek_trips: int = 3  # [trips] most trips to one located rock, each ending on another side of it
    pickup_retry: float = 1.0  # [s] wait before repeating an unanswered pickup
    pickup_backout: float = 2.0  # [s] backing straight out after a pickup, before resuming
    # Exploration and paths on the rover's own map.
    stagnation_time: float = 4.0  # [s] without min_new_cells new navigable cells before seeking a frontier
    min_new_cells: int = 10  # [cells]
    revisit_age: float = 15.0  # [s] ground first crossed longer ago than this is old ground
    frontier_retry: float = 10.0  # [s] crawl this long after a search that found no frontier
    frontier_min_cells: int = 3  # [cells] smallest frontier cluster worth a visit
    explored_radius: float = 3.0  # [m] frontier cells this close to a reached or failed goal are skipped
    explore_radius: float = 4.0  # [m] passable ground farther than this from the rover's track is unexplored
    search_radius: float = 2.5  # [m] the same, once the map is swept (samples missing, or time left)
    revisit_distance: float = 15.0  # [m] nearest old ground worth revisiting when samples are missing
    passable_share: float = 0.35  # share of a cell's evidence that must be navigable for paths through it
    min_evidence: float = 3.0  # [frames] near-weighted votes (mapping.drive_vote_range) below which a cell is unexplored
    # [frames] obstacle evidence below which a cell counts as unexplored for the frontier: a wall's
    # projection paints the ground around a bend as obstacle seen only from afar, so a side
    # canyon's mouth touches this weak obstacle while a wall's foot touches wall seen up close
    weak_obstacle_evidence: float = 6.0
    mouth_radius: float = 8.0  # [m] frontier next to such ground this close to the rover is visited first
    # Frontier order: a goal's path cost [m] plus frontier_gain_weight times the share of the square
    # 2 frontier_gain_radius + 1 cells wide around it that is known (weak obstacle counts as unknown),
    # so a canyon's mouth passed by is explored before the pocket next to it (0: nearest first)
    frontier_gain_weight: float = 20.0  # [m]
    frontier_gain_radius: int = 8  # [cells]
    wall_margin: float = 3.0  # [m] clearance below which a cell's path cost rises
    wall_weight: float = 6.0  # extra cost of a cell next to a wall
    lookahead: float = 2.5  # [m] pure-pursuit lookahead along a path
    path_bend: float = 25.0  # [deg] a turn this sharp ends the straight run that sets the speed on a path
    camera_trust: float = 4.0  # [m] on a path, a shorter camera clearance than this is not believed
    arrive_radius: float = 2.5  # [m] a path goal this close is reached
    replan_interval: float = 2.0  # [s] re-plan the current goal on the updated map this often
    goal_timeout: float = 60.0  # [s] a goal not reached by then is given up
    goal_blocked_limit: int = 3  # blocked this often on the way, a goal is given up
    # With samples missing and ground to explore that no path reaches (before the closer search): a path
    # may cross cells the map reads as wall within bridge_reach of passable ground (a floor neck ~1.5 m
    # wide, its floor dark by the wall feet, is wall on the 1 m map), each at bridge_cost, creeping
    # within bridge_slow_radius of them.
    bridge_reach: float = 1.5  # [m] crosses bands of "wall" up to about twice this thick
    bridge_cost: float = 30.0  # path cost of a bridge cell (above any passable cell's 1 + wall_weight)
    bridge_slow_radius: float = 3.0  # [m]
    impassable_ahead: float = 1.2  # [m] a block marks the cell this far ahead impassable for paths
    path_turn_angle: float = 50.0  # [deg] heading error at which the rover turns in place onto its path
    path_turn_done: float = 15.0  # [deg] heading error at which that turn stops
    home_radius: float = 2.0  # [m] stop this close to the start
    # With every sample aboard the rover explores on (to search_radius once the map is swept) until it
    # must leave to be home by return_by.
    return_by: float = 570.0  # [s] mission time to be home by (the limit is 600 s)
    return_speed: float = 1.5  # [m/s] average speed on the way home (missions average 1.6 m/s with turns)
    return_detour: float = 1.1  # the way home's driven length (turns and stops included) over the planned path's
    give_up_by: float = 800.0  # [s] mission time after which it heads home whatever is left

    def __post_init__(self):
        positive = ("throttle", "max_speed", "creep_speed", "decel", "stop_speed", "near_range", "ring_depth",
                    "beam_width", "go_beam_width", "bin_width", "pixel_density", "corridor_half_width", "blocked_time",
                    "blocked_distance", "reverse_check_time", "reverse_min_progress", "stop_turn_timeout",
                    "turn_stall_time", "reverse_throttle", "recovery_window", "rock_range", "approach_speed",
                    "approach_gain", "approach_timeout", "rock_lost_time", "rock_merge_radius", "rock_seek_radius",
                    "rock_done_radius", "rock_seek_trips", "pickup_retry", "pickup_backout",
                    "stagnation_time", "frontier_retry", "wall_margin", "explore_radius", "search_radius",
                    "revisit_distance", "revisit_age", "lookahead", "path_bend", "camera_trust", "arrive_radius",
                    "replan_interval", "goal_timeout", "home_radius", "goal_blocked_limit", "impassable_ahead",
                    "bridge_reach", "bridge_slow_radius", "mouth_radius",
                    "return_by", "return_speed", "return_detour", "give_up_by")
        for name in positive:
            value = getattr(self, name)
            _require(value > 0, f"decision.{name} must be positive, got {value}")
        for name in ("throttle_gain", "brake", "brake_gain", "stop_distance", "rock_ignore_time", "wall_weight",
                     "explored_radius", "stop_delay", "min_evidence",
                     "weak_obstacle_evidence", "frontier_gain_weight", "frontier_gain_radius"):
            _require(getattr(self, name) >= 0, f"decision.{name} must not be negative")
        _require(0 <= self.turn_slowdown < 1, "decision.turn_slowdown must be within [0, 1)")
        _require(0 < self.bin_fill <= 1, "decision.bin_fill must be within (0, 1]")
        _require(0 < self.passable_share <= 1, "decision.passable_share must be within (0, 1]")
        _require(self.creep_speed <= self.max_speed, "decision.creep_speed exceeds decision.max_speed")
        _require(self.approach_speed <= self.max_speed, "decision.approach_speed exceeds decision.max_speed")
        _require(self.ring_depth < self.near_range, "decision.ring_depth must be below decision.near_range")
        _require(self.beam_width <= self.go_beam_width, "decision.beam_width exceeds decision.go_beam_width")
        _require(self.bin_width <= self.beam_width, "decision.bin_width exceeds decision.beam_width")
        _require(self.stop_speed < 0.316, "decision.stop_speed must be below 0.316 m/s, or turning in place "
                                          "never starts")
        _require(abs(self.stop_turn_steer) > 0, "decision.stop_turn_steer must not be 0")
        levels = {len(self.recovery_reverse), len(self.recovery_reverse_steer), len(self.recovery_turn),
                  len(self.recovery_steer)}
        _require(len(levels) == 1 and self.recovery_reverse, "decision.recovery_reverse, recovery_reverse_steer, "
                 "recovery_turn and recovery_steer need the same non-zero length")
        _require(all(v >= 0 for v in (*self.recovery_reverse, *self.recovery_turn)),
                 "decision.recovery_reverse / recovery_turn must not be negative")
        _require(all(v != 0 for v in self.recovery_steer), "decision.recovery_steer entries must not be 0")
        _require(self.min_new_cells >= 1, "decision.min_new_cells must be at least 1")
        _require(self.frontier_min_cells >= 1, "decision.frontier_min_cells must be at least 1")
        _require(self.path_turn_done < self.path_turn_angle,
                 "decision.path_turn_done must be below decision.path_turn_angle")
        _require(self.bridge_cost > 1.0 + self.wall_weight,
                 "decision.bridge_cost must exceed 1 + decision.wall_weight (the dearest passable cell)")
        _require(self.return_by <= self.give_up_by, "decision.return_by exceeds decision.give_up_by")
        _require(self.return_detour >= 1, "decision.return_detour must be at least 1 (no way is shorter than planned)")


@dataclass(frozen=True)
class Config:
    server: ServerConfig = field(default_factory=ServerConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    decision: DecisionConfig = field(default_factory=DecisionConfig)


def _coerce(value, hint, key: str):
    """Check ``value`` (from TOML) against a field's type hint, converting lists to tuples."""
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {_short(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {_short(value)}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {_short(value)}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ConfigError(f"{key}: expected a {hint.__name__}, got {_short(value)}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {_short(value)}")
        if len(value) > MAX_SEQUENCE_LENGTH:
            raise ConfigError(f"{key}: {len(value)} entries, at most {MAX_SEQUENCE_LENGTH} allowed")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(value, args[0], key)
    raise ConfigError(f"{key}: unsupported field type {hint!r}")


def _build_section(cls, table: dict, section: str):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"unknown key {section}.{_short(unknown[0], quoted=False)} (known: {', '.join(sorted(names))})")
    values = {name: _coerce(value, hints[name], f"{section}.{name}") for name, value in table.items()}
    try:
        return dataclasses.replace(cls(), **values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{section}: {exc}") from None


def config_from_dict(data: dict) -> Config:
    """Overlay a parsed TOML document on the shipped defaults."""
    sections = {f.name: f for f in dataclasses.fields(Config)}
    unknown = sorted(set(data) - set(sections))
    if unknown:
        raise ConfigError(f"unknown section [{_short(unknown[0], quoted=False)}] (known: {', '.join(sections)})")
    built = {}
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{name}: expected a table [{name}], got {_short(table)}")
        built[name] = _build_section(typing.get_type_hints(Config)[name], table, name)
    return dataclasses.replace(Config(), **built)


def load_config(path: str | Path | None = None) -> Config:
    """The shipped defaults, overlaid with the TOML file at ``path`` when given."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML here: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ConfigError(f"{path}: not valid TOML here: {str(exc)[:200]}") from None
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):  # TOML basic strings must escape quotes, backslashes and control characters
        return '"' + "".join(f"\\u{ord(c):04x}" if c in '"\\\x7f' or (c < " " and c != "\t") else c
                             for c in value) + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def config_to_toml(config: Config) -> str:
    """Render the effective configuration as a TOML document that loads back equal."""
    lines = []
    for section in dataclasses.fields(config):
        lines.append(f"[{section.name}]")
        for f in dataclasses.fields(getattr(config, section.name)):
            lines.append(f"{f.name} = {_toml_value(getattr(getattr(config, section.name), f.name))}")
        lines.append("")
    return "\n".join(lines)
