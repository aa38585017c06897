"""How far the simulator's drive laws are from Unity's, measured on real training-mode recordings.

From each usable logged state the logged commands run through :func:`rover.sim.dynamics.transition`
for one second on the Unity world the recordings were driven in (:func:`recorded_world`: its terrain
heights, so the wall feet's slopes, its walls and boulders), and the simulated speed and yaw are
compared with the logged ones. Beside that, the drive laws are fitted straight from the recording
(finite differences between frames, gravity's pull along the terrain taken out), so a table can show
our laws next to what the recording says.

Usage: ``python -m rover.sim.compare_dynamics [RECORDING ...]`` prints one row per recording;
:func:`dynamics_figures` gives the figures to benchmarks/sim_vs_real.py.

Time base. Recorded poses advance in whole 0.02 s physics steps (sim-facts §10) while the file-name
timestamps are wall-clock times with a few ms of jitter. Between two frames where the rover moves
(mean |speed| >= ``TIMING_SPEED``) the step count is the whole number that explains the distance
covered at the logged speeds; elsewhere it is counted from the timestamps at the clock phase that
the moving frames nearby show (:func:`frame_steps`).

Rows are first re-paired (:func:`frame_aligned`): Unity logs a frame's speed one frame late, beside
the command its physics just used, so after the re-pairing row m holds the speed at its pose and the
command that moved the rover on to pose m + 1; a rollout holds each row's command until the next.

Each window's class, from the commands of the rows it holds, first match:

- ``braking``: some row has brake > 0 while its logged |speed| >= ``MOVING_SPEED``;
- ``turn_in_place``: the simulator's turn-in-place condition holds at the first row (steer != 0,
  throttle = brake = 0 and speed^2 < 0.1, or a turn in place already running from earlier rows);
- ``steering``: some row has steer != 0 while its logged |speed| >= ``MOVING_SPEED``;
- ``accelerating``: some row has throttle != 0 (either sign: reverse is here too);
- ``coasting``: no throttle, brake or steer, and the rover moves at the start.

A window at rest with no command is ``at_rest`` and left out. Windows are also left out, and
counted by reason, when they cross a corrupt or unreadable row (``take_boundary``: ancabilloni's
log holds a header line where a second take was appended), a duplicate timestamp, a time gap or a
step back in time, a ``pose_jump`` (a position or yaw change no drive explains: a teleport, or a
collision that spins the rover, as on mnbf9rca's wall climbs), a row with an
implausible field, or ground that is not flat (logged pitch or roll beyond ``MAX_TILT``: the Unity
floor is flat but for the wall feet, so a rover tilted that far is climbing a wall or a rock, which is
contact more than a drive law),
and when less than a second of clean log follows (``end_of_log``).
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import sys
from collections import Counter
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from rover.recording import read_recording
from rover.sim.bench import data_defaults, real_recordings
from rover.sim.dynamics import (BodyState, Control, Rock, SimParams, bicycle_yaw_rate, brake_deceleration,
                                brake_target, origin_speed, reported_speed, settle, slope_acceleration, transition)
from rover.sim.world import World, unity_world

log = logging.getLogger(__name__)

CLASSES = ("accelerating", "coasting", "braking", "turn_in_place", "steering")
HORIZON = 1.0  # [s] rollout length
HORIZON_TOLERANCE = 0.1  # [s] the window's last frame lies this close to HORIZON
MOVING_SPEED = 0.3  # [m/s] |speed| from which the rover counts as moving (turn in place starts below 0.316)
TIMING_SPEED = 0.5  # [m/s] mean |speed| from which displacement fixes an interval's step count
MAX_GAP = 0.25  # [s] longer frame intervals are time gaps
MAX_TILT = 3.0  # [deg] |pitch| or |roll| beyond this: not on flat floor
JUMP_SLACK = 0.05  # [m] distance beyond what the logged speeds explain that makes a pose jump
JUMP_YAW_RATE = 90.0  # [deg/s] yaw change faster than this (2x turn in place) makes a pose jump
PHASE_WINDOW = 30  # [intervals] either side, to find the clock phase from
BRAKE_RUN = 0.2  # [s] shortest run of brake-1 frames that the deceleration at brake 1 is measured on
PICKUP_FREEZE = 5.0  # [s] a pose exactly still this long beside a spawn point is a pickup (sample_rocks)


@dataclass(frozen=True)
class Log:
    """A recording's usable rows as arrays, in file order. Angles in degrees, pitch/roll signed."""

    name: str
    t: np.ndarray  # [s] from the image file names, relative to the first row
    row: np.ndarray  # csv line numbers
    steer: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    speed: np.ndarray
    x: np.ndarray
    z: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    unreadable_rows: tuple[int, ...]  # csv line numbers read_recording skipped

    def __len__(self) -> int:
        return len(self.t)


