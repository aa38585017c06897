"""The simulator's wire codec: telemetry parsing and command encoding, no I/O.

The Unity simulator sends every value as a .NET "N4" string in the machine's culture
(``99.6700``, ``99,6700``, ``1,234.5678``, ``-0.0000``) and silently drops any reply whose
values are not strings it can parse, which stalls the rover for good. Everything that
crosses the socket therefore goes through this module.
"""

from __future__ import annotations

import binascii
import functools
import math
import numbers
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybase64
import simplejpeg

IMAGE_SHAPE = (160, 320, 3)  # rows, cols, RGB
MAX_ABS_VALUE = 1.0e6  # anything larger in telemetry is garbage, not a pose
MAX_IMAGE_BYTES = 2_000_000

TELEMETRY_FIELDS = (
    "steering_angle", "throttle", "brake", "speed", "position", "pitch", "yaw", "roll",
    "near_sample", "picking_up", "sample_count", "samples_x", "samples_y", "image",
)


class TelemetryError(ValueError):
    """A telemetry message that cannot be used; ``field`` names the culprit."""

    def __init__(self, field_name: str, reason: str):
        super().__init__(f"telemetry field {field_name!r}: {reason}")
        self.field = field_name
        self.reason = reason


@dataclass(frozen=True)
class Telemetry:
    """One parsed telemetry message. Angles in degrees, positions in metres (world x, z)."""

    steering_angle: float  # [deg] CCW positive, as echoed by the simulator
    throttle: float
    brake: float
    speed: float  # [m/s] signed, 0 below 0.01
    x: float  # [m] world x
    y: float  # [m] world z (telemetry calls it y)
    pitch: float  # [deg] 0..360, nose down small positive
    yaw: float  # [deg] CCW from +x
    roll: float  # [deg] 0..360
    near_sample: bool
    picking_up: bool
    sample_count: int
    samples_x: tuple[float, ...]
    samples_y: tuple[float, ...]
    image: np.ndarray = field(repr=False)  # (160, 320, 3) uint8 RGB
    time: float | None = None  # [s] simulated clock, sent only by the headless simulator
    culture: str = "en"  # "de" when the simulator writes decimal commas; replies must match


@dataclass(frozen=True)
class Command:
    """What the controller tells the rover. ``pickup`` replaces the drive command."""

    throttle: float = 0.0
    brake: float = 0.0
    steer: float = 0.0  # [deg] CCW positive, the simulator clamps to +-15
    pickup: bool = False


SAFE_COMMAND = Command(throttle=0.0, brake=1.0, steer=0.0)

MAX_NUMBER_LENGTH = 64  # characters; N4 of MAX_ABS_VALUE is 14
# An integer part either plain or grouped in threes, then an optional decimal separator that
# differs from the group separator. The plain form is tried first, so a lone separator is a
# decimal point ("1,234" is 1.234); see parse_number.
_CULTURE_NUMBER = re.compile(
    r"(?P<sign>[+-]?)"
    r"(?:(?P<plain>\d*)|(?P<grouped>\d{1,3}(?P<group>[,.'\u00a0\u202f ])\d{3}(?:(?P=group)\d{3})*))"
    r"(?:(?!(?P=group))(?P<decimal>[.,])(?P<fraction>\d*))?"
    r"(?P<exponent>[eE][+-]?\d+)?",
    re.ASCII,
)


# The forms the simulator actually sends (N4 below 1000, N2, and the flags' and counts' bare
# integers): parsed by float() directly, skipping the culture regex (which reads them alike);
# everything else takes the general path.
_PLAIN_DECIMAL = re.compile(r"[+-]?\d+(?:\.\d+)?", re.ASCII)


