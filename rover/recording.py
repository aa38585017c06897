"""Training-mode recordings (sim-facts §7): a tolerant reader and a faithful writer.

A recording is ``DIR/robot_log.csv`` plus ``DIR/IMG/robocam_<yyyy_MM_dd_HH_mm_ss_fff>.jpg``.
Real logs come from different simulator versions and machines: ';' or ',' separators, CRLF
or CR-only line endings, decimal commas, absolute Windows paths, hand-edited values such
as ``___.01``. The reader therefore treats every bad row as a :class:`SkippedRow` with a
reason and fails only when the dataset as a whole is unusable. The writer produces what
the final simulator writes, flushing each row so that a crash loses nothing.
"""

from __future__ import annotations

import base64
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path, PureWindowsPath

import cv2
import numpy as np

from rover.protocol import IMAGE_SHAPE, Telemetry, encode_telemetry, parse_general_number

log = logging.getLogger(__name__)

CSV_NAME = "robot_log.csv"
IMAGE_DIR = "IMG"
JPEG_QUALITY = 75  # what Unity's EncodeToJPG uses
COLUMNS = ("Path", "SteerAngle", "Throttle", "Brake", "Speed", "X_Position", "Y_Position", "Pitch", "Yaw", "Roll")
_NUMBER_FIELDS = {
    "SteerAngle": "steering_angle", "Throttle": "throttle", "Brake": "brake", "Speed": "speed",
    "X_Position": "x", "Y_Position": "y", "Pitch": "pitch", "Yaw": "yaw", "Roll": "roll",
}
_LINE_BREAK = re.compile(r"\r\n|\r|\n")


class RecordingError(ValueError):
    """The dataset as a whole cannot be used (missing directory, file or header)."""


@dataclass(frozen=True)
class RecordedFrame:
    """One usable csv row. Angles in degrees, positions in metres."""

    row: int  # 1-based line number in robot_log.csv (the header is line 1)
    image_path: Path  # resolved, inside DIR/IMG
    steering_angle: float  # [deg] CCW positive
    throttle: float
    brake: float
    speed: float  # [m/s]
    x: float  # [m] world x (X_Position)
    y: float  # [m] world z (Y_Position)
    pitch: float  # [deg]
    yaw: float  # [deg] CCW from +x
    roll: float  # [deg]


@dataclass(frozen=True)
class SkippedRow:
    """A csv row that could not be used, and why."""

    row: int  # 1-based line number in robot_log.csv
    reason: str


@dataclass
class Recording:
    """What :func:`read_recording` found: usable frames in file order, and skipped rows."""

    directory: Path
    frames: list[RecordedFrame]
    skipped: list[SkippedRow]

    @property
    def rows(self) -> int:
        """Number of data rows in the csv (used + skipped; blank lines are not rows)."""
        return len(self.frames) + len(self.skipped)


def read_recording(directory: str | Path) -> Recording:
    """Read ``directory/robot_log.csv``; bad rows become :class:`SkippedRow`, never an exception.

    Columns are matched by header name, so reordered or extra columns work. Each image is
    looked up by its file name inside ``directory/IMG`` whatever path the row gives.
    Raises RecordingError when the directory, the csv or a usable header is missing.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(f"{directory}: recording directory not found")
    csv_path = directory / CSV_NAME
    if not csv_path.is_file():
        raise RecordingError(f"{directory}: no {CSV_NAME} in it")
    raw = csv_path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    lines = _LINE_BREAK.split(text)
    separator, field_count, columns = _parse_header(lines[0], csv_path)
    image_dir = (directory / IMAGE_DIR).resolve()
    frames, skipped = [], []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            frames.append(_parse_row(number, line.split(separator), field_count, columns, image_dir))
        except ValueError as exc:
            skipped.append(SkippedRow(number, str(exc)))
    if skipped:
        log.info("%s: %d of %d rows skipped", csv_path, len(skipped), len(frames) + len(skipped))
    return Recording(directory=directory, frames=frames, skipped=skipped)


def _parse_header(line: str, csv_path: Path) -> tuple[str, int, dict[str, int]]:
    """The separator (';' preferred, ',' for old logs), the field count and each column's index."""
    separator = ";" if ";" in line else "," if "," in line else None
    if separator is None:
        raise RecordingError(f"{csv_path}: no usable header (expected {';'.join(COLUMNS)})")
    names = [name.strip().strip('"') for name in line.split(separator)]
    columns = {name: index for index, name in enumerate(names) if name in COLUMNS}
    missing = [name for name in COLUMNS if name not in columns]
    if missing:
        raise RecordingError(f"{csv_path}: header lacks column(s) {', '.join(missing)}")
    return separator, len(names), columns