def frame_time(image_name: str) -> float:
    """[s] POSIX time of ``robocam_yyyy_MM_dd_HH_mm_ss_fff.jpg`` (local time, read as UTC)."""
    stem = image_name.rsplit(".", 1)[0]
    if not stem.startswith("robocam_"):
        raise ValueError(f"not a robocam image name: {image_name}")
    stamp = datetime.strptime(stem[len("robocam_"):], "%Y_%m_%d_%H_%M_%S_%f")
    return (stamp - datetime(1970, 1, 1)).total_seconds()


def signed_angle(angle: np.ndarray) -> np.ndarray:
    """Degrees 0..360 to -180..180."""
    return (np.asarray(angle, np.float64) + 180.0) % 360.0 - 180.0


def load_log(directory: Path) -> Log:
    """Read a recording; rows whose image name carries no timestamp count as unreadable."""
    recording = read_recording(directory)
    unreadable = [skipped.row for skipped in recording.skipped]
    frames, times = [], []
    for frame in recording.frames:
        try:
            times.append(frame_time(frame.image_path.name))
        except ValueError:
            unreadable.append(frame.row)
            continue
        frames.append(frame)
    t = np.asarray(times, np.float64)

    def column(attribute: str) -> np.ndarray:
        return np.asarray([getattr(frame, attribute) for frame in frames], np.float64)

    return Log(name=Path(directory).name, t=t - (t[0] if len(t) else 0.0),
               row=np.asarray([frame.row for frame in frames], np.int64),
               steer=column("steering_angle"), throttle=column("throttle"), brake=column("brake"),
               speed=column("speed"), x=column("x"), z=column("y"), yaw=column("yaw"),
               pitch=signed_angle(column("pitch")), roll=signed_angle(column("roll")),
               unreadable_rows=tuple(sorted(unreadable)))


def frame_aligned(log: Log) -> Log:
    """The log with each pose paired with the speed at that pose and the command that moves it on.

    Unity's frame (RoverController, IRobotController): the physics steps use the command the previous
    frame stored; then Update logs the pose they produced, that stored command, and the speed the
    previous Update computed, and only then updates the speed. So row m + 1 holds the speed at row m's
    pose and the command that moved the rover from pose m to pose m + 1 exactly so when every frame
    is logged. Most rows are not: a row is logged once 0.04 s of game time has passed, and the recordings'
    intervals (0.033 / 0.067 s on Chesterfun and ancabilloni, 0.067 on rimoune, 0.05 on mnbf9rca, 0.06-0.11
    on hmirzaei) hold one to five rendered frames. Then row m + 1's speed is the one after the frame before
    it, some steps past pose m, and its command acted in the last frame's steps only; the earlier frames'
    commands are unseen. The file-name timestamps do not say where those frames fall (Chesterfun logs
    0.033 s intervals, shorter than the 0.04 s record period): putting the speed half an interval past
    pose m, the last half-interval's steps under row m + 1's command and the rest under row m's or m + 1's,
    left the braking rollouts no better on 1c03efc's laws (worst recording median / p90 0.089 / 0.221
    and 0.094 / 0.304 against 0.086 / 0.212; re-fitting brake gain 3.59 / 4.5 x lag 0 / 0.03 / 0.06 s
    found nothing better), so the rows keep this pairing.
    """
    shift = dict(speed=log.speed[1:], steer=log.steer[1:], throttle=log.throttle[1:], brake=log.brake[1:])
    return replace(log, t=log.t[:-1], row=log.row[:-1], x=log.x[:-1], z=log.z[:-1], yaw=log.yaw[:-1],
                   pitch=log.pitch[:-1], roll=log.roll[:-1], **shift)


def row_faults(log: Log, params: SimParams) -> np.ndarray:
    """Per row: '' or 'corrupt_field' (a value no simulator writes) or 'off_floor' (tilted)."""
    values = np.stack([log.steer, log.throttle, log.brake, log.speed, log.x, log.z, log.yaw, log.pitch, log.roll])
    corrupt = (~np.isfinite(values).all(axis=0) | (np.abs(log.steer) > params.max_steer + 0.01)
               | (np.abs(log.throttle) > 1.01) | (log.brake < 0) | (log.brake > 1.01)
               | (np.abs(log.speed) > params.max_forward_speed + 0.5)
               | (log.yaw < 0) | (log.yaw > 360))
    tilted = (np.abs(log.pitch) > MAX_TILT) | (np.abs(log.roll) > MAX_TILT)
    return np.where(corrupt, "corrupt_field", np.where(tilted, "off_floor", ""))