def parse_number(text: str) -> float:
    """Parse a .NET-formatted number ("N4", "N2") in any culture; raise ValueError otherwise.

    Accepts ``99.6700``, ``99,6700``, ``1,234.5678``, ``1.234,5678``, ``-0.0000``, and group
    separators that are spaces or apostrophes. Groups must be well formed (``1,2,3`` is an
    error). A lone separator is always the decimal point: ``1,234`` is 1.234, because N4
    and N2 always write decimals, so an en-culture 1234 arrives as ``1,234.0000`` while a
    de-culture 1.234 arrives as ``1,2340``. NaN, infinities and values beyond
    MAX_ABS_VALUE are errors.
    """
    if not isinstance(text, str):
        raise ValueError(f"expected a string, got {type(text).__name__}")
    if len(text) > MAX_NUMBER_LENGTH:
        raise ValueError(f"number too long ({len(text)} characters)")
    if _PLAIN_DECIMAL.fullmatch(text):
        value = float(text)
        if abs(value) > MAX_ABS_VALUE:
            raise ValueError(f"number out of range {text!r}")
        return value
    s = text.strip().replace("\u2212", "-")
    if not s:
        raise ValueError("empty number")
    match = _CULTURE_NUMBER.fullmatch(s)
    if match is None:
        raise ValueError(f"malformed number {text!r}")
    integer = match["plain"] if match["plain"] is not None else match["grouped"].replace(match["group"], "")
    fraction = match["fraction"] or ""
    if not integer and not fraction:
        raise ValueError(f"malformed number {text!r}")
    value = float(f"{match['sign']}{integer or '0'}.{fraction or '0'}{match['exponent'] or ''}")
    if not math.isfinite(value) or abs(value) > MAX_ABS_VALUE:
        raise ValueError(f"number out of range {text!r}")
    return value


_GENERAL_FORMAT = re.compile(r"[+-]?(\d+([.,]\d*)?|[.,]\d+)([eE][+-]?\d+)?", re.ASCII)


def parse_general_number(text: str) -> float:
    """Parse a .NET general-format float (``float.ToString()``) in any culture.

    That is what training-mode recordings hold: ``0``, ``99.66999``, ``2.093137E-07``, or
    with a decimal comma ``0,2``. It has no group separators, so a comma is always the
    decimal point. Raise ValueError for anything else (empty, ``___.01``, NaN, infinity).
    """
    if not isinstance(text, str):
        raise ValueError(f"expected a string, got {type(text).__name__}")
    s = text.strip()
    if not s:
        raise ValueError("empty number")
    if not _GENERAL_FORMAT.fullmatch(s):
        raise ValueError(f"malformed number {text!r}")
    value = float(s.replace(",", "."))
    if not math.isfinite(value) or abs(value) > MAX_ABS_VALUE:
        raise ValueError(f"number out of range {text!r}")
    return value


def format_n4(value: float, culture: str = "en") -> str:
    """Format like .NET ``ToString("N4")``: group separators, four decimals."""
    return _format_fixed(value, 4, culture)


def format_n2(value: float, culture: str = "en") -> str:
    """Format like .NET ``ToString("N2")``."""
    return _format_fixed(value, 2, culture)


def _format_fixed(value: float, decimals: int, culture: str) -> str:
    text = f"{value:,.{decimals}f}"
    if culture == "de":
        text = text.replace(",", "\x00").replace(".", ",").replace("\x00", ".")
    elif culture != "en":
        raise ValueError(f"unknown culture {culture!r} (expected 'en' or 'de')")
    return text


def _number(data: dict, name: str) -> float:
    if name not in data:
        raise TelemetryError(name, "missing")
    try:
        return parse_number(data[name])
    except ValueError as exc:
        raise TelemetryError(name, str(exc)) from None


def _flag(data: dict, name: str) -> bool:
    value = _number(data, name)
    if value not in (0.0, 1.0):
        raise TelemetryError(name, f"expected 0 or 1, got {data[name]!r}")
    return value == 1.0


def _number_list(data: dict, name: str) -> tuple[float, ...]:
    raw = data.get(name)
    if not isinstance(raw, str):
        raise TelemetryError(name, "missing" if raw is None else f"expected a string, got {type(raw).__name__}")
    try:
        return _parse_number_list(raw)
    except ValueError as exc:
        raise TelemetryError(name, str(exc)) from None


