"""Perception + rover state -> one command: the forward / stop / blocked state machine."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rover.config import DecisionConfig
from rover.perception import Perception
from rover.protocol import Command, Telemetry


@dataclass
class NavigationMemory:
    """What the decision step remembers between frames."""

    mode: str = "forward"


def decide(memory: NavigationMemory, telemetry: Telemetry, perception: Perception,
           config: DecisionConfig, now: float) -> Command:
    """Pick the command for this frame; updates ``memory`` in place."""
    if telemetry.picking_up:
        return Command(brake=config.brake)
    if perception.nav_angles.size < config.stop_forward:
        memory.mode = "stop"
        return Command(brake=config.brake) if abs(telemetry.speed) > 0.2 else Command(steer=-15.0)
    memory.mode = "forward"
    steer = float(np.clip(np.degrees(np.mean(perception.nav_angles)), -15, 15))
    throttle = config.throttle if telemetry.speed < config.max_speed else 0.0
    return Command(throttle=throttle, steer=steer)