def interval_faults(log: Log) -> np.ndarray:
    """Per interval m -> m + 1: '' or why the log jumps there."""
    dt = np.diff(log.t)
    moved = np.hypot(np.diff(log.x), np.diff(log.z))
    fastest = np.maximum(np.abs(log.speed[1:]), np.abs(log.speed[:-1]))
    turned = np.abs(signed_angle(np.diff(log.yaw)))
    unreadable = np.asarray(log.unreadable_rows, np.int64)
    crosses = np.searchsorted(unreadable, log.row[1:]) > np.searchsorted(unreadable, log.row[:-1])
    faults = np.full(len(dt), "", dtype=object)
    faults[turned > JUMP_YAW_RATE * np.maximum(dt, 0.02) + 1.0] = "pose_jump"
    faults[moved > (fastest + 1.0) * np.maximum(dt, 0.02) + JUMP_SLACK] = "pose_jump"
    faults[(dt > MAX_GAP) | (dt < 0)] = "time_gap"
    faults[dt == 0] = "duplicate_timestamp"
    faults[crosses] = "take_boundary"
    return faults


def frame_steps(log: Log, params: SimParams) -> np.ndarray:
    """Physics step index of every frame (0 at the first), see the module docstring.

    Where the rover moves, an interval's step count is the whole number that explains the distance
    covered at the logged speeds. Elsewhere it comes from the timestamps: Unity runs a step whenever
    game time passes a multiple of 0.02 s, so an interval holds floor((t1 - o) / dt) - floor((t0 - o)
    / dt) steps for the clock phase o; o is the phase that best reproduces the step counts of the
    moving intervals nearest by (within ``PHASE_WINDOW`` intervals either side).
    """
    step = params.physics_dt
    mean_speed = (np.abs(log.speed[1:]) + np.abs(log.speed[:-1])) / 2
    moved = np.hypot(np.diff(log.x), np.diff(log.z))
    by_distance = np.where(mean_speed >= TIMING_SPEED, moved / np.maximum(mean_speed, 1e-9) / step, np.nan)
    counted = np.round(np.nan_to_num(by_distance))
    reliable = np.isfinite(by_distance) & (np.abs(by_distance - counted) < 0.2) & (counted >= 1)
    phases = np.arange(0.0, step, step / 40)[:, None]
    by_clock = np.floor((log.t[None, 1:] - phases) / step) - np.floor((log.t[None, :-1] - phases) / step)
    agree = np.cumsum(np.c_[np.zeros(len(phases)), (by_clock == counted) & reliable], axis=1)
    intervals = np.arange(len(log) - 1)
    low = np.clip(intervals - PHASE_WINDOW, 0, len(intervals))
    high = np.clip(intervals + PHASE_WINDOW + 1, 0, len(intervals))
    best = np.argmax(agree[:, high] - agree[:, low], axis=0)
    steps = np.where(reliable, counted, by_clock[best, intervals]) if len(intervals) else counted
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def turn_in_place_flags(log: Log, params: SimParams) -> np.ndarray:
    """Whether the simulator's turn-in-place state is on when each row's command arrives."""
    flags = np.zeros(len(log), bool)
    for m in range(1, len(log)):
        no_motor = log.throttle[m - 1] == 0 and log.brake[m - 1] == 0
        slow = log.speed[m - 1] ** 2 < params.turn_in_place_max_speed_sq
        flags[m] = no_motor and log.steer[m - 1] != 0 and (flags[m - 1] or slow)
    return flags


def window_class(log: Log, start: int, end: int, turning: bool) -> str:
    """The class of the window whose commands are rows start..end-1 (module docstring)."""
    rows = slice(start, end)
    moving = np.abs(log.speed[rows]) >= MOVING_SPEED
    if np.any((log.brake[rows] > 0) & moving):
        return "braking"
    first_turns = (log.steer[start] != 0 and log.throttle[start] == 0 and log.brake[start] == 0
                   and log.speed[start] ** 2 < SimParams.turn_in_place_max_speed_sq)
    if turning or first_turns:
        return "turn_in_place"
    if np.any((log.steer[rows] != 0) & moving):
        return "steering"
    if np.any(log.throttle[rows] != 0):
        return "accelerating"
    if abs(log.speed[start]) >= MOVING_SPEED:
        return "coasting"
    return "at_rest"


