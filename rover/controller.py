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
from rover.perception import Perceiver, Perception, Pose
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
        self.insets = supporting_functions.InsetRenderer(ground_truth, prerender_metrics=True)
        self.state = RoverState.fresh(config.mapping.world_size, config.mapping)
        self.bad_telemetry = 0
        self.culture = "en"  # the simulator's number culture, from the last good telemetry
        self.last_telemetry: Telemetry | None = None  # the last usable telemetry (for the status)
        self.answered_telemetry: Telemetry | None = None  # the frame just answered; None if it was unusable
        self.last_command: Command | None = None  # the last command decided (for the dashboard)
        self.last_perception: Perception | None = None  # the last frame's perception (for the dashboard)
        self.fps = 0.0  # [1/s] frames per wall-clock second over the last status interval
        self._last_warning = -float("inf")
        self._status_mark: tuple[float, int] | None = None  # (wall clock, frames) at the last status line
        self._wall_start: float | None = None  # wall clock at the first frame without a ``time`` field

    def handle(self, data: object) -> tuple[str, dict]:
        """Answer one telemetry payload; never raises.

        ``{}`` -> ``manual`` (as the starter does); anything unusable (not an object, a bad
        field) -> the safe command and a rate-limited warning naming the field.
        """
        self.answered_telemetry = None
        if isinstance(data, dict) and not data:
            return "manual", {}
        try:
            telemetry = parse_telemetry(data)
        except TelemetryError as exc:
            self._warn_bad(str(exc))
            return encode_command(SAFE_COMMAND, culture=self.culture)
        except Exception as exc:
            self._warn_bad(f"unparsable telemetry ({type(exc).__name__}: {str(exc)[:80]})")
            return encode_command(SAFE_COMMAND, culture=self.culture)
        self.last_telemetry = self.answered_telemetry = telemetry
        self.culture = telemetry.culture
        try:
            return self._drive(telemetry)
        except Exception:
            log.exception("controller failed on a frame; sending the safe command")
            return encode_command(SAFE_COMMAND, culture=self.culture)

    def _warn_bad(self, message: str) -> None:
        self.bad_telemetry += 1
        now = self.clock()
        if now - self._last_warning >= self.config.server.warning_interval:
            log.warning("bad telemetry (%d so far): %s; sent the safe command", self.bad_telemetry, message)
            self._last_warning = now

    def status(self) -> dict:
        """The mission's vital signs as plain JSON-able values (for ``/status`` and the status line)."""
        state, telemetry = self.state, self.last_telemetry
        mode = state.navigation.mode
        status = {
            "frames": state.frames,
            "mission_time": state.mission_time,
            "fps": round(self.fps, 2),
            "mode": str(getattr(mode, "value", mode)),
            "x": None if telemetry is None else telemetry.x,
            "y": None if telemetry is None else telemetry.y,
            "yaw": None if telemetry is None else telemetry.yaw,
            "speed": None if telemetry is None else telemetry.speed,
            "samples_total": state.samples_total,
            "samples_located": supporting_functions.rocks_located(state.rocks_located, state.sample_positions),
            "samples_collected": state.samples_collected,
            "bad_telemetry": self.bad_telemetry,
        }
        if self.ground_truth is not None:
            metrics = supporting_functions.map_metrics(state.worldmap.image(), self.ground_truth)
            status["mapped_pct"] = round(metrics.mapped_pct, 2)
            status["fidelity_pct"] = round(metrics.fidelity_pct, 2)
        return status

    def poll_status_line(self) -> str | None:
        """A one-line summary when ``server.status_interval`` wall seconds have passed, else None.

        Also updates :attr:`fps` over that interval. The first call only starts the interval.
        """
        now = self.clock()
        if self._status_mark is None:
            self._status_mark = (now, self.state.frames)
            return None
        since, frames = self._status_mark
        if now - since < self.config.server.status_interval:
            return None
        self.fps = (self.state.frames - frames) / (now - since)
        self._status_mark = (now, self.state.frames)
        return format_status_line(self.status())

    def _mission_clock(self, telemetry: Telemetry) -> float:
        """[s] into the mission: telemetry ``time`` when sent, else wall seconds since the first frame."""
        if telemetry.time is not None:
            return telemetry.time
        wall = self.clock()
        if self._wall_start is None:
            self._wall_start = wall
        return wall - self._wall_start

    def _drive(self, telemetry: Telemetry) -> tuple[str, dict]:
        state = self.state
        now = self._mission_clock(telemetry)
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
        state.rocks_located = state.worldmap.rock_positions()
        command = decision.decide(state, telemetry, perception, self.config.decision, now)
        command = guard_pickup(command, telemetry)
        self.last_command, self.last_perception = command, perception
        if not state.sample_positions:
            state.sample_positions = tuple(zip(telemetry.samples_x, telemetry.samples_y))
        if command.pickup:
            return encode_command(command, culture=telemetry.culture)  # a pickup carries no insets
        worldmap_image, navigable = state.worldmap.image_with_navigable()
        inset1, inset2 = self.insets.render(
            worldmap_image, perception.vision_image, mission_time=now, detections=state.rocks_located,
            samples=state.sample_positions, collected=state.samples_collected, navigable=navigable,
            changed_rows=state.worldmap.changed_rows())
        return encode_command(command, inset1, inset2, culture=telemetry.culture)


def format_status_line(status: dict) -> str:
    """Render :meth:`Controller.status` as the one-line driving summary."""
    def number(key: str, fmt: str) -> str:
        return "-" if status.get(key) is None else format(status[key], fmt)

    line = (f"fps {status['fps']:.1f} | {status['mode']} | x {number('x', '.1f')} y {number('y', '.1f')}"
            f" yaw {number('yaw', '.0f')} | speed {number('speed', '.2f')}")
    if "mapped_pct" in status:
        line += f" | mapped {status['mapped_pct']:.1f}% fidelity {status['fidelity_pct']:.1f}%"
    total = "?" if status["samples_total"] is None else status["samples_total"]
    line += f" | samples located {status['samples_located']} collected {status['samples_collected']}/{total}"
    if status["bad_telemetry"]:
        line += f" | bad telemetry {status['bad_telemetry']}"
    return line


def guard_pickup(command: Command, telemetry: Telemetry) -> Command:
    """Turn a pickup the simulator would freeze on (not near, moving, or busy) into a brake."""
    if command.pickup and not (telemetry.near_sample and telemetry.speed == 0 and not telemetry.picking_up):
        return SAFE_COMMAND
    return command
