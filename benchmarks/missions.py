"""Mission benchmark: whole autonomous runs over a set of seeds, as a markdown results table.

Runs :func:`rover.sim.mission.run_mission` on the Unity world (seeds 1..N; rover yaw and sample
selection vary) and on generated worlds (world seeds 1..M), then writes the table to
``benchmarks/missions.md`` (and prints it) with the targets of issue 5 checked per row:
Unity mapped >= 97 %, fidelity >= 90 %, 6/6 collected, home, <= 600 s, no stuck span > 20 s;
generated worlds mapped >= 90 %, all samples, home.

    python benchmarks/missions.py                      # 3 Unity seeds + 5 generated worlds
    python benchmarks/missions.py --unity-seeds 5 --worlds 0 --max-time 900
    python benchmarks/missions.py --sockets             # through `rover drive` over the socket

Generated worlds have no time target, so they run with ``--generated-return-by`` (780 s): the
rover explores on until it must leave to be home by then, not by the Unity budget's 570 s
(``--generated-return-by 0`` keeps the configured one).

Missions run one at a time (the machine is shared); ``--in-process`` (the default) skips the
socket round trip, which changes no decision: the report depends on world, seed and config only.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from rover.config import load_config
from rover.sim.mission import MissionOptions, run_mission

REPO = Path(__file__).resolve().parent.parent
UDACITY = Path(os.environ.get("ROVER_UDACITY_DATA", REPO.parent / "shared" / "udacity"))
UNITY = Path(os.environ.get("ROVER_UNITY_DATA", UDACITY.parent / "unity"))
UNITY_TARGETS = {"mapped": 97.0, "fidelity": 90.0, "time": 600.0, "stuck": 20.0}
GENERATED_MAPPED = 90.0


def unity_paths() -> dict:
    paths = {"map_path": UDACITY / "calibration_images" / "map_bw.png",
             "heights_path": UNITY / "terrain_height_zx_513.npy",
             "spawns_path": UNITY / "sample_spawn_points_xz.csv"}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise SystemExit(f"Unity world files not found: {', '.join(missing)} "
                         "(set ROVER_UDACITY_DATA / ROVER_UNITY_DATA)")
    return {k: str(v) for k, v in paths.items()}


def meets(report: dict, unity: bool) -> bool:
    all_samples = report["samples_collected"] == report["samples_total"]
    if not unity:
        return report["mapped_pct"] >= GENERATED_MAPPED and all_samples and report["returned_home"]
    return (report["mapped_pct"] >= UNITY_TARGETS["mapped"] and report["fidelity_pct"] >= UNITY_TARGETS["fidelity"]
            and all_samples and report["returned_home"] and report["sim_time_s"] <= UNITY_TARGETS["time"]
            and report["max_stuck_s"] <= UNITY_TARGETS["stuck"])


def table(rows: list[tuple[str, dict]]) -> str:
    lines = ["| world | seed | mapped % | fidelity % | collected | home | time s | max stuck s | targets |",
             "|---|---|---|---|---|---|---|---|---|"]
    for world, r in rows:
        lines.append(
            f"| {world} | {r['seed']} | {r['mapped_pct']:.1f} | {r['fidelity_pct']:.1f} | "
            f"{r['samples_collected']}/{r['samples_total']} | {'yes' if r['returned_home'] else 'no'} | "
            f"{r['sim_time_s']:.0f} | {r['max_stuck_s']:.1f} | {'met' if meets(r, world == 'unity') else 'missed'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--unity-seeds", type=int, default=3, help="Unity world seeds 1..N (0: none)")
    parser.add_argument("--worlds", type=int, default=5, help="generated world seeds 1..M (0: none)")
    parser.add_argument("--max-time", type=float, default=900.0, help="[s] simulated time limit per mission")
    parser.add_argument("--config", help="controller TOML overlaid on the shipped configuration")
    parser.add_argument("--sockets", action="store_true", help="run through `rover drive` over the socket")
    parser.add_argument("--generated-return-by", type=float, default=780.0,
                        help="[s] decision.return_by on generated worlds (no time target there; 0: as configured)")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "missions.md"), help="markdown table file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    plan = [("unity", seed, 0) for seed in range(1, args.unity_seeds + 1)]
    plan += [("generated", 1, world_seed) for world_seed in range(1, args.worlds + 1)]
    paths = unity_paths() if args.unity_seeds else {}
    config = load_config(args.config)
    generated_config = config
    if args.generated_return_by > 0:
        late = args.generated_return_by
        decision = replace(config.decision, return_by=late, give_up_by=max(config.decision.give_up_by, late))
        generated_config = replace(config, decision=decision)
    rows = []
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        for world, seed, world_seed in tqdm(plan, unit="mission"):
            options = MissionOptions(
                seed=seed, world_seed=world_seed, config=config if world == "unity" else generated_config,
                video=False, progress=False,
                out_dir=str(Path(scratch) / f"{world}-{seed}-{world_seed}"), max_time=args.max_time,
                in_process=not args.sockets, **(paths if world == "unity" else {}))
            report = run_mission(options)
            label = world if world == "unity" else f"generated {world_seed}"
            rows.append((label if world != "unity" else "unity", report))
    text = table(rows)
    command = "python benchmarks/missions.py " + " ".join(argv if argv is not None else sys.argv[1:])
    document = (f"# Mission benchmark\n\nProduced by `{command.strip()}` "
                f"({len(rows)} missions, {time.monotonic() - started:.0f} s wall, max {args.max_time:.0f} s simulated "
                f"each; generated worlds with decision.return_by = {generated_config.decision.return_by:.0f} s, "
                f"Unity with {config.decision.return_by:.0f} s).\n\n{text}\n")
    Path(args.out).write_text(document, encoding="utf-8")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