@functools.lru_cache(maxsize=16)
def _parse_number_list(raw: str) -> tuple[float, ...]:
    """';'-separated numbers; ValueError naming the problem. Cached: the sample positions arrive
    unchanged in every telemetry until a sample is picked up (12 numbers, 15 us a frame)."""
    if not raw.strip():
        return ()
    parts = raw.split(";")
    if len(parts) > 1000:
        raise ValueError("too many entries")
    return tuple(parse_number(p) for p in parts)


def position_culture(position: str) -> str:
    """The simulator's culture, read off its ``position`` field: "de" when the decimal mark is a comma.

    The simulator parses our replies with float.Parse in that same culture, where "0.2000"
    would read as 2000; see :func:`encode_command`.
    """
    return "de" if position.rfind(",") > position.rfind(".") else "en"


def _position(data: dict) -> tuple[float, float]:
    raw = data.get("position")
    if not isinstance(raw, str):
        raise TelemetryError("position", "missing" if raw is None else f"expected a string, got {type(raw).__name__}")
    parts = raw.split(";")
    if len(parts) != 2:
        raise TelemetryError("position", f"expected 'x;z', got {raw[:40]!r}")
    try:
        return parse_number(parts[0]), parse_number(parts[1])
    except ValueError as exc:
        raise TelemetryError("position", str(exc)) from None


def decode_image(text: object) -> np.ndarray:
    """Decode the base64 JPEG of a telemetry ``image`` field into an RGB uint8 array."""
    if not isinstance(text, str) or not text:
        raise TelemetryError("image", "missing or empty")
    if len(text) > MAX_IMAGE_BYTES * 4 // 3 + 4:
        raise TelemetryError("image", "too large")
    try:
        raw = pybase64.b64decode(text, validate=True)  # SIMD: 1 us instead of the standard library's 30
    except (binascii.Error, ValueError):
        raise TelemetryError("image", "invalid base64") from None
    if not raw.startswith(b"\xff\xd8"):
        raise TelemetryError("image", "not a JPEG (no start-of-image marker)")
    try:
        return decode_jpeg(raw)
    except ValueError as exc:
        raise TelemetryError("image", str(exc)) from None


def decode_jpeg(raw: bytes) -> np.ndarray:
    """A 320x160 JPEG as RGB uint8 (160, 320, 3); ValueError saying why not otherwise.

    libjpeg-turbo through simplejpeg, in 0.12 ms instead of cv2.imdecode's 0.25 ms a frame here.
    Its chroma is upsampled by pixel replication instead of cv2's interpolation ("fancy" upsampling),
    10% less decoding time; it changes 7% of the channel values (mean 0.1 levels), at colour edges
    only, and the Udacity dataset's replay figures not at all. The size is checked from the header,
    before decoding; a truncated or corrupt stream is an error, not a grey-filled frame.
    """
    try:
        height, width, _, _ = simplejpeg.decode_jpeg_header(raw)
    except ValueError:
        raise ValueError("not a decodable JPEG") from None
    if (height, width) != IMAGE_SHAPE[:2]:
        raise ValueError(f"expected 320x160, got {width}x{height}")
    try:
        return simplejpeg.decode_jpeg(raw, colorspace="RGB", fastupsample=True)
    except ValueError as exc:
        raise ValueError(f"not a decodable JPEG ({exc})") from None


def parse_telemetry(data: object) -> Telemetry:
    """Turn a telemetry payload into a :class:`Telemetry`; raise TelemetryError naming the bad field."""
    if not isinstance(data, dict):
        raise TelemetryError("<payload>", f"expected an object, got {type(data).__name__}")
    x, y = _position(data)
    samples_x = _number_list(data, "samples_x")
    samples_y = _number_list(data, "samples_y")
    if len(samples_x) != len(samples_y):
        raise TelemetryError("samples_y", f"{len(samples_y)} values for {len(samples_x)} samples_x")
    sample_count = _number(data, "sample_count")
    if sample_count != int(sample_count) or sample_count < 0:
        raise TelemetryError("sample_count", f"expected a count, got {data['sample_count']!r}")
    angles = {}
    for name in ("pitch", "yaw", "roll"):
        value = _number(data, name)
        if not -360.0 <= value <= 720.0:
            raise TelemetryError(name, f"angle out of range: {value}")
        angles[name] = value % 360.0
    clock = None
    if "time" in data:
        clock = _number(data, "time")
        if clock < 0:
            raise TelemetryError("time", f"negative clock {clock}")
    return Telemetry(
        steering_angle=_number(data, "steering_angle"),
        throttle=_number(data, "throttle"),
        brake=_number(data, "brake"),
        speed=_number(data, "speed"),
        x=x,
        y=y,
        near_sample=_flag(data, "near_sample"),
        picking_up=_flag(data, "picking_up"),
        sample_count=int(sample_count),
        samples_x=samples_x,
        samples_y=samples_y,
        image=decode_image(data.get("image")),
        time=clock,
        culture=position_culture(data["position"]),
        **angles,
    )