@functools.lru_cache(maxsize=1)
def recorded_world() -> World:
    """The Unity world every recording was driven in: its terrain heights (the wall feet's slopes), walls and
    boulders, as the simulator builds it from the files ``rover bench`` finds by default."""
    files = data_defaults()
    missing = [str(path) for path in files.values() if not path.is_file()]
    if missing:
        raise FileNotFoundError(f"Unity world files not found: {', '.join(missing)} "
                                "(set ROVER_UDACITY_DATA / ROVER_UNITY_DATA)")
    return unity_world(files["map_path"], files["heights_path"], files["spawns_path"])


def pitch_rate(log: Log, m: int, steps: np.ndarray, params: SimParams) -> float:
    """[deg/s] the logged pitch's rate at row m: the central difference over its neighbours, or a
    one-sided one at either end of the log."""
    before, after = max(m - 1, 0), min(m + 1, len(log) - 1)
    seconds = (steps[after] - steps[before]) * params.physics_dt
    return float((log.pitch[after] - log.pitch[before]) / seconds) if seconds > 0 else 0.0


def yaw_rate(log: Log, m: int, steps: np.ndarray, params: SimParams) -> float:
    """[deg/s] the logged yaw's rate at row m, from the row before (0 at the first row)."""
    seconds = (steps[m] - steps[m - 1]) * params.physics_dt if m > 0 else 0.0
    return float(signed_angle(log.yaw[m] - log.yaw[m - 1]) / seconds) if seconds > 0 else 0.0


def sample_rocks(log: Log, params: SimParams, world: World) -> list[tuple[int, Rock]]:
    """The sample rocks the log shows, each with the row its pickup starts at (the rock stands until then).

    A recording does not log its samples, but a pickup shows one: the rover turns kinematic, so its pose stays
    exactly still and Speed reads 0 for the pickup's 10 s (``PICKUP_FREEZE`` of them is enough), and the sample is
    the one the near-sample capsule reached: the spawn point within ``near_sample_radius`` of the point
    ``near_sample_ahead`` ahead. Its size is not logged: the middle of ``sample_scale`` [E].
    """
    frozen = ((np.diff(log.x) == 0) & (np.diff(log.z) == 0) & (np.diff(log.yaw) == 0) & (np.diff(log.pitch) == 0)
              & (np.diff(log.roll) == 0) & (log.speed[1:] == 0))
    size = sum(params.sample_scale) / 2
    rocks, m = [], 0
    while m < len(frozen):
        if not frozen[m]:
            m += 1
            continue
        last = m
        while last < len(frozen) and frozen[last]:
            last += 1
        if log.t[last] - log.t[m] >= PICKUP_FREEZE:
            heading = math.radians(log.yaw[m])
            reach_x = log.x[m] + params.near_sample_ahead * math.cos(heading)
            reach_z = log.z[m] + params.near_sample_ahead * math.sin(heading)
            off = np.hypot(world.spawn_points[:, 0] - reach_x, world.spawn_points[:, 1] - reach_z)
            if len(off) and off.min() <= params.near_sample_radius:
                point = world.spawn_points[int(off.argmin())]
                rocks.append((m, (float(point[0]), float(point[1]), size)))
        m = last
    return rocks


def rocks_standing(rocks: list[tuple[int, Rock]], row: int) -> tuple[Rock, ...]:
    """The sample rocks still on the ground at log index ``row`` (picked up later)."""
    return tuple(rock for picked, rock in rocks if picked > row)


def logged_state(log: Log, m: int, steps: np.ndarray, turning: bool, params: SimParams, world: World,
                 rocks: tuple[Rock, ...] = ()) -> BodyState:
    """The body at row m: the logged pose and (centre of mass) speed; the suspension's pitch is the logged
    pitch less the ground's, its rate the logged pitch's, and the tyres hold the origin if it is still or the rover
    turns in place. The yaw rate and the brakes' lagging deceleration are what the rows before show: the yaw's rate from
    row m - 1, the brake law settled at row m - 1's brake."""
    heading = math.radians(log.yaw[m])
    rate = pitch_rate(log, m, steps, params)
    speed = float(log.speed[m])
    state = settle(BodyState(x=float(log.x[m]), z=float(log.z[m]), yaw=float(log.yaw[m]),
                             vx=speed * math.cos(heading), vz=speed * math.sin(heading),
                             turning_in_place=bool(turning)), params, world, rocks)
    held = bool(turning) or (log.throttle[m] == 0 and abs(origin_speed(speed, rate, params)) < params.hold_speed)
    return replace(state, accel_pitch=float(log.pitch[m]) - state.terrain_pitch, accel_pitch_rate=rate, held=held,
                   yaw_rate=0.0 if turning else yaw_rate(log, m, steps, params),
                   braking=brake_target(float(log.brake[m - 1]), speed, params) if m > 0 else 0.0)


