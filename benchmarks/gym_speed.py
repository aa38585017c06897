"""Gymnasium environment speed: steps per second of rover/SearchAndSampleReturn-v0, camera observation included.

    python benchmarks/gym_speed.py                   # 3 runs of 2000 steps, generated world 0
    python benchmarks/gym_speed.py --steps 5000 --runs 5 --unity

The policy drives on with a slowly swinging steer (a random policy mostly stands still, which
renders the same view again and flatters the figure). Each run reports wall steps/s and steps
per CPU-second of this process (what one free core would give), with the load average: the
machine is shared, and wall figures under load understate it.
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--unity", action="store_true", help="the Unity world (default: generated world 0)")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    env = gym.make(ENV_ID, unity=args.unity, max_time=args.steps * 0.04 + 1.0)
    wall_rates, cpu_rates = [], []
    for run in range(1, args.runs + 1):
        env.reset(seed=run)
        load = os.getloadavg()[0]
        wall, cpu = time.perf_counter(), time.process_time()
        for step in range(args.steps):
            action = np.array([0.7, -1.0, math.sin(step / 40.0), -1.0], np.float32)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        wall_rates.append(args.steps / wall)
        cpu_rates.append(args.steps / cpu)
        sys.stdout.write(f"run {run}: {wall_rates[-1]:.0f} steps/s wall, {cpu_rates[-1]:.0f} steps per CPU-s "
                         f"(load average {load:.2f} before, {os.getloadavg()[0]:.2f} after)\n")
    sys.stdout.write(f"median: {statistics.median(wall_rates):.0f} steps/s wall, "
                     f"{statistics.median(cpu_rates):.0f} steps per CPU-s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