def encode_telemetry(*, steering_angle: float, throttle: float, brake: float, speed: float, x: float, y: float,
                     pitch: float, yaw: float, roll: float, near_sample: bool, picking_up: bool,
                     samples: Sequence[tuple[float, float]], image: str, time: float | None = None,
                     culture: str = "en") -> dict[str, str]:
    """The telemetry wire dict the simulator writes (sim-facts §5): the inverse of :func:`parse_telemetry`.

    N4 numbers and N2 sample positions in ``culture``, positions and samples joined by ';', keys
    in the simulator's order; ``image`` is the base64 JPEG; ``time`` is the headless simulator's
    extra clock field, left out when None.
    """
    payload = {
        "steering_angle": format_n4(steering_angle, culture),
        "throttle": format_n4(throttle, culture),
        "brake": format_n4(brake, culture),
        "speed": format_n4(speed, culture),
        "position": f"{format_n4(x, culture)};{format_n4(y, culture)}",
        "pitch": format_n4(pitch, culture),
        "yaw": format_n4(yaw, culture),
        "roll": format_n4(roll, culture),
        "near_sample": "1" if near_sample else "0",
        "picking_up": "1" if picking_up else "0",
        "sample_count": str(len(samples)),
        "samples_x": ";".join(format_n2(sx, culture) for sx, _ in samples),
        "samples_y": ";".join(format_n2(sy, culture) for _, sy in samples),
        "image": image,
    }
    if time is not None:
        payload["time"] = format_n4(time, culture)
    return payload


def _command_number(name: str, value: float, culture: str) -> str:
    if type(value) is not float:  # what the decision sends; anything else is checked (an ABC check costs ~1 us)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise ValueError(f"command {name}: expected a number, got {type(value).__name__}")
        value = float(value)
    if not math.isfinite(value) or abs(value) > MAX_ABS_VALUE:
        raise ValueError(f"command {name}: refusing to send {value} (non-finite or beyond {MAX_ABS_VALUE:g})")
    text = f"{value:.4f}"
    return text.replace(".", ",") if culture == "de" else text


def encode_command(command: Command, inset1: str = "", inset2: str = "",
                   culture: str = "en") -> tuple[str, dict[str, str]]:
    """Return the (event, payload) the simulator accepts for ``command``; all values are strings.

    Numbers are written with the decimal mark of the simulator's ``culture`` ("en" or "de"),
    since it parses them with float.Parse in its own culture.

    Raises ValueError instead of producing a reply the simulator would choke on (a
    non-finite or huge number, a non-string inset); the caller then sends SAFE_COMMAND.
    Insets are expected to come from a base64 encoder, so their content is not re-checked.
    """
    if culture not in ("en", "de"):
        raise ValueError(f"unknown culture {culture!r} (expected 'en' or 'de')")
    if command.pickup:
        return "pickup", {}
    for name, inset in (("inset_image1", inset1), ("inset_image2", inset2)):
        if not isinstance(inset, str):
            raise ValueError(f"command {name}: expected a base64 string, got {type(inset).__name__}")
    return "data", {
        "throttle": _command_number("throttle", command.throttle, culture),
        "brake": _command_number("brake", command.brake, culture),
        "steering_angle": _command_number("steering_angle", command.steer, culture),
        "inset_image1": inset1,
        "inset_image2": inset2,
    }
