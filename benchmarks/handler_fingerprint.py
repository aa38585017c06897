"""Fingerprints of what Controller.handle does, frame by frame, to prove a speed change changed nothing.

Runs the handler over the Udacity test dataset's payloads (as benchmarks/handler.py builds them)
and every frame of each recording under ``$ROVER_RECORDINGS``, on a fixed clock (0.04 s a frame),
and prints per run one digest each of:

* ``replies``: the event and the command's throttle, brake and steering strings;
* ``insets``: the pixels the two insets decode to (what the user sees), not their bytes;
* ``inset bytes``: the insets' base64 text itself;
* ``perception``: each frame's vision image, mapped cells and rock sightings;
* ``map``: after every frame, the map image and the whole evidence store (reported, drive and quarter-cells).

Run it on two trees and diff the output, e.g.::

    PYTHONPATH=/path/to/tree python benchmarks/handler_fingerprint.py [--data ../shared/udacity] [RECORDING ...]
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pybase64
import simplejpeg

from rover.config import load_config
from rover.controller import Controller
from rover.recording import read_recording
from rover.sim.bench import recording_folders
from rover.supporting_functions import load_ground_truth

from handler import REPO, payload  # benchmarks/handler.py: the same payloads

DIGESTS = ("replies", "insets", "inset bytes", "perception", "map")


def fingerprint(directory: Path, truth: np.ndarray) -> tuple[int, dict[str, str]]:
    """(frames, digest per name) of one recording handled frame by frame by a fresh controller."""
    ticks = itertools.count()
    controller = Controller(load_config(None), ground_truth=truth, clock=lambda: 0.04 * next(ticks))
    hashes = {name: hashlib.blake2b(digest_size=16) for name in DIGESTS}
    frames = read_recording(directory).frames
    for frame in frames:
        event, reply = controller.handle(payload(frame, frame.image_path.read_bytes()))
        hashes["replies"].update(repr((event, sorted((k, v) for k, v in reply.items()
                                                     if not k.startswith("inset")))).encode())
        for key in ("inset_image1", "inset_image2"):
            if key in reply:
                hashes["inset bytes"].update(reply[key].encode())
                hashes["insets"].update(simplejpeg.decode_jpeg(pybase64.b64decode(reply[key])).tobytes())
        perception = controller.last_perception
        if perception is not None:
            for array in (perception.vision_image, perception.nav_cells, perception.obs_cells):
                hashes["perception"].update(np.ascontiguousarray(array).tobytes())
            hashes["perception"].update(repr(perception.rocks_world).encode())
        world = controller.state.worldmap
        hashes["map"].update(world.image().tobytes())
        hashes["map"].update(np.ascontiguousarray(world.votes).tobytes())
        hashes["map"].update(np.ascontiguousarray(world.drive_evidence).tobytes())
        if world.part_evidence is not None:  # mapping.wall_part_share's quarter-cells
            hashes["map"].update(np.ascontiguousarray(world.part_evidence).tobytes())
    return len(frames), {name: h.hexdigest() for name, h in hashes.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="*", type=Path, help="recording folders (default: all under "
                        "$ROVER_RECORDINGS with a robot_log.csv, ../shared/recordings by default)")
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "udacity")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    truth = load_ground_truth(args.data / "calibration_images" / "map_bw.png")
    for directory in [args.data / "test_dataset", *(args.recordings or recording_folders())]:
        start = time.perf_counter()
        frames, digests = fingerprint(directory, truth)
        print(f"{directory.name}: {frames} frames")
        print(f"{directory.name}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
        for name, digest in digests.items():
            print(f"  {name:12s} {digest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