def _parse_row(number: int, fields: list[str], field_count: int, columns: dict[str, int],
               image_dir: Path) -> RecordedFrame:
    if len(fields) != field_count:
        raise ValueError(f"expected {field_count} fields, got {len(fields)}")
    values = {}
    for column, attribute in _NUMBER_FIELDS.items():
        try:
            values[attribute] = parse_general_number(fields[columns[column]])
        except ValueError as exc:
            raise ValueError(f"{column}: {exc}") from None
    name = PureWindowsPath(fields[columns["Path"]].strip().strip('"')).name
    if name in ("", ".", ".."):
        raise ValueError(f"Path: no image file name in {fields[columns['Path']]!r}")
    image_path = image_dir / name
    if not image_path.is_file():
        raise ValueError(f"image not found: {name}")
    return RecordedFrame(row=number, image_path=image_path, **values)


def format_general(value: float) -> str:
    """Write a float like .NET's ``float.ToString()`` (``0``, ``2.093137E-07``), but exactly.

    Python's shortest round-trip repr is used for the digits, so reading back gives the
    same float; '.' is the decimal point whatever the locale.
    """
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"refusing to record non-finite value {value}")
    text = repr(value)
    if text.endswith(".0"):
        text = text[:-2]
    return text.replace("e", "E")


class RecordingWriter:
    """Write frames in the training-mode format into ``directory``.

    Refuses a non-empty directory unless ``force``; with ``force`` it overwrites
    robot_log.csv and same-named images but deletes nothing (images of an earlier
    recording stay in IMG/, unreferenced). Rows name their image ``IMG/<file>``, relative to
    the directory, so whatever characters its path holds (';', a line break) the csv stays
    readable and the recording can move. A directory that cannot be made or written
    (a name too long, a NUL byte, no permission) is a RecordingError naming it.

    Example usage::

        with RecordingWriter("run1") as writer:
            writer.write(telemetry, datetime.now())
    """

    def __init__(self, directory: str | Path, force: bool = False):
        try:
            self.directory = Path(directory).resolve()
            if self.directory.exists():
                if not self.directory.is_dir():
                    raise RecordingError(f"{self.directory}: exists and is not a directory")
                if not force and any(self.directory.iterdir()):
                    raise RecordingError(f"{self.directory}: directory is not empty (use --force to write into it)")
            self.image_dir = self.directory / IMAGE_DIR
            self.image_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(self.directory / CSV_NAME, "w", encoding="utf-8", newline="")
        except (OSError, ValueError) as exc:
            if isinstance(exc, RecordingError):
                raise
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise RecordingError(f"{str(directory)[:200]!r}: cannot write a recording there: {reason}") from None
        self._csv.write(";".join(COLUMNS) + "\n")
        self._csv.flush()
        self._used_names: set[str] = set()
        self.frames = 0

    def write(self, telemetry: Telemetry, timestamp: datetime, jpeg: bytes | None = None) -> Path:
        """Store one frame and return its image path.

        ``jpeg`` is the simulator's raw JPEG for this frame when available (no re-encoding);
        otherwise ``telemetry.image`` (RGB uint8) is encoded at quality 75. ``timestamp``
        names the image; frames within one millisecond get the next free millisecond.
        """
        if self._csv.closed:
            raise ValueError("recording is closed")
        numbers = [format_general(getattr(telemetry, attribute)) for attribute in _NUMBER_FIELDS.values()]
        if jpeg is None:
            jpeg = _encode_jpeg(telemetry.image)
        image_path = self.image_dir / self._unique_name(timestamp)
        image_path.write_bytes(jpeg)
        self._csv.write(";".join([f"{IMAGE_DIR}/{image_path.name}", *numbers]) + "\n")
        self._csv.flush()
        self.frames += 1
        return image_path

    def _unique_name(self, timestamp: datetime) -> str:
        while True:
            name = f"robocam_{timestamp:%Y_%m_%d_%H_%M_%S}_{timestamp.microsecond // 1000:03d}.jpg"
            if name not in self._used_names:
                self._used_names.add(name)
                return name
            timestamp += timedelta(milliseconds=1)

    def close(self) -> None:
        """Close the csv; safe to call twice."""
        self._csv.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _encode_jpeg(image: np.ndarray) -> bytes:
    if image.shape != IMAGE_SHAPE or image.dtype != np.uint8:
        raise ValueError(f"expected a {IMAGE_SHAPE} uint8 RGB image, got {image.shape} {image.dtype}")
    ok, buffer = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buffer.tobytes()


def frame_telemetry(frame: RecordedFrame, jpeg: bytes, samples: Sequence[tuple[float, float]] = (),
                    culture: str = "en") -> dict[str, str]:
    """The telemetry message the simulator would have sent for a recorded frame (for replays and tests)."""
    return encode_telemetry(
        steering_angle=frame.steering_angle, throttle=frame.throttle, brake=frame.brake, speed=frame.speed,
        x=frame.x, y=frame.y, pitch=frame.pitch, yaw=frame.yaw, roll=frame.roll, near_sample=False,
        picking_up=False, samples=samples, image=base64.b64encode(jpeg).decode("ascii"), culture=culture)
