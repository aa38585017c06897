"""The per-telemetry pipeline: parse -> perception -> decision -> command, never raising.

The simulator stalls for good on an unanswered telemetry, so :meth:`Controller.handle`
always returns a reply: the safe command when the input is unusable.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np

from rover import decision, supporting_functions
from rover.config import Config
from rover.perception import Perceiver, Pose
from rover.protocol import SAFE_COMMAND, Command, Telemetry, TelemetryError, encode_command, parse_telemetry
from rover.state import RoverState

log = logging.getLogger(__name__)


class Controller:
    """Holds the mission state and turns each telemetry payload into one (event, payload) reply."""

    def __init__(self, config: Config, ground_truth: np.ndarray | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self.ground_truth = ground_truth
        self.clock = clock
        self.perceiver = Perceiver(config.perception, config.mapping)
        self.state = RoverState.fresh(config.mapping.world_size)
        self.bad_telemetry = 0
        self._last_warning = -float("inf")

    def handle(self, data: object) -> tuple[str, dict]:
        """Answer one telemetry payload. Empty payload -> ``manual`` as the starter does."""
        if not data:
            return "manual", {}
        try:
            telemetry = parse_telemetry(data)
        except TelemetryError as exc:
            self._warn_bad(str(exc))
            return encode_command(SAFE_COMMAND)
        try:
            return self._drive(telemetry)
        except Exception:
            log.exception("controller failed on a frame; sending the safe command")
            return encode_command(SAFE_COMMAND)

    def _warn_bad(self, message: str) -> None:
        self.bad_telemetry += 1
        now = time.monotonic()
        if now - self._last_warning >= self.config.server.warning_interval:
            log.warning("bad telemetry (%d so far): %s; sent the safe command", self.bad_telemetry, message)
            self._last_warning = now

    def _drive(self, telemetry: Telemetry) -> tuple[str, dict]:
        state = self.state
        now = telemetry.time if telemetry.time is not None else self.clock()
        state.mission_time = now
        state.frames += 1
        if state.start is None:
            state.start = (telemetry.x, telemetry.y)
        if state.samples_total is None:
            state.samples_total = telemetry.sample_count
        state.samples_collected = state.samples_total - telemetry.sample_count
        pose = Pose(telemetry.x, telemetry.y, telemetry.yaw, telemetry.pitch, telemetry.roll)
        perception = self.perceiver.perceive(telemetry.image, pose)
        state.worldmap.add(perception)
        command = decision.decide(state, telemetry, perception, self.config.decision, now)
        command = guard_pickup(command, telemetry)
        inset1, inset2 = supporting_functions.create_output_images(state.worldmap.image(), perception.vision_image)
        return encode_command(command, inset1, inset2)


def guard_pickup(command: Command, telemetry: Telemetry) -> Command:
    """Turn a pickup the simulator would freeze on (not near, moving, or busy) into a brake."""
    if command.pickup and not (telemetry.near_sample and telemetry.speed == 0 and not telemetry.picking_up):
        return SAFE_COMMAND
    return command
