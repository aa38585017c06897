"""``rover mission``: one whole autonomous run on the headless simulator, with a report.

:func:`run_mission` starts ``rover drive`` as its own process on a free port, runs the
simulator against it over the socket until every sample is home (collected, and the rover
stopped within 3 m of the start) or ``max_time`` simulated seconds pass, then scores the
controller's own map (fetched from its ``/map``) against the world's ground truth and writes
``report.json``, ``map.png`` and (unless disabled) ``run.mp4`` or ``run.webm`` into the output directory.
``in_process=True`` runs the controller in this process instead (no sockets; the fast loop for
tuning). The report is a function of (world, seed, config) only, apart from ``wall_time_s``.
"""

from __future__ import annotations

import argparse
import base64
import collections
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rover.config import Config, ConfigError, config_to_toml, load_config
from rover.sim.simulator import RoverSim
from rover.supporting_functions import map_metrics
from rover.sim.world import World, generate_world, unity_world
from rover.video import (
    FRAME_INTERVAL, GOAL, PATH, ROCK, SAMPLE, SPEEDUP, VideoWriter, crop_view, draw_map_layers, label, map_view,
    text_panel,
)

log = logging.getLogger(__name__)

HOME_RADIUS = 3.0  # [m] "returned home": stopped this close to the start
STUCK_PROGRESS = 0.1  # [m] less progress than this while asking to move counts as stuck ...
STUCK_TURN = 10.0  # [deg] ... unless the heading has turned by this much
STUCK_EVENT_S = 3.0  # [s] a stuck span this long counts as one stuck event
MAP_POLL_S = 1.0  # [s] wall time between map fetches for the progress bar (a fetch: ~0.9 ms CPU here, ~1.5 ms in rover drive)
TRAIL_STEP_M = 0.3  # [m] travel between the video trail's points


@dataclass(frozen=True)
class MissionOptions:
    """Everything a mission depends on. Paths: all three Unity files, or none for a generated world."""

    seed: int = 0  # rover yaw and sample selection
    world_seed: int = 0  # generated world layout
    map_path: str | None = None  # map_bw.png
    heights_path: str | None = None  # terrain_height_zx_513.npy
    spawns_path: str | None = None  # sample_spawn_points_xz.csv
    config_path: str | None = None  # controller TOML
    config: Config | None = None  # or the controller configuration itself (wins over config_path)
    out_dir: str = "mission_out"
    video: bool = True
    max_time: float = 900.0  # [s] simulated
    frame_dt: float = 0.04  # [s] simulated time per exchange
    culture: str = "en"
    in_process: bool = False  # controller in this process, no sockets
    progress: bool = True
    wall_limit: float | None = None  # [s] give up after this much wall time (None: no limit)


def build_world(options: MissionOptions) -> World:
    """The Unity world when its files are given, else the generated world for ``world_seed``.

    The last world is kept, so a sweep over seeds or configs on one world (``rover bench`` runs
    its matrix world by world) builds it once. It is dropped before another is built: a world's
    build holds ~200 MB of temporaries, and two cached worlds on top of that took a bench worker
    past 400 MB.
    """
    paths = (options.map_path, options.heights_path, options.spawns_path)
    if any(paths):
        if not all(paths):
            raise ConfigError("--map, --heights and --spawns go together (the Unity world needs all three)")
        for flag, path in zip(("--map", "--heights", "--spawns"), paths):
            if not Path(path).is_file():
                raise ConfigError(f"{flag}: {path} not found")
        key = (None, *(str(Path(p).resolve()) for p in paths))
    else:
        key = (options.world_seed, None, None, None)
    if key not in _last_world:
        _last_world.clear()
        _last_world[key] = _build_world(*key)
    return _last_world[key]


_last_world: dict[tuple, World] = {}  # at most one entry: the world build_world returned last


def _build_world(world_seed: int | None, map_path: str | None, heights_path: str | None,
                 spawns_path: str | None) -> World:
    if map_path is not None:
        return unity_world(map_path, heights_path, spawns_path)
    return generate_world(world_seed)