def rollout(log: Log, start: int, end: int, steps: np.ndarray, turning: bool, params: SimParams,
            world: World, rocks: tuple[Rock, ...] = ()) -> BodyState:
    """Run rows start..end-1's commands from the logged state at ``start`` to frame ``end``'s step, among the
    sample ``rocks``."""
    state = logged_state(log, start, steps, turning, params, world, rocks)
    for m in range(start, end):
        control = Control(throttle=float(log.throttle[m]), brake=float(log.brake[m]),
                          steer=float(np.clip(log.steer[m], -params.max_steer, params.max_steer)))
        for _ in range(int(steps[m + 1] - steps[m])):
            state = transition(state, control, params, world, params.physics_dt, rocks)
    return state


@dataclass(frozen=True)
class Windows:
    """The rollout windows of one log: starts, ends, classes, and per-row skip reasons."""

    starts: np.ndarray
    ends: np.ndarray
    classes: np.ndarray
    skipped: Counter


def windows(log: Log, params: SimParams) -> tuple[Windows, np.ndarray, np.ndarray]:
    """Every row as a window start: its class, or why it is left out. Also the step index and flags."""
    steps = frame_steps(log, params)
    flags = turn_in_place_flags(log, params)
    rows = row_faults(log, params)
    intervals = interval_faults(log)
    skipped = Counter({"corrupt_row": len(log.unreadable_rows)}) if log.unreadable_rows else Counter()
    starts, ends, classes = [], [], []
    for start in range(len(log)):
        end = int(np.searchsorted(log.t, log.t[start] + HORIZON - HORIZON_TOLERANCE))
        while end < len(log) and intervals[end - 1] == "" and log.t[end] - log.t[start] < HORIZON - HORIZON_TOLERANCE:
            end += 1
        jump = next((fault for fault in intervals[start:min(end + 1, len(log) - 1)] if fault), "")
        fault = next((fault for fault in rows[start:end + 1] if fault), "")
        if jump or fault:
            skipped[str(jump or fault)] += 1
            continue
        if end >= len(log) or abs(log.t[end] - log.t[start] - HORIZON) > HORIZON_TOLERANCE:
            skipped["end_of_log"] += 1
            continue
        kind = window_class(log, start, end, flags[start])
        if kind == "at_rest":
            skipped["at_rest"] += 1
            continue
        starts.append(start)
        ends.append(end)
        classes.append(kind)
    found = Windows(np.asarray(starts, np.int64), np.asarray(ends, np.int64), np.asarray(classes, object), skipped)
    return found, steps, flags


@dataclass(frozen=True)
class WindowError:
    """One 1 s rollout: where it starts in the csv, its class, and how far ours ends from the log."""

    row: int  # csv line of the window's first row
    kind: str
    start: int  # index of its first and last row in the frame-aligned log
    end: int
    speed_err: float  # [m/s] ours - logged at the last row
    yaw_err: float  # [deg] ours - logged, signed


def window_errors(log: Log, params: SimParams, world: World, every: int = 1) -> tuple[list[WindowError], Counter]:
    """Every ``every``-th window's rollout error on ``world``, and the rows left out by reason."""
    found, steps, flags = windows(log, params)
    rocks = sample_rocks(log, params, world)
    errors = []
    for start, end, kind in list(zip(found.starts, found.ends, found.classes))[::every]:
        state = rollout(log, start, end, steps, flags[start], params, world, rocks_standing(rocks, start))
        errors.append(WindowError(row=int(log.row[start]), kind=str(kind), start=int(start), end=int(end),
                                  speed_err=float(reported_speed(state, params) - log.speed[end]),
                                  yaw_err=float(signed_angle(state.yaw - log.yaw[end]))))
    return errors, found.skipped


def rollout_errors(log: Log, params: SimParams, world: World,
                   every: int = 1) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], Counter]:
    """Per class, (speed errors [m/s], yaw errors [deg]) of the 1 s rollouts on ``world``; every ``every``-th
    window."""
    found, skipped = window_errors(log, params, world, every)
    return {kind: (np.asarray([w.speed_err for w in found if w.kind == kind]),
                   np.asarray([w.yaw_err for w in found if w.kind == kind])) for kind in CLASSES}, skipped


