"""``rover sim``: the headless simulator alone, against a running ``rover drive`` or any starter-style server."""

from __future__ import annotations

import argparse
import logging

import cv2

from rover.config import ConfigError
from rover.sim.mission import MissionOptions, add_world_arguments, build_world
from rover.sim.sim_client import SimClient
from rover.sim.simulator import RoverSim

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="controller address (the simulator's is fixed)")
    parser.add_argument("--port", type=int, default=4567, help="controller port (the simulator's is 4567)")
    add_world_arguments(parser)
    parser.add_argument("--realtime", action="store_true", help="run on the wall clock as Unity does: a slow controller gets fewer frames, never a catch-up")
    parser.add_argument("--max-time", type=float, default=None, help="stop after this many simulated seconds")


def run(args: argparse.Namespace) -> int:
    if not 0 < args.port < 65536:
        raise ConfigError(f"--port: {args.port} is not a TCP port")
    if not 0 < args.frame_dt <= 1.0:
        raise ConfigError(f"--frame-dt must be within (0, 1] s, got {args.frame_dt}")
    cv2.setNumThreads(1)  # lock-step with the controller: OpenCV's worker threads only contend for the cores
    world = build_world(MissionOptions(world_seed=args.world_seed, map_path=args.map_path,
                                       heights_path=args.heights_path, spawns_path=args.spawns_path))
    sim = RoverSim(world, culture=args.culture, frame_dt=args.frame_dt)
    sim.reset(seed=args.seed)
    log.info("simulating %s (seed %d); connecting to %s:%d", world.name, args.seed, args.host, args.port)
    limit = args.max_time

    def stop(_telemetry, info) -> bool:
        return limit is not None and info["time"] >= limit

    stats = SimClient(sim, args.host, args.port, realtime=args.realtime).run(stop)
    info = sim.info()
    log.info("stopped at %.1f s simulated: %d frames, %d connections, %d samples collected, %d dropped commands",
             info["time"], info["frames"], stats.connections, info["samples_collected"], info["dropped_commands"])
    return 0