@dataclass
class MissionTracker:
    """Per-frame bookkeeping of the things the report needs that the controller does not know."""

    start: tuple[float, float]
    stuck_anchor: tuple[float, float, float] | None = None  # x, z [m], yaw [deg] where the span began
    stuck_since: float | None = None
    max_stuck_s: float = 0.0
    stuck_events: int = 0
    counted_this_span: bool = False
    all_collected_s: float | None = None  # [s] simulated time the last sample was collected

    def update(self, info: dict) -> None:
        """A stuck span: the rover asks to move (throttle either way, or a turn in place) and
        neither gets STUCK_PROGRESS away nor turns STUCK_TURN. Holding still (no input, or
        braking without throttle: a pickup, the end) ends a span. Also notes the first frame
        with every sample collected."""
        body, requested, now = info["body"], info["requested"], info["time"]
        if self.all_collected_s is None and info.get("samples_total") is not None \
                and info["samples_collected"] == info["samples_total"]:
            self.all_collected_s = round(now, 4)
        turn_in_place = requested.steer != 0.0 and not requested.motor_input
        if requested.throttle == 0.0 and not turn_in_place:
            self.stuck_anchor = self.stuck_since = None
            return
        anchor = self.stuck_anchor
        if anchor is None or math.dist((body.x, body.z), anchor[:2]) >= STUCK_PROGRESS or \
                abs((body.yaw - anchor[2] + 180.0) % 360.0 - 180.0) >= STUCK_TURN:
            self.stuck_anchor, self.stuck_since, self.counted_this_span = (body.x, body.z, body.yaw), now, False
            return
        span = now - self.stuck_since
        self.max_stuck_s = max(self.max_stuck_s, span)
        if span >= STUCK_EVENT_S and not self.counted_this_span:
            self.stuck_events += 1
            self.counted_this_span = True


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class DriveProcess:
    """``rover drive`` in its own process on a free port; ``map()``, ``status()`` and ``snapshot()`` over HTTP.

    It gets the world's ground truth (``--ground-truth``, a temporary PNG), so that its dashboard
    and insets show mapped / fidelity as they would beside the real simulator with map_bw.png.
    """

    def __init__(self, config_path: str | None, log_path: Path, ground_truth: np.ndarray | None = None):
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        command = [sys.executable, "-m", "rover.cli", "drive", "--host", "127.0.0.1", "--port", str(self.port)]
        if config_path:
            command += ["--config", str(config_path)]
        self._scratch = tempfile.TemporaryDirectory(prefix="rover-mission-")
        if ground_truth is not None:
            truth_path = Path(self._scratch.name) / "ground_truth.png"
            cv2.imwrite(str(truth_path), ground_truth)
            command += ["--ground-truth", str(truth_path)]
        self.log_file = open(log_path, "w", encoding="utf-8")
        self.process = subprocess.Popen(command, stdout=self.log_file, stderr=subprocess.STDOUT,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def wait_ready(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"rover drive exited with code {self.process.returncode}; see {self.log_file.name}")
            try:
                self.status()
                return
            except (OSError, urllib.error.URLError):
                time.sleep(0.05)
        raise RuntimeError(f"rover drive did not answer on port {self.port} within {timeout} s")

    def alive(self) -> bool:
        return self.process.poll() is None

    def _get(self, path: str) -> bytes:
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}{path}", timeout=5.0) as response:
            return response.read()

    def map(self) -> np.ndarray:
        """The controller's map, (200, 200, 3) uint8 RGB (obstacle, rock, navigable)."""
        png = np.frombuffer(self._get("/map"), np.uint8)
        return cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def status(self) -> dict:
        return json.loads(self._get("/status"))

    def snapshot(self) -> dict:
        """The controller's dashboard snapshot (see :func:`rover.dashboard.snapshot`)."""
        return json.loads(self._get("/dashboard/state"))

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log_file.close()
        self._scratch.cleanup()


class InProcessDrive:
    """The controller in this process: the same map()/status() as :class:`DriveProcess`."""

    def __init__(self, config: Config):
        from rover.controller import Controller

        self.controller = Controller(config)

    def map(self) -> np.ndarray:
        return self.controller.state.worldmap.image()

    def status(self) -> dict:
        return self.controller.status()

    def snapshot(self) -> dict:
        from rover.dashboard import snapshot

        return snapshot(self.controller, with_map=False)  # the video draws its map from map()

    def close(self) -> None:
        pass


