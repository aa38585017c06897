"""Mission benchmark: issue 5's targets checked per mission, as a markdown table; a thin call of ``rover bench``.

Runs the ``rover bench`` matrix (Unity seeds 1..N, generated worlds 1..M with rover seed 1) and
writes ``benchmarks/missions.md`` (and prints it) with the targets checked per row: Unity mapped
>= 97 %, fidelity >= 90 %, 6/6 collected, home, <= 600 s, no stuck span > 20 s; generated worlds
mapped >= 90 %, all samples, home.

    python benchmarks/missions.py                      # 3 Unity seeds + 5 generated worlds
    python benchmarks/missions.py --unity-seeds 5 --worlds 0 --max-time 900 --workers 2

Generated worlds have no time target, so they run with ``--generated-return-by`` (780 s): the
rover explores on until it must leave to be home by then, not by the Unity budget's 570 s
(``--generated-return-by 0`` keeps the configured one). The same as
``rover bench --generated-return-by 780``. Missions run in process (see ``rover bench``); the
report is the one a socket run gives (``rover mission`` runs one over the socket).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

from rover.sim.bench import build_matrix, data_defaults, load_named_configs, run_bench

REPO = Path(__file__).resolve().parent.parent
UNITY_TARGETS = {"mapped": 97.0, "fidelity": 90.0, "time": 600.0, "stuck": 20.0}
GENERATED_MAPPED = 90.0


def meets(report: dict, unity: bool) -> bool:
    all_samples = report["samples_collected"] == report["samples_total"]
    if not unity:
        return report["mapped_pct"] >= GENERATED_MAPPED and all_samples and report["returned_home"]
    return (report["mapped_pct"] >= UNITY_TARGETS["mapped"] and report["fidelity_pct"] >= UNITY_TARGETS["fidelity"]
            and all_samples and report["returned_home"] and report["sim_time_s"] <= UNITY_TARGETS["time"]
            and report["max_stuck_s"] <= UNITY_TARGETS["stuck"])


def table(reports: list[dict]) -> str:
    lines = ["| world | seed | mapped % | fidelity % | collected | home | time s | max stuck s | targets |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in reports:
        unity = r["world"] == "unity"
        world = "unity" if unity else f"generated {r['world_seed']}"
        lines.append(
            f"| {world} | {r['seed']} | {r['mapped_pct']:.1f} | "
            f"{r['fidelity_pct']:.1f} | {r['samples_collected']}/{r['samples_total']} | "
            f"{'yes' if r['returned_home'] else 'no'} | {r['sim_time_s']:.0f} | {r['max_stuck_s']:.1f} | "
            f"{'met' if meets(r, unity) else 'missed'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--unity-seeds", type=int, default=3, help="Unity world seeds 1..N (0: none)")
    parser.add_argument("--worlds", type=int, default=5, help="generated world seeds 1..M (0: none)")
    parser.add_argument("--max-time", type=float, default=900.0, help="[s] simulated time limit per mission")
    parser.add_argument("--config", help="controller TOML overlaid on the shipped configuration")
    parser.add_argument("--generated-return-by", type=float, default=780.0,
                        help="[s] decision.return_by on generated worlds (no time target there; 0: as configured)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes")
    parser.add_argument("--bench-out", help="keep rover bench's results.jsonl / summary here (resumable)")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "missions.md"), help="markdown table file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    paths = {k: str(v) for k, v in data_defaults().items()} if args.unity_seeds else None
    specs = build_matrix(load_named_configs([args.config] if args.config else None), args.unity_seeds, args.worlds,
                         args.max_time, unity_paths=paths, generated_return_by=args.generated_return_by or None)
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        reports = run_bench(specs, args.bench_out or scratch, workers=args.workers)
    text = table(reports)
    command = "python benchmarks/missions.py " + " ".join(argv if argv is not None else sys.argv[1:])
    return_by = f"decision.return_by = {args.generated_return_by:.0f} s" if args.generated_return_by else \
        "the configured decision.return_by"
    document = (f"# Mission benchmark\n\nProduced by `{command.strip()}` "
                f"({len(reports)} missions, {time.monotonic() - started:.0f} s wall with {args.workers} workers, "
                f"max {args.max_time:.0f} s simulated each; generated worlds with {return_by}).\n\n{text}\n")
    Path(args.out).write_text(document, encoding="utf-8")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
