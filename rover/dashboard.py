"""The live browser dashboard ``rover drive`` serves at ``/``: page, assets, event stream, snapshot.

The page (``rover/static/dashboard/``, shipped in the package, no CDN) opens a server-sent
event stream at ``/dashboard/events``. Each open stream is one green thread that, every
``period`` seconds, builds a :func:`snapshot` of the controller's *current* state if a frame
has been answered since its last one, and writes it. Nothing is queued: a browser that reads
slowly holds up only its own stream (its socket write waits; the next snapshot it gets is the
newest), never the simulator's replies. With no stream open nothing is built at all: the
telemetry handler does not know the dashboard exists. ``GET /dashboard/state`` returns one
snapshot as JSON (``rover mission`` builds its video from it).
"""

from __future__ import annotations

import time
from importlib import resources
from typing import Callable

import cv2
import numpy as np
import orjson
import pybase64
from flask import Flask, Response, abort, request

from rover.perception import Pose
from rover.supporting_functions import encode_jpeg_b64, map_overlay

ASSETS = {"dashboard.js": "text/javascript", "dashboard.css": "text/css"}  # served by name, nothing else
PAGE = "index.html"
OVERLAY_COLOURS = np.array([(0, 0, 0), (230, 40, 40), (255, 220, 0), (40, 120, 255)], np.uint8)  # by class code
OVERLAY_WEIGHT = 0.45  # share of the class colour in the camera overlay
TRAIL_FLOOR = np.array((110, 110, 110), np.uint8)  # the least brightness of a cell the rover drove over
MAP_PERIOD_S = 0.5  # [s] the map image (its PNG is most of a snapshot's cost) is redrawn at most this often
HEARTBEAT_S = 5.0  # [s] an SSE comment this often while no new frame comes, so a closed tab is noticed


