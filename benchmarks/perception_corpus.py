"""Perception over a corpus of real recordings: the reference pipeline and rover side by side.

One row per recording: frames used, the reference pipeline's mapped / fidelity (threshold 160,
the starter's fixed warp, navigable >= obstacle: ``perception_choices.reference_map``), rover's
(``rover replay``'s own path with the shipped or given config), the rocks rover located and how
many of them lie within 1 m of a sample spawn point (where every real sample lies, sim-facts §3).
A totals row gives rover's lowest fidelity and its rock precision over all recordings. The table
is printed and written as Markdown (for the README).

    python benchmarks/perception_corpus.py [RECORDING ...] [--config FILE] [--out FILE.md]

Without RECORDING arguments it runs every folder of $ROVER_RECORDINGS (../shared/recordings)
holding a robot_log.csv, then the Udacity test_dataset ($ROVER_UDACITY_DATA/test_dataset).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

from perception_choices import reference_map
from tqdm import tqdm

from rover.config import load_config
from rover.recording import read_recording
from rover.replay import SPAWN_RADIUS, read_frame, replay
from rover.sim.bench import real_recordings
from rover.supporting_functions import load_ground_truth, load_spawn_points
from rover.supporting_functions import map_metrics

REPO = Path(__file__).resolve().parent.parent
UDACITY = Path(os.environ.get("ROVER_UDACITY_DATA", REPO.parent / "shared" / "udacity"))
UNITY = Path(os.environ.get("ROVER_UNITY_DATA", UDACITY.parent / "unity"))


def decoded(frames):
    """(image, frame) for every frame whose image decodes (the reference skips the rest, as replay does)."""
    for frame in frames:
        try:
            yield read_frame(frame.image_path), frame
        except ValueError:
            continue


def measure(directory: Path, config, truth, spawns) -> dict:
    recording = read_recording(directory)
    start, cpu_start = time.perf_counter(), time.process_time()
    result = replay(recording, config, progress=False)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    metrics = result.metrics(truth, spawns)
    pairs = list(decoded(recording.frames))
    reference = map_metrics(reference_map((image for image, _ in pairs), (frame for _, frame in pairs)), truth)
    name = "udacity test_dataset" if directory.resolve() == (UDACITY / "test_dataset").resolve() else directory.name
    return {"name": name, "frames": metrics["frames"], "used": metrics["frames_used"],
            "reference": (reference.mapped_pct, reference.fidelity_pct),
            "rover": (metrics["mapped_pct"], metrics["fidelity_pct"]),
            "rocks": metrics["rocks_located"], "near": metrics["rocks_near_spawn"],
            "rate": metrics["frames_used"] / seconds, "cpu_rate": metrics["frames_used"] / cpu_seconds}


def table(rows: list[dict]) -> str:
    lines = [f"| recording | frames used | reference mapped / fidelity | rover mapped / fidelity | rocks located | "
             f"of those within {SPAWN_RADIUS:g} m of a spawn point |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        (ref_mapped, ref_fidelity), (mapped, fidelity) = row["reference"], row["rover"]
        lines.append(f"| {row['name']} | {row['used']} of {row['frames']} | {ref_mapped:.1f} / {ref_fidelity:.1f} | "
                     f"{mapped:.1f} / {fidelity:.1f} | {row['rocks']} | {row['near']} |")
    rocks, near = sum(row["rocks"] for row in rows), sum(row["near"] for row in rows)
    precision = f"{100.0 * near / rocks:.0f}%" if rocks else "n/a"
    lines.append(f"| **all {len(rows)}** | {sum(row['used'] for row in rows)} | | lowest fidelity "
                 f"{min(row['rover'][1] for row in rows):.1f} | {rocks} | {near} ({precision}) |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="*", metavar="RECORDING", help="recording folders (default: see above)")
    parser.add_argument("--config", metavar="FILE", help="TOML file overlaid on the shipped defaults")
    parser.add_argument("--ground-truth", default=str(UDACITY / "calibration_images" / "map_bw.png"))
    parser.add_argument("--spawns", default=str(UNITY / "sample_spawn_points_xz.csv"))
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "perception_corpus.md"), help="Markdown file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    config = load_config(args.config)
    truth = load_ground_truth(args.ground_truth, config.mapping.world_size)
    spawns = load_spawn_points(args.spawns)
    directories = [Path(p) for p in args.recordings] or real_recordings()
    rows = [measure(d, config, truth, spawns) for d in tqdm(directories, desc="recordings", file=sys.stderr)]
    text = table(rows)
    Path(args.out).write_text(text, encoding="utf-8")
    sys.stdout.write(text)
    rates = ", ".join(f"{row['name']} {row['rate']:.0f} ({row['cpu_rate']:.0f})" for row in rows)
    sys.stdout.write(f"\nrover replay without video (JPEG read + perception + map), frames per wall second "
                     f"(per CPU second of this process, steadier on a shared machine): {rates}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
