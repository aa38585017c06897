"""Save the planning inputs of a real mission at a given simulated time, for tests of the frontier order.

    PYTHONPATH=. python tests/data/planning_state.py --seed 5 --at 359.1 --nearest-first tests/data/unity_seed5_359s.npz

Runs the Unity-world mission in process (world files as ``rover bench`` finds them) with the
shipped configuration (``--nearest-first``: decision.frontier_gain_weight 0, the frontier order
before it weighed unexplored ground) and writes the rover's drive evidence (navigable and obstacle planes), its
track and blocks, its finished goals and pickups, and its pose, sample count and clock at ``--at``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from rover.config import load_config
from rover.sim.bench import data_defaults
from rover.sim.mission import InProcessDrive, MissionOptions, build_world, run_in_process
from rover.sim.simulator import RoverSim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--at", type=float, required=True, help="[s] simulated time of the snapshot")
    parser.add_argument("--nearest-first", action="store_true", help="decision.frontier_gain_weight = 0")
    args = parser.parse_args()
    config = load_config(None)
    if args.nearest_first:
        config = replace(config, decision=replace(config.decision, frontier_gain_weight=0.0))
    options = MissionOptions(seed=args.seed, **{k: str(v) for k, v in data_defaults().items()})
    sim = RoverSim(build_world(options))
    sim.reset(seed=args.seed)
    drive = InProcessDrive(config)
    run_in_process(sim, drive.controller, lambda telemetry, info: info["time"] >= args.at)
    state, telemetry = drive.controller.state, drive.controller.last_telemetry
    memory, evidence = state.navigation, state.worldmap.drive_evidence
    np.savez_compressed(
        args.out, nav=evidence[..., 2], obs=evidence[..., 0], visited=memory.visited, impassable=memory.impassable,
        first_visit=memory.first_visit, last_visit=memory.last_visit,
        finished_goals=np.asarray(memory.finished_goals, np.float64).reshape(-1, 2),
        collected=np.asarray(memory.collected, np.float64).reshape(-1, 2),
        pose=np.array([telemetry.x, telemetry.y, telemetry.yaw]), start=np.asarray(state.start),
        samples_left=telemetry.sample_count, now=sim.time if math.isfinite(sim.time) else args.at)


if __name__ == "__main__":
    main()