class Dashboard:
    """The dashboard's routes on the server's Flask app, reading one :class:`rover.controller.Controller`.

    ``sleep`` is the server's cooperative sleep (``eventlet.sleep`` under ``rover drive``):
    a stream must never block the thread that answers the simulator.
    """

    def __init__(self, controller, sleep: Callable[[float], None], period: float = 0.1,
                 clock: Callable[[], float] = time.monotonic):
        self.controller = controller
        self.sleep = sleep
        self.period = period
        self.clock = clock
        self._map: tuple[float, str] | None = None  # (clock, data URI) of the last map image drawn
        folder = resources.files("rover").joinpath("static", "dashboard")
        self._files = {name: folder.joinpath(name).read_bytes() for name in (PAGE, *ASSETS)}

    def register(self, app: Flask) -> None:
        app.add_url_rule("/", "dashboard", self._page)
        app.add_url_rule("/dashboard/<name>", "dashboard_asset", self._asset)
        app.add_url_rule("/dashboard/events", "dashboard_events", self._events)
        app.add_url_rule("/dashboard/state", "dashboard_state", self._state)

    def snapshot(self) -> dict:
        """:func:`snapshot`, its map image reused (by every stream) for MAP_PERIOD_S."""
        now = self.clock()
        if self._map is not None and now - self._map[0] < MAP_PERIOD_S:
            return {**snapshot(self.controller, with_map=False), "map": self._map[1]}
        data = snapshot(self.controller)
        self._map = (now, data["map"])
        return data

    def _page(self) -> Response:
        return Response(self._files[PAGE], mimetype="text/html", headers={"Cache-Control": "no-cache"})

    def _asset(self, name: str) -> Response:
        if name not in ASSETS:
            abort(404)
        return Response(self._files[name], mimetype=ASSETS[name], headers={"Cache-Control": "no-cache"})

    def _state(self) -> Response:
        return Response(orjson.dumps(self.snapshot()), mimetype="application/json")

    def _events(self) -> Response:
        # eventlet.wsgi holds back writes under 4 KB unless told otherwise; an event must leave at once.
        request.environ["eventlet.minimum_write_chunk_size"] = 0
        return Response(self._stream(), mimetype="text/event-stream",
                        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    def _stream(self):
        yield b"retry: 1000\n\n"
        sent_frames, quiet = -1, 0.0
        while True:
            frames = self.controller.state.frames
            if frames != sent_frames:
                sent_frames, quiet = frames, 0.0
                yield b"data: " + orjson.dumps(self.snapshot()) + b"\n\n"
            elif quiet >= HEARTBEAT_S:
                quiet = 0.0
                yield b": idle\n\n"
            self.sleep(self.period)
            quiet += self.period


def snapshot(controller, with_map: bool = True) -> dict:
    """Everything the page shows, as JSON-able values; images as data URIs (``map`` None unless ``with_map``).

    Map coordinates are metres, x east, y north (the map image is north-up, 1 px per cell).
    """
    state, telemetry, memory = controller.state, controller.last_telemetry, controller.state.navigation
    status = {key: float(value) if isinstance(value, np.floating) else value
              for key, value in controller.status().items()}
    command = controller.last_command
    size = state.worldmap.size
    path = memory.path[memory.path_index:] if memory.path is not None else np.zeros((0, 2))
    goal = None if memory.goal is None else [memory.goal[0] + 0.5, memory.goal[1] + 0.5]
    remaining = set() if telemetry is None else set(zip(telemetry.samples_x, telemetry.samples_y))
    data = {
        **status,
        "phase": memory.phase,
        "throttle": None if command is None else command.throttle,
        "brake": None if command is None else command.brake,
        "steer": None if command is None else command.steer,
        "world_size": size,
        "home": None if state.start is None else list(state.start),
        "path": np.round(path, 1).tolist(),
        "goal": goal,
        "rocks": [[round(x, 1), round(y, 1)] for x, y in state.rocks_located],
        "samples": [[round(x, 1), round(y, 1), (x, y) not in remaining] for x, y in state.sample_positions],
        "map": "data:image/png;base64," + _png_b64(map_picture(controller)) if with_map else None,
        "camera": None,
        "vision": None,
    }
    if telemetry is not None:
        pose = Pose(telemetry.x, telemetry.y, telemetry.yaw, telemetry.pitch, telemetry.roll)
        data["camera"] = "data:image/jpeg;base64," + encode_jpeg_b64(camera_overlay(controller, telemetry.image, pose))
    if controller.last_perception is not None:
        data["vision"] = "data:image/jpeg;base64," + encode_jpeg_b64(controller.last_perception.vision_image)
    return data


def map_picture(controller) -> np.ndarray:
    """The rover's map north-up (uint8 RGB), the ground truth faint in green, its trail brightened."""
    picture = map_overlay(controller.state.worldmap.image(), controller.ground_truth, truth_weight=0.25)
    visited = controller.state.navigation.visited
    if visited is not None:
        trail = visited[::-1]
        picture[trail] = np.maximum(picture[trail], TRAIL_FLOOR)
    return picture


def camera_overlay(controller, image: np.ndarray, pose: Pose) -> np.ndarray:
    """The camera frame with its ground pixels tinted by class: navigable blue, obstacle red, rock yellow.

    Only the rows perception reads for this pose (below the horizon of its ground view) are tinted.
    """
    cfg = controller.config.perception
    _, _, first_row = controller.perceiver.homographies(pose)
    ground = image[first_row:]
    terrain = controller.perceiver.terrain_mask(image, first_row)
    rock = cv2.inRange(ground, np.array(cfg.rock_low, np.uint8), np.array(cfg.rock_high, np.uint8))
    codes = np.where(terrain > 0, 3, np.where(rock > 0, 2, 1)).astype(np.uint8)
    out = image.copy()
    out[first_row:] = cv2.addWeighted(ground, 1.0 - OVERLAY_WEIGHT, OVERLAY_COLOURS[codes], OVERLAY_WEIGHT, 0.0)
    return out


def _png_b64(rgb: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("map PNG encoding failed")
    return pybase64.b64encode_as_string(png.tobytes())
