"""The rover's mission state: everything the controller carries from one frame to the next."""

from __future__ import annotations

from dataclasses import dataclass, field

from rover.config import MappingConfig
from rover.decision import NavigationMemory
from rover.perception import WorldMap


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
