"""Videos that read on their own (``rover mission``'s run video, ``rover replay``'s mosaic).

* **Codec:** H.264 (``avc1``) in MP4 where this OpenCV build can write it, else VP8 in WebM,
  which Chromium, Firefox and common players open too; so the file is ``NAME.mp4`` or
  ``NAME.webm``. The opencv-python wheels carry no H.264 encoder (only a hardware one that needs
  a device); MPEG-4 Part 2 (``mp4v``) does not play in Chromium; VP9 (in MP4 or WebM) plays
  but cost 4.5 times VP8's CPU here (90 against 20 ms a 640x480 frame, libvpx at OpenCV's
  settings, which OPENCV_FFMPEG_WRITER_OPTIONS does not reach).
* **Pace:** real-time-proportional, :data:`SPEEDUP` times real time at :data:`FPS` frames per
  second, one frame every :data:`FRAME_INTERVAL` mission seconds: a 9-minute mission is a
  54-second video.
* **Encoding** runs in a worker thread (OpenCV releases the GIL while it encodes), so it overlaps
  with the mission instead of adding to it; a frame waits only when the worker is far behind.

Also the pieces both videos draw: the map overlay (trail, path, goal, rocks, samples, home,
rover) and a text panel.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import queue
import tempfile
import threading
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from rover.config import ConfigError

SPEEDUP = 10.0  # video plays this many times faster than the mission ran
FPS = 10.0  # [frames/s] of video
FRAME_INTERVAL = SPEEDUP / FPS  # [s] mission time between video frames
CODECS = (("avc1", "H.264", ".mp4"), ("VP80", "VP8", ".webm"))  # fourcc, name, file suffix: the first that opens

TRAIL = (200, 200, 215)
PATH = (0, 229, 255)
GOAL = (255, 64, 255)
ROCK = (255, 220, 0)
SAMPLE = (255, 154, 46)
HOME = (255, 255, 255)
ROVER = (255, 255, 255)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


class VideoWriter:
    """A video written from RGB frames by a worker thread, in the first codec of :data:`CODECS` that opens.

    ``stem`` is the file's path without its suffix; :attr:`path` is the file written.
    """

    def __init__(self, stem: str | Path, size: tuple[int, int], fps: float = FPS, backlog: int = 64):
        self.size = size  # (width, height)
        self.writer, self.codec, self.path = open_writer(Path(stem), size, fps)
        self.frames = 0
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=backlog)
        self._error: BaseException | None = None
        self._worker = threading.Thread(target=self._encode, name="video-encoder", daemon=True)
        self._worker.start()

    def add(self, rgb: np.ndarray) -> None:
        """Queue one (height, width, 3) uint8 RGB frame (waits only while the backlog is full)."""
        if self._error is not None:
            raise RuntimeError(f"{self.path}: encoding failed: {self._error}")
        if rgb.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"video frame is {rgb.shape}, expected {(self.size[1], self.size[0], 3)}")
        self._queue.put(np.ascontiguousarray(rgb[..., ::-1]))
        self.frames += 1

    def close(self) -> None:
        """Encode what is queued and finish the file."""
        if self._worker.is_alive():
            self._queue.put(None)
            self._worker.join()
        self.writer.release()

    def _encode(self) -> None:
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self.writer.write(frame)
                except cv2.error as exc:
                    self._error = exc


def open_writer(stem: Path, size: tuple[int, int], fps: float) -> tuple[cv2.VideoWriter, str, Path]:
    """(writer, codec name, path) for :func:`video_codec`; ConfigError when it cannot open the file."""
    fourcc, name, suffix = video_codec()
    path = stem.with_name(stem.name + suffix)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    if not writer.isOpened():
        raise ConfigError(f"{path}: cannot open a {name} video writer")
    return writer, name, path


@functools.cache
def video_codec() -> tuple[str, str, str]:
    """(fourcc, name, suffix): the first of :data:`CODECS` this OpenCV build writes, probed once.

    FFmpeg writes its complaints about a missing encoder straight to file descriptor 2, past
    OpenCV's log level, so the probe runs with that descriptor on /dev/null.
    """
    with tempfile.TemporaryDirectory(prefix="rover-codec-") as scratch, _quiet_stderr():
        for fourcc, name, suffix in CODECS:
            probe = cv2.VideoWriter(str(Path(scratch) / f"probe{suffix}"), cv2.VideoWriter_fourcc(*fourcc), FPS,
                                    (64, 64))
            opened = probe.isOpened()
            probe.release()
            if opened:
                return fourcc, name, suffix
    raise ConfigError("this OpenCV build writes none of " + ", ".join(c[1] for c in CODECS))


@contextlib.contextmanager
def _quiet_stderr():
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        cv2.utils.logging.setLogLevel(previous)


def text_panel(lines: Sequence[str | tuple[str, tuple[int, int, int]]], size: tuple[int, int],
               scale: float = 0.55, pitch: int = 26) -> np.ndarray:
    """Lines of text (each a string, or (string, RGB colour)) on a dark (height, width) RGB panel."""
    width, height = size
    panel = np.full((height, width, 3), 24, np.uint8)
    for i, line in enumerate(lines):
        text, colour = (line, (235, 235, 235)) if isinstance(line, str) else line
        cv2.putText(panel, text, (12, 28 + pitch * i), _FONT, scale, colour, 1, cv2.LINE_AA)
    return panel


def map_view(ground_truth: np.ndarray, margin: int = 6) -> tuple[int, int, int]:
    """(x0, y0, side) [m]: the square of the map around the ground truth's navigable cells, plus ``margin``."""
    size = ground_truth.shape[0]
    rows, cols = np.nonzero(ground_truth)
    if rows.size == 0:
        return 0, 0, size
    side = min(size, int(max(np.ptp(rows), np.ptp(cols))) + 1 + 2 * margin)
    x0 = int(np.clip((cols.min() + cols.max() + 1 - side) // 2, 0, size - side))
    y0 = int(np.clip((rows.min() + rows.max() + 1 - side) // 2, 0, size - side))
    return x0, y0, side


def crop_view(north_up: np.ndarray, view: tuple[int, int, int]) -> np.ndarray:
    """The ``view`` square of a north-up map picture (row 0 = the map's top row)."""
    x0, y0, side = view
    size = north_up.shape[0]
    return north_up[size - y0 - side:size - y0, x0:x0 + side]


def draw_map_layers(picture: np.ndarray, view: tuple[int, int, int], *, trail: Iterable[tuple[float, float]] = (),
                    path: Iterable[Sequence[float]] = (), goal: Sequence[float] | None = None,
                    rocks: Iterable[Sequence[float]] = (), samples: Iterable[Sequence] = (),
                    home: Sequence[float] | None = None,
                    rover: tuple[float, float, float] | None = None) -> np.ndarray:
    """Draw the mission's layers in place on a north-up picture of the map square ``view`` (see :func:`map_view`).

    Positions are (x, y) [m]; ``samples`` items may carry a third value, True once collected;
    ``rover`` is (x, y, yaw [deg, CCW from +x]).
    """
    x0, y0, side = view
    scale = picture.shape[0] / side

    def pixel(x: float, y: float) -> tuple[int, int]:
        return int(round((x - x0) * scale)), int(round((y0 + side - y) * scale))

    trail = [pixel(x, y) for x, y in trail]
    if len(trail) > 1:
        cv2.polylines(picture, [np.array(trail, np.int32)], False, TRAIL, 1, cv2.LINE_AA)
    points = [pixel(p[0], p[1]) for p in path]
    if rover is not None and points:
        points.insert(0, pixel(rover[0], rover[1]))
    if len(points) > 1:
        cv2.polylines(picture, [np.array(points, np.int32)], False, PATH, 1, cv2.LINE_AA)
    if goal is not None:
        cv2.circle(picture, pixel(goal[0], goal[1]), max(3, int(1.6 * scale)), GOAL, 1, cv2.LINE_AA)
    for sample in samples:
        collected = len(sample) > 2 and sample[2]
        cv2.circle(picture, pixel(sample[0], sample[1]), max(4, int(2.4 * scale)), SAMPLE,
                   1 if not collected else -1, cv2.LINE_AA)
    for rock in rocks:
        cv2.circle(picture, pixel(rock[0], rock[1]), max(2, int(1.2 * scale)), ROCK, -1, cv2.LINE_AA)
    if home is not None:
        cx, cy = pixel(home[0], home[1])
        half = max(3, int(2 * scale))
        cv2.rectangle(picture, (cx - half, cy - half), (cx + half, cy + half), HOME, 1)
    if rover is not None:
        x, y, yaw = rover
        heading = math.radians(yaw)
        corners = [(3.0, 0.0), (-2.0, 2.0), (-1.0, 0.0), (-2.0, -2.0)]  # [m] forward, left
        outline = [pixel(x + f * math.cos(heading) - s * math.sin(heading),
                         y + f * math.sin(heading) + s * math.cos(heading)) for f, s in corners]
        cv2.fillPoly(picture, [np.array(outline, np.int32)], ROVER, cv2.LINE_AA)
        cv2.polylines(picture, [np.array(outline, np.int32)], True, (0, 0, 0), 1, cv2.LINE_AA)
    return picture


def label(image: np.ndarray, text: str) -> np.ndarray:
    """A small caption in the top-left corner of an RGB image (in place)."""
    cv2.putText(image, text, (6, 16), _FONT, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, (6, 16), _FONT, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return image
