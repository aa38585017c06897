"""Telemetry round trips per second through a real ``rover drive`` with a simulator-faithful client.

Starts ``rover drive --port 0`` as a subprocess, replays the Udacity test dataset's frames
in lock-step through :class:`rover.sim.legacy_client.LegacyClient` (fragmented, masked, N4
strings) and prints the round-trip latency percentiles, the resulting frames per second and
the drive process's CPU time per round trip over the timed frames (from /proc, so Linux only;
start-up excluded), which is what a mission pays per frame on the controller's side.

    python benchmarks/server_roundtrip.py [--frames N] [--data ../shared/udacity/test_dataset]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rover.sim.legacy_client import LegacyClient
from rover.recording import frame_telemetry, read_recording

REPO = Path(__file__).resolve().parent.parent


def payload(frame, jpeg: bytes) -> dict:
    """A telemetry message as the simulator sends it, six samples remaining."""
    return frame_telemetry(frame, jpeg, list(zip((10, 20, 30, 40, 50, 60), (15, 25, 35, 45, 55, 65))))


def process_cpu(pid: int) -> float:
    """[s] user + system CPU time so far of process ``pid`` (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=500, help="round trips to time")
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity" / "test_dataset"))
    args = parser.parse_args()
    recording = read_recording(args.data)
    frames = [(f, f.image_path.read_bytes()) for f in recording.frames]
    server = subprocess.Popen([sys.executable, "-m", "rover.cli", "drive", "--port", "0"],
                              stderr=subprocess.PIPE, text=True)
    try:
        port = None
        for line in server.stderr:
            match = re.search(r"listening on http://127\.0\.0\.1:(\d+)", line)
            if match:
                port = int(match.group(1))
                break
        if port is None:
            raise SystemExit("rover drive did not start")
        latencies = []
        warm_up = 10  # the first frames warm caches
        with LegacyClient("127.0.0.1", port, timeout=10) as client:
            for index in range(args.frames + warm_up):
                if index == warm_up:
                    cpu_start = process_cpu(server.pid)
                frame, jpeg = frames[index % len(frames)]
                message = payload(frame, jpeg)
                start = time.perf_counter()
                client.send_event("telemetry", message)
                client.receive_event()
                latencies.append(time.perf_counter() - start)
            cpu = process_cpu(server.pid) - cpu_start
        ms = np.array(latencies[warm_up:]) * 1000.0
        print(f"{len(ms)} round trips: median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms, "
              f"max {ms.max():.2f} ms -> {1000.0 / ms.mean():.1f} frames/s lock-step")
        print(f"rover drive CPU {1000.0 * cpu / len(ms):.3f} ms per round trip (load average {os.getloadavg()[0]:.2f})")
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
