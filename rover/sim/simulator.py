"""The headless simulator core: the Unity rover simulator as seen through its messages.

:class:`RoverSim` is Gymnasium-shaped. ``reset(seed=...)`` places the rover and the samples
and returns the first telemetry payload; ``step(event, payload)`` applies one incoming event
(``data``, ``manual``, ``pickup``, ``fixed_turn`` or ``open``) the way the simulator's
CommandServer does, advances simulated time by one frame (``frame_dt``) in 0.02 s physics
steps, and returns the telemetry the simulator would send back. Payloads are exactly the
wire dicts: string values, .NET N4 in the chosen culture, plus a ``time`` field (simulated
seconds). So the same object serves the socket client and in-process loops::

    sim = RoverSim(generate_world(0))
    telemetry, info = sim.reset(seed=1)
    controller = Controller(load_config())
    while info["time"] < 60:
        event, payload = controller.handle(telemetry)
        telemetry, _, terminated, _, info = sim.step(event, payload)
        if telemetry is None:   # the simulator would have dropped that command: chain stalls
            break

When the real simulator would send nothing, ``step`` returns ``None`` as the telemetry: for a
command its handler would throw on (values not strings, "nan", bad base64 insets) it still
advances the frame and counts the drop in ``info["dropped_commands"]``; an event it has no
handler for changes nothing (``info["ignored_events"]``). ``terminated`` is True only when the
rover is frozen for good by a pickup requested away from a sample (the simulator's
null-objective bug). Time limits belong to the caller (see :mod:`rover.sim.mission`).

Choices where the real simulator's timing is not reproducible: the command received in an
exchange is applied before the frame's physics, so the telemetry answering it echoes that
command and shows the frame rendered after it (the real one usually echoes the previous one).
"""

from __future__ import annotations

import base64
import binascii
import math
import re
from dataclasses import dataclass, replace

import numpy as np
import pybase64

from rover.sim.camera import CameraModel, CameraPose, Renderer, camera_pose
from rover.sim.dynamics import (BodyState, Control, SimParams, reach, reported_speed, settle, start_fixed_turn,
                                transition)
from rover.protocol import encode_telemetry
from rover.supporting_functions import encode_jpeg_b64
from rover.sim.world import World

COMMAND_EVENTS = ("data", "manual", "pickup", "fixed_turn", "open")
_BASE64_TEXT = re.compile(r"[A-Za-z0-9+/]*={0,2}")
# .NET float.Parse's default style per culture: sign, grouped integer part, decimal part, exponent.
_NUMBER = {culture: re.compile(rf"([+-]?)([0-9{re.escape(group)}]*)(?:{re.escape(decimal)}([0-9]*))?"
                               r"(?:[eE]([+-]?[0-9]+))?")
           for culture, decimal, group in (("en", ".", ","), ("de", ",", "."))}


class CommandDropped(ValueError):
    """The simulator's handler would throw on this command, so no telemetry follows."""


def parse_dotnet_float(value: object, culture: str) -> float:
    """float.Parse(value.str) as the simulator runs it: strings only, culture separators, finite.

    .NET's default float style allows a sign, group separators in the integer part, one
    decimal separator and an exponent; with ``de`` the roles of ``.`` and ``,`` swap, so
    "0.2" reads as 2 there, exactly as on a German Windows machine.
    """
    if not isinstance(value, str):
        raise CommandDropped(f"expected a string value, got {type(value).__name__}")
    group = "." if culture == "de" else ","
    match = _NUMBER[culture].fullmatch(value.strip())
    if not match or not any(ch.isdigit() for ch in (match.group(2) or "") + (match.group(3) or "")):
        raise CommandDropped(f"cannot parse {value[:30]!r} as a number in culture {culture!r}")
    sign, whole, fraction, exponent = match.groups()
    if whole and whole.startswith(group):
        raise CommandDropped(f"cannot parse {value[:30]!r} as a number in culture {culture!r}")
    number = float(f"{sign}{whole.replace(group, '') or '0'}.{fraction or '0'}e{exponent or '0'}")
    if not math.isfinite(number):
        raise CommandDropped(f"non-finite value {value[:30]!r}")
    return number


