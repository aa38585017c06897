"""How close the headless simulator is to Unity, measured on real training-mode recordings.

    python benchmarks/sim_vs_real.py [RECORDING ...] [--json OUT] [--frames N]

With no RECORDING it runs on every folder in $ROVER_RECORDINGS (default ../shared/recordings)
plus the Udacity test_dataset ($ROVER_UDACITY_DATA/test_dataset). Per recording:

- camera (rover/sim/compare_camera.py): our camera rendered on the Unity world at each logged
  pose of an even subsample of --frames frames (all when there are fewer), both frames
  classified with the shipped config's floor mask (the controller's Perceiver.terrain_mask,
  shaded-floor rule included), rock pixels left out: navigable IoU (median, p10),
  pixel agreement, the navigable share of open floor (> 1.5 m from a wall) real and rendered,
  and the image shift that agrees best;
- dynamics (rover/sim/compare_dynamics.py): the logged commands run through our dynamics
  from each logged state on the same Unity world, when that module is present.

It prints one table row per recording and a total (every compared frame pooled); --json OUT
writes the same figures (schema in issue 10).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import cv2
from tqdm import tqdm

from rover.sim.bench import data_defaults, real_recordings
from rover.sim.compare_camera import MIN_FRAMES, CameraComparison, summarise
from rover.sim.world import unity_world

log = logging.getLogger("sim_vs_real")


def dynamics_figures_or_none(recording: Path, world) -> dict | None:
    """simdyn's figures for a recording, rolled out on ``world``, or None while rover/sim/compare_dynamics.py is
    not there."""
    try:
        from rover.sim.compare_dynamics import dynamics_figures
    except ImportError:
        return None
    return dynamics_figures(recording, world=world)


def camera_row(name: str, frames: int | str, camera: dict) -> str:
    dx, dy = camera["best_shift_px"]
    away = camera["nav_iou_median_away_from_walls"]
    away = "-" if away is None else f"{away:.3f}"
    return (f"| {name} | {frames} | {camera['frames_compared']} | {camera['nav_iou_median']:.3f} | "
            f"{camera['nav_iou_p10']:.3f} | {camera['agreement_pct']:.1f} | "
            f"{camera['open_floor_nav_share_real']:.1f} | {camera['open_floor_nav_share_sim']:.1f} | "
            f"{dx:+d}, {dy:+d} | {camera['near_wall_frames_pct']:.0f} | {away} |")


def dynamics_lines(name: str, dynamics: dict) -> list[str]:
    lines = []
    for cls, figures in dynamics.get("rollout_1s", {}).items():
        lines.append(f"| {name} | {cls} | {figures['n']} | {figures['speed_err_median']:.3f} | "
                     f"{figures['speed_err_p90']:.3f} | {figures['yaw_err_median_deg']:.2f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="*", type=Path, metavar="RECORDING",
                        help="recording folders (robot_log.csv + IMG/); default: all of $ROVER_RECORDINGS "
                             "and the Udacity test_dataset")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the figures as JSON here")
    parser.add_argument("--frames", type=int, default=MIN_FRAMES,
                        help=f"frames compared per recording, an even subsample (default {MIN_FRAMES})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.frames < 1:
        parser.error("--frames must be at least 1")
    recordings = args.recordings or real_recordings()
    for path in recordings:
        if not (path / "robot_log.csv").is_file():
            parser.error(f"{path}: not a recording (no robot_log.csv)")
    world_files = data_defaults()
    missing = [str(p) for p in world_files.values() if not p.is_file()]
    if missing:
        parser.error(f"Unity world files not found: {', '.join(missing)} (set ROVER_UDACITY_DATA / ROVER_UNITY_DATA)")
    cv2.setNumThreads(1)
    world = unity_world(**world_files)
    comparison = CameraComparison(world)
    results, all_scores, all_sums = {}, [], None
    for path in tqdm(recordings, desc="recordings", unit="recording", file=sys.stderr):
        usable, scores, sums = comparison.score_recording(path, args.frames)
        all_scores += scores
        all_sums = sums if all_sums is None else all_sums + sums
        entry = {"frames": usable, "camera": summarise(scores, sums)}
        dynamics = dynamics_figures_or_none(path, world)
        if dynamics is not None:
            entry["dynamics"] = dynamics
        results[path.name] = entry
    print("camera: our render at each logged pose vs the recorded frame (the shipped floor mask, rocks left out)\n")
    print("| recording | frames | compared | nav IoU median | nav IoU p10 | agreement % | open floor nav % real | "
          "open floor nav % sim | best shift dx, dy px | frames < 2 m from a wall % | nav IoU median, the others |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, entry in results.items():
        print(camera_row(name, entry["frames"], entry["camera"]))
    print(camera_row("total", sum(e["frames"] for e in results.values()), summarise(all_scores, all_sums)))
    print()
    if not any("dynamics" in e for e in results.values()):
        print("dynamics: not available (rover/sim/compare_dynamics.py is not in this tree)")
    else:
        print("dynamics: 1 s rollouts of the logged commands from each logged state\n")
        print("| recording | class | n | speed err median m/s | speed err p90 m/s | yaw err median deg |")
        print("|---|---|---|---|---|---|")
        for name, entry in results.items():
            print("\n".join(dynamics_lines(name, entry.get("dynamics", {}))))
        print("\n| recording | brake decel at 1, real m/s² | ours |")
        print("|---|---|---|")
        for name, entry in results.items():
            brake = entry.get("dynamics", {}).get("brake_decel_at_1", {})
            print(f"| {name} | {brake.get('real')} | {brake.get('sim')} |")
        for name, entry in results.items():
            for key, value in entry.get("dynamics", {}).items():
                if key not in ("rollout_1s", "brake_decel_at_1"):
                    print(f"{name} {key}: {value}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"recordings": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