def run_in_process(sim: RoverSim, controller, on_frame, wall_limit: float | None = None) -> None:
    """The socket exchange without the socket, message for message.

    Like the simulator's client it starts two telemetry chains (the two ``open`` events of a
    connect) and answers the controller's replies in order, so a run gives the same report in
    process as over the wire. A command the simulator drops ends its chain, as it would. At
    the end the controller still sees the telemetry in flight, as the socket client lets it.
    """
    started = time.monotonic()
    pending = collections.deque()
    try:
        for _ in range(2):
            telemetry, _, _, _, info = sim.step("open")
            pending.append(telemetry)
            if on_frame(telemetry, info):
                return
        while pending:
            event, payload = controller.handle(pending.popleft())
            telemetry, _, _, _, info = sim.step(event, payload)
            if telemetry is None:
                log.error("the simulator dropped a command (%s); that exchange chain stalls as it would for real",
                          sim.last_drop_reason)
            else:
                pending.append(telemetry)
            if on_frame(telemetry, info):
                return
            if wall_limit is not None and time.monotonic() - started > wall_limit:
                return
        log.error("every exchange chain has stalled")
    finally:
        for telemetry in pending:
            controller.handle(telemetry)


def map_comparison(worldmap: np.ndarray, ground_truth: np.ndarray, scale: int = 3) -> np.ndarray:
    """North-up RGB picture: truth grey, correctly mapped green, wrongly mapped red, rocks yellow."""
    from rover.supporting_functions import navigable_cells

    found = navigable_cells(worldmap)
    truth = ground_truth > 0
    picture = np.zeros(worldmap.shape, np.uint8)
    picture[truth] = (70, 70, 70)
    picture[found & truth] = (40, 200, 40)
    picture[found & ~truth] = (220, 40, 40)
    picture[worldmap[..., 1] > 0] = (255, 230, 0)
    picture = np.flipud(picture)
    return cv2.resize(picture, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


class MissionVideo:
    """run.mp4 or run.webm (codec and pace as :mod:`rover.video`): camera | vision above, map | text below.

    The vision, mode, path, goal and located rocks are the controller's (its dashboard snapshot);
    the camera, trail and pose are the simulator's; mapped / fidelity score the controller's map.
    """

    SIZE = (640, 480)  # quarters: camera 320x160, vision 320x160 above; map 320x320, text 320x320 below

    def __init__(self, stem: Path, world: World, options: MissionOptions):
        self.writer = VideoWriter(stem, self.SIZE)
        self.world = world
        self.title = f"{world.name} seed {options.seed}"
        self.trail: list[tuple[float, float]] = []
        self.view = map_view(world.ground_truth)

    def track(self, body) -> None:
        """Extend the trail (every frame; a point per TRAIL_STEP_M of travel)."""
        if not self.trail or math.dist(self.trail[-1], (body.x, body.z)) >= TRAIL_STEP_M:
            self.trail.append((body.x, body.z))

    def add(self, camera: np.ndarray, worldmap: np.ndarray, snapshot: dict, frame_info: dict,
            tracker: MissionTracker) -> None:
        body = frame_info["body"]
        metrics = map_metrics(worldmap, self.world.ground_truth)
        picture = cv2.resize(crop_view(map_comparison(worldmap, self.world.ground_truth, 1), self.view), (320, 320),
                             interpolation=cv2.INTER_NEAREST)
        draw_map_layers(picture, self.view, trail=self.trail, path=snapshot["path"], goal=snapshot["goal"],
                        rocks=snapshot["rocks"], samples=snapshot["samples"], home=self.world.start,
                        rover=(body.x, body.z, body.yaw))
        vision = decode_data_uri(snapshot["vision"]) if snapshot["vision"] else np.zeros((160, 320, 3), np.uint8)
        phase = f" / {snapshot['phase']}" if snapshot["phase"] else ""
        steer = snapshot["steer"]
        lines = [
            (f"{frame_info['time']:6.1f} s   video {SPEEDUP:g}x", (255, 255, 255)),
            f"mode   {snapshot['mode']}{phase}",
            f"speed  {body.horizontal_speed:.2f} m/s",
            "throttle {:.2f}  brake {:.2f}".format(snapshot["throttle"] or 0.0, snapshot["brake"] or 0.0),
            f"steer  {steer or 0.0:+.1f} deg",
            f"samples located   {snapshot['samples_located']}",
            f"samples collected {frame_info['samples_collected']}/{frame_info['samples_total']}",
            f"mapped   {metrics.mapped_pct:5.1f} %",
            f"fidelity {metrics.fidelity_pct:5.1f} %",
            f"stuck events {tracker.stuck_events} (max {tracker.max_stuck_s:.1f} s)",
            (self.title, (160, 160, 160)),
            ("path", PATH), ("goal (circle)", GOAL), ("rocks located", ROCK), ("samples (filled: collected)", SAMPLE),
        ]
        panel = text_panel(lines, (320, 320), scale=0.5, pitch=20)
        top = np.hstack([label(camera.copy(), "camera"), label(np.ascontiguousarray(vision), "vision (top-down)")])
        bottom = np.hstack([label(picture, "map"), panel])
        self.writer.add(np.vstack([top, bottom]))

    def close(self) -> None:
        self.writer.close()


def decode_data_uri(uri: str) -> np.ndarray:
    """A ``data:image/...;base64,`` image of a dashboard snapshot as RGB uint8."""
    raw = base64.b64decode(uri.split(",", 1)[1])
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def run_mission(options: MissionOptions) -> dict:
    """Run one mission and write the report files; returns the report dict (see the module docstring)."""
    cv2.setNumThreads(1)  # lock-step with the controller: OpenCV's worker threads only contend for the cores
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = options.config if options.config is not None else load_config(options.config_path)
    config_path = options.config_path
    if options.config is not None and not options.in_process:
        config_path = str(out / "config.toml")
        Path(config_path).write_text(config_to_toml(config), encoding="utf-8")
    world = build_world(options)
    sim = RoverSim(world, culture=options.culture, frame_dt=options.frame_dt)
    sim.reset(seed=options.seed)
    tracker = MissionTracker(start=world.start)
    video = MissionVideo(out / "run", world, options) if options.video else None
    if options.in_process:
        drive = InProcessDrive(config)
    else:
        drive = DriveProcess(config_path, out / "drive.log", world.ground_truth)
        log.info("dashboard: %s (live while the mission runs)", drive.url)
    bar = tqdm(total=int(options.max_time), unit="sim s", disable=not options.progress, leave=False)
    progress = {"next_map": 0.0, "next_video": 0.0, "frozen": False, "done": False}
    wall_start = time.monotonic()

    def on_frame(payload: dict | None, frame_info: dict) -> bool:
        tracker.update(frame_info)
        now = frame_info["time"]
        if video is not None:
            video.track(frame_info["body"])
            if now >= progress["next_video"]:
                video.add(sim.last_frame, drive.map(), drive.snapshot(), frame_info, tracker)
                progress["next_video"] = (math.floor(now / FRAME_INTERVAL) + 1) * FRAME_INTERVAL
        if options.progress and time.monotonic() >= progress["next_map"]:
            metrics = map_metrics(drive.map(), world.ground_truth)
            bar.set_postfix(mapped=f"{metrics.mapped_pct:.0f}%",
                            samples=f"{frame_info['samples_collected']}/{frame_info['samples_total']}")
            progress["next_map"] = time.monotonic() + MAP_POLL_S
        bar.update(int(now) - bar.n)
        body = frame_info["body"]
        home = (frame_info["samples_collected"] == frame_info["samples_total"]
                and math.dist((body.x, body.z), world.start) <= HOME_RADIUS and body.horizontal_speed < 0.01)
        progress["frozen"] = progress["frozen"] or sim.pickup is not None and sim.pickup.objective is None
        progress["done"] = home
        return home or now >= options.max_time or progress["frozen"]

    try:
        if options.in_process:
            run_in_process(sim, drive.controller, on_frame, options.wall_limit)
        else:
            from rover.sim.sim_client import SimClient

            drive.wait_ready()
            try:
                SimClient(sim, port=drive.port).run(on_frame, wall_limit=options.wall_limit, connect_limit=30.0,
                                                    peer_alive=drive.alive)
            except ConnectionError as exc:
                raise RuntimeError(f"{exc}; see {drive.log_file.name}") from None
        final_map = drive.map()
        status = drive.status()
    finally:
        bar.close()
        drive.close()
        if video is not None:
            video.close()
    wall_time = time.monotonic() - wall_start
    metrics = map_metrics(final_map, world.ground_truth)
    body = sim.body
    distance = math.dist((body.x, body.z), world.start)
    info = sim.info()
    report = {
        "world": world.name,
        "seed": options.seed,
        "sim_time_s": round(sim.time, 4),
        "wall_time_s": round(wall_time, 3),
        "frames": sim.frames,
        "mapped_pct": round(float(metrics.mapped_pct), 2),
        "fidelity_pct": round(float(metrics.fidelity_pct), 2),
        "samples_total": sim.samples_total,
        "samples_located": status.get("samples_located"),
        "samples_collected": info["samples_collected"],
        "all_collected_s": tracker.all_collected_s,
        "returned_home": bool(distance <= HOME_RADIUS and body.horizontal_speed < 0.01),
        "final_distance_to_start_m": round(distance, 3),
        "stuck_events": tracker.stuck_events,
        "max_stuck_s": round(tracker.max_stuck_s, 3),
        "dropped_commands": sim.dropped_commands,
        "controller_bad_telemetry": status.get("bad_telemetry"),
        "all_home": progress["done"],
        "frozen_by_pickup": progress["frozen"],
        "video": None if video is None else video.writer.path.name,
        "options": {**asdict(options), "config": asdict(config)},
    }
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    cv2.imwrite(str(out / "map.png"), map_comparison(final_map, world.ground_truth)[..., ::-1])
    return report


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """World options shared by ``rover sim`` and ``rover mission``."""
    parser.add_argument("--map", dest="map_path", metavar="PNG", help="Unity world: ground-truth map_bw.png")
    parser.add_argument("--heights", dest="heights_path", metavar="NPY", help="Unity world: terrain heights [z][x]")
    parser.add_argument("--spawns", dest="spawns_path", metavar="CSV", help="Unity world: sample spawn points")
    parser.add_argument("--world-seed", type=int, default=0, help="generated world layout (without --map)")
    parser.add_argument("--seed", type=int, default=0, help="rover yaw and sample selection")
    parser.add_argument("--frame-dt", type=float, default=0.04, help="simulated seconds per exchange")
    parser.add_argument("--culture", choices=("en", "de"), default="en", help="number format of telemetry")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_world_arguments(parser)
    parser.add_argument("--config", metavar="FILE", help="controller TOML overlaid on the shipped configuration")
    parser.add_argument("--out", default="mission_out", metavar="DIR",
                        help="where report.json, map.png and the video go")
    parser.add_argument("--no-video", action="store_true", help="skip the video")
    parser.add_argument("--max-time", type=float, default=900.0, help="simulated seconds before giving up")
    parser.add_argument("--in-process", action="store_true", help="run the controller in this process (no sockets)")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGTERM, _interrupt)  # so the finally blocks stop the rover drive child
    if args.max_time <= 0:
        raise ConfigError(f"--max-time must be positive, got {args.max_time}")
    if not 0 < args.frame_dt <= 1.0:
        raise ConfigError(f"--frame-dt must be within (0, 1] s, got {args.frame_dt}")
    options = MissionOptions(
        seed=args.seed, world_seed=args.world_seed, map_path=args.map_path, heights_path=args.heights_path,
        spawns_path=args.spawns_path, config_path=args.config, out_dir=args.out, video=not args.no_video,
        max_time=args.max_time, frame_dt=args.frame_dt, culture=args.culture, in_process=args.in_process)
    try:
        report = run_mission(options)
    except RuntimeError as exc:
        log.error("mission failed: %s", exc)
        return 1
    summary = {k: v for k, v in report.items() if k != "options"}
    sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    return 0
