"""Gymnasium environment speed: steps per second of rover/SearchAndSampleReturn-v0, camera observation included.

    python benchmarks/gym_speed.py                   # 3 runs of 2000 steps, generated world 0
    python benchmarks/gym_speed.py --steps 5000 --runs 5 --unity

The policy drives on with a slowly swinging steer (a random policy mostly stands still, which
renders the same view again and flatters the figure). Each run reports wall steps/s and steps
per CPU-second of this process (what one free core would give), with the load average: the
machine is shared, and wall figures under load understate it. The baseline, run alternately
with the env, is the bare simulator with the same commands as ``rover mission`` feeds it
(``RoverSim.step`` with its JPEG telemetry, no perception, no reward).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import cv2
import gymnasium as gym
import numpy as np

from rover.sim.env import ENV_ID  # importing it registers the environment
from rover.sim.simulator import RoverSim


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--unity", action="store_true", help="the Unity world (default: generated world 0)")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    env = gym.make(ENV_ID, unity=args.unity, max_time=args.steps * 0.04 + 1.0)
    sim = RoverSim(env.unwrapped.world)

    def env_steps(run: int) -> None:
        env.reset(seed=run)
        for step in range(args.steps):
            action = np.array([0.7, -1.0, math.sin(step / 40.0), -1.0], np.float32)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    def sim_steps(run: int) -> None:
        sim.reset(seed=run)
        for step in range(args.steps):
            sim.step("data", {"throttle": "0.7000", "brake": "0.0000",
                              "steering_angle": f"{15.0 * math.sin(step / 40.0):.4f}"})

    rates: dict[str, list[tuple[float, float]]] = {"env": [], "bare simulator": []}
    for run in range(1, args.runs + 1):
        for name, steps in (("env", env_steps), ("bare simulator", sim_steps)):
            load = os.getloadavg()[0]
            wall, cpu = time.perf_counter(), time.process_time()
            steps(run)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            rates[name].append((args.steps / wall, args.steps / cpu))
            sys.stdout.write(f"run {run} {name}: {args.steps / wall:.0f} steps/s wall, {args.steps / cpu:.0f} steps "
                             f"per CPU-s (load average {load:.2f} before, {os.getloadavg()[0]:.2f} after)\n")
    for name, values in rates.items():
        sys.stdout.write(f"median {name}: {statistics.median(w for w, _ in values):.0f} steps/s wall, "
                         f"{statistics.median(c for _, c in values):.0f} steps per CPU-s\n")
    ratio = [e[1] / b[1] for e, b in zip(rates["env"], rates["bare simulator"])]
    sys.stdout.write(f"env / bare simulator, steps per CPU-s: {', '.join(f'{r:.2f}' for r in ratio)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
