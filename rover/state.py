"""The rover's mission state: everything the controller carries from one frame to the next."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rover.config import MappingConfig
from rover.perception import WorldMap


class Mode(Enum):
    FORWARD = "forward"
    STOP = "stop"
    BLOCKED = "blocked"
    APPROACH = "approach"
    PICKUP = "pickup"
    GOTO = "goto"
    HOME = "home"
    DONE = "done"


@dataclass
class NavigationMemory:
    """What the decision step remembers between frames (lives in RoverState.navigation)."""

    mode: Mode = Mode.FORWARD
    mode_since: float = 0.0  # [s]
    phase: str = ""  # sub-step within stop / blocked / pickup / goto
    phase_since: float = 0.0  # [s]
    resume: Mode = Mode.FORWARD  # mode to return to after a recovery or a pickup
    visited: np.ndarray | None = None  # bool [y, x] cells the rover has driven over
    impassable: np.ndarray | None = None  # bool [y, x] cells the rover was stopped dead in front of
    first_visit: np.ndarray | None = None  # [s] float32 [y, x] when each cell was first driven over
    last_visit: np.ndarray | None = None  # [s] float32 [y, x] when each cell was last driven over
    old_ground_since: float | None = None  # [s] since when the rover drives over ground it crossed long ago
    known_cells: int = 0  # cells with navigable evidence
    gain_anchor: int = 0  # known_cells at the last burst of new ground
    last_gain_time: float = 0.0  # [s]
    next_frontier_search: float = 0.0  # [s]
    progress_xy: tuple[float, float] | None = None  # where the blocked watchdog last saw progress
    progress_time: float = 0.0  # [s]
    turn_yaw: float | None = None  # [deg] heading when turning in place last made progress
    turn_time: float = 0.0  # [s]
    recovery_level: int = -1
    recovery_end: float = -math.inf  # [s]
    reverse_from: tuple[float, float, float] | None = None  # x, y [m] where the current back-up began, and when [s]
    rock: tuple[float, float] | None = None  # [m] world position of the rock being approached
    rock_seen: float = 0.0  # [s]
    rock_sighted: bool = True  # the approached rock was seen in this approach (not so, yet, at a trip's end)
    rock_ignored: list[tuple[float, float, float]] = field(default_factory=list)  # x, y [m], until [s]
    collected: list[tuple[float, float]] = field(default_factory=list)  # [m] where pickups finished
    pickup_sent: float = -math.inf  # [s]
    closed_since: float | None = None  # [s] when the way ahead last closed while driving forward
    turn_side: float = 0.0  # +1 left / -1 right: the current stop's turn-in-place direction
    path: np.ndarray | None = None  # (N, 2) [m] cell centres
    path_index: int = 0
    goal: tuple[int, int] | None = None  # cell
    goal_since: float = 0.0  # [s]
    goal_blocks: int = 0  # times the rover was blocked on the way to the current goal
    planned_at: float = -math.inf  # [s]
    home_check_at: float = -math.inf  # [s] when decision._time_to_go_home may plan the way home again
    finished_goals: list[tuple[float, float]] = field(default_factory=list)  # reached or given up
    fine_search: bool = False  # exploring to search_radius: the coarse sweep is done (samples remain, or time)
    revisiting: bool = False  # the current goal is old ground seen again for a missing sample, not a frontier
    # (N, 2) [m] the current path's cells in a band the map reads as wall (decision._plan_bridge);
    # None: the current goal needs no bridge
    bridge_points: np.ndarray | None = None
    sought_rock: tuple[float, float] | None = None  # [m] the located rock the current goal is next to
    rocks_absent: list[tuple[float, float]] = field(default_factory=list)  # [m] located rocks a trip found no rock at
    # [m] each trip planned to a located rock: the rock, and the goal's centre (None: no way there)
    rock_trips: list[tuple[tuple[float, float], tuple[float, float] | None]] = field(default_factory=list)

    def enter(self, mode: Mode, now: float, phase: str = "") -> None:
        self.mode, self.mode_since = mode, now
        self.set_phase(phase, now)

    def set_phase(self, phase: str, now: float) -> None:
        self.phase, self.phase_since = phase, now


@dataclass
class RoverState:
    """Explicit mission state, passed along the pipeline; survives simulator reconnects."""

    worldmap: WorldMap
    navigation: NavigationMemory = field(default_factory=NavigationMemory)
    rocks_located: list[tuple[float, float]] = field(default_factory=list)  # [m] merged sightings
    sample_positions: tuple[tuple[float, float], ...] = ()  # [m] samples (x, y) of the first telemetry
    start: tuple[float, float] | None = None  # [m] first position seen
    samples_total: int | None = None  # sample_count of the first telemetry
    samples_collected: int = 0
    mission_time: float = 0.0  # [s] mission clock at the last frame
    frames: int = 0

    @classmethod
    def fresh(cls, world_size: int = 200, mapping: MappingConfig | None = None) -> "RoverState":
        return cls(worldmap=WorldMap(world_size, mapping))