def window_lines(log: Log, errors: list[WindowError], kind: str) -> list[str]:
    """One line per window of class ``kind``, worst speed error first: csv row, logged speed at its start and
    end, our errors, and the commands it ran (brake, throttle, steer per row)."""
    lines = []
    for w in sorted((w for w in errors if w.kind == kind), key=lambda w: -abs(w.speed_err)):
        rows = slice(w.start, w.end)
        commands = "  ".join(f"{name} " + " ".join(f"{value:.2f}" for value in column[rows])
                             for name, column in (("brake", log.brake), ("throttle", log.throttle),
                                                  ("steer", log.steer)))
        lines.append(f"{log.name} row {w.row}: v {log.speed[w.start]:+.3f} -> {log.speed[w.end]:+.3f} m/s, "
                     f"error {w.speed_err:+.3f} m/s {w.yaw_err:+.2f} deg; {commands}")
    return lines


def summarise(errors: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict:
    """The benchmark's rollout_1s figures: n, median and p90 of |speed error|, median |yaw error|."""
    summary = {}
    for kind in CLASSES:
        speed, yaw = errors[kind]
        if len(speed) == 0:
            summary[kind] = {"n": 0, "speed_err_median": math.nan, "speed_err_p90": math.nan,
                             "yaw_err_median_deg": math.nan}
            continue
        summary[kind] = {"n": int(len(speed)), "speed_err_median": float(np.median(np.abs(speed))),
                         "speed_err_p90": float(np.percentile(np.abs(speed), 90)),
                         "yaw_err_median_deg": float(np.median(np.abs(yaw)))}
    return summary


def brake_runs(log: Log, clean: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frames of runs of brake >= 0.99, throttle 0, forward speed >= 0.5 m/s all along."""
    hard = (log.brake >= 0.99) & (log.throttle == 0) & (log.speed >= 0.5) & clean
    runs, first = [], None
    for m in range(len(log) + 1):
        if m < len(log) and hard[m] and (first is None or log.speed[m] >= 0.5):
            first = m if first is None else first
            continue
        if first is not None and m - 1 > first and log.t[m - 1] - log.t[first] >= BRAKE_RUN - 1e-9:
            runs.append((first, m - 1))
        first = m if m < len(log) and hard[m] else None
    return runs


def brake_decel_at_1(log: Log, params: SimParams, world: World) -> dict[str, float]:
    """Median deceleration [m/s^2] over runs of brake 1 in the log, and in our rollouts of them on ``world``."""
    steps = frame_steps(log, params)
    flags = turn_in_place_flags(log, params)
    clean = row_faults(log, params) == ""
    intervals = interval_faults(log)
    clean[1:] &= intervals == ""
    rocks = sample_rocks(log, params, world)
    real, sim = [], []
    for first, last in brake_runs(log, clean):
        seconds = (steps[last] - steps[first]) * params.physics_dt
        state = rollout(log, first, last, steps, flags[first], params, world, rocks_standing(rocks, first))
        real.append((log.speed[first] - log.speed[last]) / seconds)
        sim.append((log.speed[first] - reported_speed(state, params)) / seconds)
    if not real:
        return {"real": math.nan, "sim": math.nan, "n": 0}
    return {"real": float(np.median(real)), "sim": float(np.median(sim)), "n": len(real)}


def interval_samples(log: Log, params: SimParams, world: World) -> dict[str, np.ndarray]:
    """Clean frame intervals: speed at the start, acceleration less gravity's pull along the terrain under the
    wheels on ``world`` at the logged pose, yaw rate and the row's command."""
    steps = frame_steps(log, params)
    seconds = np.diff(steps) * params.physics_dt
    rows = row_faults(log, params) == ""
    ok = (interval_faults(log) == "") & rows[:-1] & rows[1:] & (seconds > 0)
    seconds = np.where(ok, seconds, np.nan)
    slope = np.array([slope_acceleration(settle(BodyState(x=float(x), z=float(z), yaw=float(yaw)), params,
                                                world).terrain_pitch, params)
                      for x, z, yaw in zip(log.x[:-1][ok], log.z[:-1][ok], log.yaw[:-1][ok])])
    return {"v": log.speed[:-1][ok], "v_end": log.speed[1:][ok],
            "accel": (np.diff(log.speed) / seconds)[ok] - slope,
            "yaw_rate": (signed_angle(np.diff(log.yaw)) / seconds)[ok],
            "throttle": log.throttle[:-1][ok], "brake": log.brake[:-1][ok], "steer": log.steer[:-1][ok]}


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else math.nan


def fit_laws(samples: dict[str, np.ndarray], params: SimParams) -> dict:
    """The drive laws as the recording shows them, from frame-to-frame differences."""
    v, a, th, br, st = (samples[k] for k in ("v", "accel", "throttle", "brake", "steer"))
    v_end = samples["v_end"]
    fitted: dict = {}
    driving = (th > 0) & (br == 0) & (st == 0) & (v > MOVING_SPEED) & (v_end > MOVING_SPEED) \
        & (v < params.max_forward_speed - 0.1) & (v_end < params.max_forward_speed - 0.1)
    if driving.sum() >= 10 and np.ptp(th[driving]) > 0.2:
        (per_throttle, drag), *_ = np.linalg.lstsq(np.c_[th[driving], -v[driving]], a[driving], rcond=None)
        fitted["drive"] = {"accel_per_throttle": float(per_throttle), "drag_per_speed": float(drag),
                           "n": int(driving.sum())}
    elif driving.sum() >= 10:
        fitted["drive"] = {"accel_at_throttle_1": _median(a[driving] + params.drive_drag_per_speed * v[driving]),
                           "n": int(driving.sum())}
    coasting = (th == 0) & (br == 0) & (st == 0) & (v > MOVING_SPEED) & (v_end > MOVING_SPEED)
    if coasting.sum() >= 10:
        fitted["coasting"] = {"drag_per_speed": float(-np.sum(a[coasting] * v[coasting]) / np.sum(v[coasting] ** 2)),
                              "n": int(coasting.sum())}
    braking = (br > 0) & (th == 0) & (v > 0.5) & (v_end > MOVING_SPEED)
    curve = []
    for low, high in ((0.0, 0.35), (0.35, 0.65), (0.65, 0.95), (0.95, 1.01)):
        band = braking & (br > low) & (br <= high)
        if band.sum() >= 3:
            curve.append([round(float(np.median(br[band])), 3), float(np.median(-a[band])), int(band.sum())])
    fitted["braking"] = curve  # [brake, deceleration m/s^2, n]
    reverse = (th < 0) & (br == 0) & (v < -MOVING_SPEED) & (v > -params.max_reverse_speed + 0.1)
    if reverse.sum() >= 5:
        fitted["reverse"] = {"accel_per_throttle": _median((a[reverse] + params.drive_drag_per_speed * v[reverse])
                                                           / th[reverse]), "n": int(reverse.sum())}
    steering = (np.abs(st) >= 5) & (br == 0) & (th >= 0) & (v > 0.8)
    ratios = []
    for low, high in ((0.8, 2.0), (2.0, 3.5), (3.5, 5.1)):
        band = steering & (v >= low) & (v < high)
        if band.sum() >= 5:
            model = np.array([bicycle_yaw_rate(speed, Control(throttle=t, steer=s), params)
                              for speed, t, s in zip((v + v_end)[band] / 2, th[band], st[band])])
            ratios.append([low, high, float(np.median(samples["yaw_rate"][band] / model)), int(band.sum())])
    fitted["yaw_rate_ratio"] = ratios  # [speed from, to, observed / bicycle model, n]
    turning = (st != 0) & (th == 0) & (br == 0) & (np.abs(v) < 0.05) & (np.abs(v_end) < 0.05)
    if turning.sum() >= 5:
        fitted["turn_in_place_rate"] = {"deg_per_s": _median(np.abs(samples["yaw_rate"][turning])
                                                             / (np.abs(st[turning]) / params.max_steer)),
                                        "n": int(turning.sum())}
    return fitted


def dynamics_figures(recording_dir: Path, params: SimParams = SimParams(), every: int = 1,
                     world: World | None = None) -> dict:
    """The benchmark's dynamics figures for one recording (benchmarks/sim_vs_real.py's schema), rolled out on
    ``world`` (default :func:`recorded_world`)."""
    world = recorded_world() if world is None else world
    log = frame_aligned(load_log(Path(recording_dir)))
    errors, skipped = rollout_errors(log, params, world, every)
    return {"rollout_1s": summarise(errors), "brake_decel_at_1": brake_decel_at_1(log, params, world),
            "fitted": fit_laws(interval_samples(log, params, world), params), "rows_skipped": dict(skipped)}


def our_laws(params: SimParams) -> dict:
    """Our laws in the shape of :func:`fit_laws`' answer, for the table."""
    return {"drive": {"accel_per_throttle": params.drive_accel_per_throttle,
                      "drag_per_speed": params.drive_drag_per_speed},
            "coasting": {"drag_per_speed": params.coast_drag_per_speed},
            "braking": [[b, brake_deceleration(b, params)] for b in (0.25, 0.5, 0.85, 1.0)],
            "reverse": {"accel_per_throttle": params.reverse_accel_per_throttle},
            "yaw_rate_ratio": [[0.0, params.max_forward_speed, params.steer_yaw_ratio]],
            "cornering_drag": params.cornering_drag,
            "turn_in_place_rate": {"deg_per_s": params.turn_in_place_rate}}


def _law_text(laws: dict) -> str:
    drive = laws.get("drive", {})
    parts = []
    if "accel_per_throttle" in drive:
        parts.append(f"a={drive['accel_per_throttle']:.3f}th-{drive['drag_per_speed']:.3f}v")
    elif "accel_at_throttle_1" in drive:
        parts.append(f"a(th1)+drag={drive['accel_at_throttle_1']:.3f}")
    if "coasting" in laws:
        parts.append(f"coast={laws['coasting']['drag_per_speed']:.3f}v")
    if laws.get("braking"):
        parts.append("brake " + " ".join(f"{b:.2f}:{d:.2f}" for b, d, *_ in laws["braking"]))
    if "reverse" in laws:
        parts.append(f"rev={laws['reverse']['accel_per_throttle']:.3f}")
    if laws.get("yaw_rate_ratio"):
        parts.append("yaw " + " ".join(f"{r[2]:.2f}" for r in laws["yaw_rate_ratio"]))
    if "cornering_drag" in laws:
        parts.append(f"corner={laws['cornering_drag']:.2f}")
    if "turn_in_place_rate" in laws:
        parts.append(f"tip={laws['turn_in_place_rate']['deg_per_s']:.1f}")
    return "  ".join(parts)


def table(results: dict[str, dict], params: SimParams) -> str:
    """One row per recording: per class n / speed error median / p90 / yaw median; brake 1; laws."""
    header = "recording     " + "  ".join(f"{kind:>25}" for kind in CLASSES) + "   brake@1 real/sim"
    lines = [header, " " * 14 + "  ".join(f"{'n  med   p90   yaw':>25}" for _ in CLASSES)]
    for name, figures in results.items():
        cells = []
        for kind in CLASSES:
            c = figures["rollout_1s"][kind]
            cells.append(f"{c['n']:>5} {c['speed_err_median']:.3f} {c['speed_err_p90']:.3f} "
                         f"{c['yaw_err_median_deg']:5.2f}" if c["n"] else f"{'-':>25}")
        brake = figures["brake_decel_at_1"]
        lines.append(f"{name[:13]:<13} " + "  ".join(f"{cell:>25}" for cell in cells)
                     + f"   {brake['real']:.2f}/{brake['sim']:.2f} ({brake['n']})")
        lines.append(f"{'':13}  fitted: {_law_text(figures['fitted'])}")
        lines.append(f"{'':13}  skipped: {', '.join(f'{k} {v}' for k, v in sorted(figures['rows_skipped'].items()))}")
    lines.append(f"{'ours':13}  laws:   {_law_text(our_laws(params))}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rover.sim.compare_dynamics", description=__doc__.split("\n")[0])
    parser.add_argument("recordings", nargs="*", type=Path,
                        help="recording folders (default: $ROVER_RECORDINGS/* and the Udacity test_dataset)")
    parser.add_argument("--every", type=int, default=1, help="roll out every N-th window only (faster)")
    parser.add_argument("--windows", choices=CLASSES, metavar="CLASS",
                        help=f"instead of the table, list every window of CLASS ({', '.join(CLASSES)}), worst first")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    paths = args.recordings or real_recordings()
    params = SimParams()
    if args.windows:
        world = recorded_world()
        for path in paths:
            try:
                log = frame_aligned(load_log(path))
            except (OSError, ValueError) as exc:
                print(f"{path}: {exc}", file=sys.stderr)
                return 2
            print("\n".join(window_lines(log, window_errors(log, params, world, args.every)[0], args.windows)))
        return 0
    results = {}
    for path in paths:
        try:
            results[path.name] = dynamics_figures(path, params, args.every)
        except (OSError, ValueError) as exc:
            print(f"{path}: {exc}", file=sys.stderr)
            return 2
    print(table(results, params))
    return 0


if __name__ == "__main__":
    sys.exit(main())