def _check_base64(value: object, name: str) -> None:
    if not isinstance(value, str):
        raise CommandDropped(f"{name}: expected a base64 string, got {type(value).__name__}")
    if len(value) % 4 == 0:
        try:  # canonical base64, as controllers send it: one SIMD pass (binascii's strict mode took 25x as long)
            pybase64.b64decode(value, validate=True)
            return
        except ValueError:
            pass  # whitespace or worse: the full .NET rules below decide
    compact = "".join(value.split())
    if len(compact) % 4 or not _BASE64_TEXT.fullmatch(compact):
        raise CommandDropped(f"{name}: invalid base64")
    try:
        base64.b64decode(compact, validate=True)
    except (binascii.Error, ValueError):
        raise CommandDropped(f"{name}: invalid base64") from None


@dataclass
class Sample:
    """One activated rock sample. ``stage``: ground, arm (being lifted), stowed (on the flatbed)."""

    x: float  # [m]
    z: float  # [m]
    size: float  # [m] across
    stage: str = "ground"


@dataclass
class Pickup:
    """A pickup in progress. ``objective`` None is the simulator's null-objective freeze."""

    started: float  # [s] sim time of the request
    objective: int | None
    finished_at: float | None = None  # [s] when the sample was removed; picking_up clears a frame later


