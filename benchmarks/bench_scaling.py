"""rover bench scaling: missions per wall-hour with 2 workers against 1, the same matrix side by side.

    python benchmarks/bench_scaling.py                       # 4 generated worlds, 300 s missions, 1 round
    python benchmarks/bench_scaling.py --worlds 4 --max-time 900 --rounds 2

Each round runs the matrix with 1 worker, then with 2 (fresh output directories, so nothing is
resumed), timing the whole ``run_bench`` call: pool start-up and summary included. It prints the
wall times, the ratio of missions per wall-hour, the missions' CPU-seconds and peak worker
memory, and the load average around each run: the machine is shared, so a ratio measured under
load understates what 2 idle cores give.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from rover.config import load_config
from rover.sim.bench import build_matrix, run_bench


def timed_run(specs, workers: int) -> dict:
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        started = time.monotonic()
        reports = run_bench(specs, out, workers=workers, progress=False)
        wall = time.monotonic() - started
    return {"workers": workers, "wall": wall, "per_hour": len(reports) * 3600 / wall,
            "cpu": sum(r["cpu_time_s"] for r in reports), "rss": max(r["worker_max_rss_mb"] for r in reports),
            "load": (load_before, os.getloadavg()[0])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=4, help="generated worlds 1..N")
    parser.add_argument("--max-time", type=float, default=300.0, help="[s] simulated per mission")
    parser.add_argument("--rounds", type=int, default=1, help="1-worker / 2-worker pairs")
    args = parser.parse_args(argv)
    specs = build_matrix([("shipped", load_config())], 0, args.worlds, args.max_time)
    sys.stdout.write("| round | workers | wall s | missions / wall-hour | CPU-s, all missions | worker peak MB | "
                     "load avg before / after |\n|---|---|---|---|---|---|---|\n")
    ratios, efficiencies = [], []
    for round_number in range(1, args.rounds + 1):
        one, two = timed_run(specs, 1), timed_run(specs, 2)
        for run in (one, two):
            sys.stdout.write(f"| {round_number} | {run['workers']} | {run['wall']:.1f} | {run['per_hour']:.0f} | "
                             f"{run['cpu']:.1f} | {run['rss']:.0f} | {run['load'][0]:.2f} / {run['load'][1]:.2f} |\n")
        ratios.append(two["per_hour"] / one["per_hour"])
        efficiencies.append(one["cpu"] / two["cpu"])
        sys.stdout.flush()
    sys.stdout.write(f"\n2 workers / 1 worker, missions per wall-hour: {', '.join(f'{r:.2f}' for r in ratios)} "
                     f"({len(specs)} missions of {args.max_time:.0f} s simulated)\n"
                     f"CPU-s of the missions, 1 worker / 2 workers: {', '.join(f'{e:.2f}' for e in efficiencies)} "
                     "(below 1: the two workers slow each other; on 2 free cores the wall ratio is at most twice it)\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
