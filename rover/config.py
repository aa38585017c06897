"""Typed configuration: frozen dataclasses with shipped defaults, overlaid from a TOML file.

Every section is a dataclass whose field defaults are the shipped configuration; a user's
TOML file overrides any subset. Unknown keys, wrong types and impossible values raise
:class:`ConfigError` naming the key (and the file), so a typo never silently falls back.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """A configuration problem; the message names the key and, when known, the file."""


def _check_range(key: str, low: tuple, high: tuple) -> None:
    if any(lo > hi for lo, hi in zip(low, high)):
        raise ConfigError(f"{key}_low {list(low)} exceeds {key}_high {list(high)} in some channel")
    if any(not 0 <= v <= 255 for v in (*low, *high)):
        raise ConfigError(f"{key}_low/{key}_high: channel values must be within 0..255")


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 4567
    status_interval: float = 1.0  # [s] wall time between status lines
    warning_interval: float = 5.0  # [s] rate limit of bad-telemetry warnings

    def __post_init__(self):
        _require(0 < self.port < 65536, f"server.port: {self.port} is not a TCP port")
        _require(self.status_interval > 0, "server.status_interval must be positive")
        _require(self.warning_interval >= 0, "server.warning_interval must not be negative")


@dataclass(frozen=True)
class PerceptionConfig:
    # Colour thresholds, inclusive, in RGB channel order (the seed writeup's BGR values reordered).
    terrain_low: tuple[int, int, int] = (100, 100, 100)
    terrain_high: tuple[int, int, int] = (255, 255, 255)
    rock_low: tuple[int, int, int] = (80, 80, 0)
    rock_high: tuple[int, int, int] = (255, 255, 60)
    # Perspective calibration: image points of a 1 m grid square and the map scale.
    source_points: tuple[tuple[float, float], ...] = ((14, 140), (301, 140), (200, 96), (118, 96))
    grid_square_px: float = 10.0  # [px] size of 1 m in the warped image
    bottom_offset_px: float = 6.0  # [px] warped image rows between image bottom and grid square

    def __post_init__(self):
        _check_range("perception.terrain", self.terrain_low, self.terrain_high)
        _check_range("perception.rock", self.rock_low, self.rock_high)
        _require(len(self.source_points) == 4, "perception.source_points needs exactly 4 points")
        _require(self.grid_square_px > 0, "perception.grid_square_px must be positive")


@dataclass(frozen=True)
class MappingConfig:
    world_size: int = 200  # [m] the world map is world_size x world_size cells of 1 m

    def __post_init__(self):
        _require(self.world_size > 0, "mapping.world_size must be positive")


@dataclass(frozen=True)
class DecisionConfig:
    throttle: float = 0.2  # throttle while accelerating
    brake: float = 10.0  # brake applied to stop
    max_speed: float = 2.0  # [m/s]
    stop_forward: int = 50  # navigable pixels below which the rover stops
    go_forward: int = 500  # navigable pixels above which it drives again
    beam_width: float = 10.0  # [deg] narrowest navigable region worth steering into
    blocked_time: float = 10.0  # [s] at speed < 0.05 with throttle before "blocked"

    def __post_init__(self):
        _require(self.max_speed > 0, f"decision.max_speed must be positive, got {self.max_speed}")
        _require(self.throttle >= 0, "decision.throttle must not be negative")
        _require(self.brake >= 0, "decision.brake must not be negative")
        _require(self.stop_forward <= self.go_forward, "decision.stop_forward exceeds decision.go_forward")
        _require(self.beam_width > 0, "decision.beam_width must be positive")
        _require(self.blocked_time > 0, "decision.blocked_time must be positive")


@dataclass(frozen=True)
class Config:
    server: ServerConfig = field(default_factory=ServerConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    decision: DecisionConfig = field(default_factory=DecisionConfig)


def _coerce(value, hint, key: str):
    """Check ``value`` (from TOML) against a field's type hint, converting lists to tuples."""
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ConfigError(f"{key}: expected a {hint.__name__}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(value, args[0], key)
    raise ConfigError(f"{key}: unsupported field type {hint!r}")


def _build_section(cls, table: dict, section: str):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"unknown key {section}.{unknown[0]} (known: {', '.join(sorted(names))})")
    values = {name: _coerce(value, hints[name], f"{section}.{name}") for name, value in table.items()}
    try:
        return dataclasses.replace(cls(), **values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{section}: {exc}") from None


def config_from_dict(data: dict) -> Config:
    """Overlay a parsed TOML document on the shipped defaults."""
    sections = {f.name: f for f in dataclasses.fields(Config)}
    unknown = sorted(set(data) - set(sections))
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] (known: {', '.join(sections)})")
    built = {}
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{name}: expected a table [{name}], got {table!r}")
        built[name] = _build_section(typing.get_type_hints(Config)[name], table, name)
    return dataclasses.replace(Config(), **built)


def load_config(path: str | Path | None = None) -> Config:
    """The shipped defaults, overlaid with the TOML file at ``path`` when given."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):  # TOML basic strings must escape quotes, backslashes and control characters
        return '"' + "".join(f"\\u{ord(c):04x}" if c in '"\\\x7f' or (c < " " and c != "\t") else c
                             for c in value) + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def config_to_toml(config: Config) -> str:
    """Render the effective configuration as a TOML document that loads back equal."""
    lines = []
    for section in dataclasses.fields(config):
        lines.append(f"[{section.name}]")
        for f in dataclasses.fields(getattr(config, section.name)):
            lines.append(f"{f.name} = {_toml_value(getattr(getattr(config, section.name), f.name))}")
        lines.append("")
    return "\n".join(lines)