class RoverSim:
    """The simulator core. Payloads in and out are the wire dicts; see the module docstring."""

    def __init__(self, world: World, params: SimParams = SimParams(), camera: CameraModel = CameraModel(),
                 culture: str = "en", frame_dt: float = 0.04, encode_camera: bool = True):
        if culture not in ("en", "de"):
            raise ValueError(f"culture must be 'en' or 'de', got {culture!r}")
        if not 0 < frame_dt <= 1.0:
            raise ValueError(f"frame_dt must be within (0, 1] s, got {frame_dt}")
        self.world = world
        self.params = params
        self.culture = culture
        self.frame_dt = frame_dt
        self.encode_camera = encode_camera  # False: telemetry's image is "", the frame only in last_frame
        self.renderer = Renderer(world, camera)
        self._last_view: tuple[CameraPose, bytes] | None = None
        self.np_random: np.random.Generator | None = None
        self._ready = False

    # -- Gymnasium-shaped API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None) -> tuple[dict, dict]:
        """Spawn the rover (random yaw) and ``sample_count`` samples drawn from the spawn points."""
        self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        points = self.world.spawn_points
        count = min(self.params.sample_count, len(points))
        chosen = rng.choice(len(points), size=count, replace=False)
        low, high = self.params.sample_scale
        self.samples = [Sample(float(points[i, 0]), float(points[i, 1]), float(rng.uniform(low, high)))
                        for i in chosen]
        self.samples_total = count
        x, z = self.world.start
        self.body = settle(BodyState(x=float(x), z=float(z), yaw=float(rng.uniform(0.0, 360.0))),
                           self.params, self.world)
        self.stored = Control()
        self.applied = Control()
        self.time = 0.0
        self.physics_time = 0.0
        self.frames = 0
        self.dropped_commands = 0
        self.ignored_events = 0
        self.last_drop_reason = ""
        self.pickup: Pickup | None = None
        self.near_sample = False
        self.objective: int | None = None
        self.picking_up = False
        self._ready = True
        self._update_near_sample()
        return self._telemetry(), self.info()

    def step(self, event: str, payload: object = None, late: float = 0.0) -> tuple[dict | None, float, bool, bool, dict]:
        """Apply one incoming event, advance one frame, return (telemetry or None, 0.0, terminated, False, info).

        ``late`` [s]: how long after its frame was due the event arrived (a real-time harness with a
        slow controller). Unity's world runs on the wall clock, so that time passes first, under the
        command already in effect; the frame answering the event then comes that much later.
        """
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        if late < 0 or not math.isfinite(late):
            raise ValueError(f"late must be a finite, non-negative time, got {late}")
        if late:
            self.time += late
            self._run_physics()
        if event not in COMMAND_EVENTS:
            self.ignored_events += 1
            return None, 0.0, False, False, self.info()
        replies = True
        try:
            self._apply(event, payload)
        except CommandDropped as exc:
            self.dropped_commands += 1
            self.last_drop_reason = f"{event}: {exc}"
            replies = False
        self._advance()
        telemetry = self._telemetry() if replies else None
        frozen = self.pickup is not None and self.pickup.objective is None
        return telemetry, 0.0, frozen, False, self.info()

    # -- event handlers ----------------------------------------------------------------------
    def _apply(self, event: str, payload: object) -> None:
        if event == "data":
            self.stored = self._parse_data(payload)
        elif event == "pickup":
            self._request_pickup()
        elif event == "fixed_turn":
            angle, duration = self._parse_fixed_turn(payload)
            if self.pickup is None:
                self.body = start_fixed_turn(self.body, self.applied, angle, duration, self.params)

    def _parse_data(self, payload: object) -> Control:
        if not isinstance(payload, dict):
            raise CommandDropped("data payload is not an object")
        for name in ("steering_angle", "throttle"):
            if name not in payload:
                raise CommandDropped(f"missing {name}")
        steer = parse_dotnet_float(payload["steering_angle"], self.culture)
        throttle = parse_dotnet_float(payload["throttle"], self.culture)
        brake = parse_dotnet_float(payload["brake"], self.culture) if "brake" in payload else 0.0
        for name in ("inset_image1", "inset_image2", "inset_image3"):
            if name in payload and payload[name] != "":
                _check_base64(payload[name], name)
        limit = self.params.max_steer
        return Control(throttle=throttle, brake=brake, steer=max(-limit, min(limit, steer)))

    def _parse_fixed_turn(self, payload: object) -> tuple[float, float | None]:
        if not isinstance(payload, dict) or "angle" not in payload:
            raise CommandDropped("fixed_turn needs an angle")
        angle = parse_dotnet_float(payload["angle"], self.culture)
        duration = parse_dotnet_float(payload["time"], self.culture) if "time" in payload else None
        return angle, duration

    def _request_pickup(self) -> None:
        if self.pickup is not None:
            return
        self.body = replace(self.body, vx=0.0, vz=0.0, kinematic=True, turning_in_place=False)
        self.picking_up = True
        self.pickup = Pickup(started=self.time, objective=self.objective if self.near_sample else None)

    # -- time ----------------------------------------------------------------------------------
    def _advance(self) -> None:
        self.time += self.frame_dt
        self.frames += 1
        busy = self.pickup is not None or self.body.fixed_turn_target is not None
        if not busy:
            self.applied = self.stored
        self._run_physics()

    def _run_physics(self) -> None:
        """Physics steps up to the current time under the applied command, then pickup and near-sample."""
        dt = self.params.physics_dt
        near = reach(self.params) + self.params.max_forward_speed * (self.time - self.physics_time) + 1.0  # [m]
        rocks = tuple((sample.x, sample.z, sample.size) for sample in self.samples if sample.stage == "ground"
                      and abs(sample.x - self.body.x) < near and abs(sample.z - self.body.z) < near)
        while self.physics_time + dt <= self.time + 1e-9:
            self.body = transition(self.body, self.applied, self.params, self.world, dt, rocks)
            self.physics_time += dt
        self._update_pickup()
        if self.pickup is None:
            self._update_near_sample()

    def _update_pickup(self) -> None:
        pickup = self.pickup
        if pickup is None or pickup.objective is None:
            return
        if pickup.finished_at is not None:
            if self.time > pickup.finished_at + 1e-9:
                self.pickup = None
                self.picking_up = False
            return
        elapsed = self.time - pickup.started
        sample = self.samples[pickup.objective]
        if elapsed >= self.params.pickup_stow_time:
            sample.stage = "stowed"
            sample.x, sample.z = self.body.x, self.body.z
        elif elapsed >= self.params.pickup_grab_time:
            sample.stage = "arm"
            yaw = math.radians(self.body.yaw)
            sample.x = self.body.x + self.params.near_sample_ahead * math.cos(yaw)
            sample.z = self.body.z + self.params.near_sample_ahead * math.sin(yaw)
        if elapsed >= self.params.pickup_duration + self.frame_dt - 1e-9:
            self.body = replace(self.body, kinematic=False)
            sample.stage = "collected"
            self.near_sample = False
            self.objective = None
            pickup.finished_at = self.time

    def _update_near_sample(self) -> None:
        yaw = math.radians(self.body.yaw)
        px = self.body.x + self.params.near_sample_ahead * math.cos(yaw)
        pz = self.body.z + self.params.near_sample_ahead * math.sin(yaw)
        best, best_distance = None, self.params.near_sample_radius
        for i, sample in enumerate(self.samples):
            if sample.stage != "ground":
                continue
            distance = math.hypot(sample.x - px, sample.z - pz)
            if distance <= best_distance:
                best, best_distance = i, distance
        self.near_sample = best is not None
        self.objective = best

    # -- telemetry -----------------------------------------------------------------------------
    def remaining_samples(self) -> list[Sample]:
        """Samples still in the simulator's list (not yet removed by a finished pickup), in order."""
        return [s for s in self.samples if s.stage != "collected"]

    def render(self) -> np.ndarray:
        """The current camera frame, (160, 320, 3) RGB uint8."""
        return self.renderer.render(*self._view())

    def _view(self) -> tuple[CameraPose, np.ndarray]:
        visible = np.array([(s.x, s.z, s.size) for s in self.samples if s.stage == "ground"]).reshape(-1, 3)
        return camera_pose(self.body, self.params), visible

    def _camera_jpeg(self) -> str:
        """Base64 JPEG of the current frame (kept in ``last_frame``). A view identical to the last
        one, as through every frame of a pickup, reuses that frame's image and encoding."""
        pose, visible = self._view()
        key = (pose, visible.tobytes())
        if key != self._last_view:
            self.last_frame = self.renderer.render(pose, visible)
            self._last_jpeg = (encode_jpeg_b64(self.last_frame, self.renderer.model.jpeg_quality)
                               if self.encode_camera else "")
            self._last_view = key
        return self._last_jpeg

    def _telemetry(self) -> dict:
        body = self.body
        speed = 0.0 if self.pickup is not None else reported_speed(body, self.params)
        remaining = self.remaining_samples()
        return encode_telemetry(
            steering_angle=self.applied.steer, throttle=self.applied.throttle, brake=self.applied.brake,
            speed=speed, x=body.x, y=body.z, pitch=body.pitch % 360.0, yaw=body.yaw % 360.0,
            roll=body.roll % 360.0, near_sample=self.near_sample, picking_up=self.picking_up,
            samples=[(sample.x, sample.z) for sample in remaining], image=self._camera_jpeg(), time=self.time,
            culture=self.culture)

    def info(self) -> dict:
        """The simulator's view, for harnesses (never sent on the wire).

        Keys: ``time`` [s] simulated, ``frames``, ``dropped_commands``, ``ignored_events``,
        ``samples_total``, ``samples_collected``, ``body`` (:class:`BodyState`: true pose and
        velocity), ``applied`` / ``requested`` (:class:`Control` in effect / last received),
        ``contact`` (the last physics step ended against a wall or boulder).
        """
        return {
            "time": self.time,
            "frames": self.frames,
            "dropped_commands": self.dropped_commands,
            "ignored_events": self.ignored_events,
            "samples_total": self.samples_total,
            "samples_collected": sum(s.stage == "collected" for s in self.samples),
            "body": self.body,
            "applied": self.applied,
            "requested": self.stored,
            "contact": self.body.contact,
        }
