"""What the live dashboard costs ``rover drive``: unwatched, watched, and watched by a browser that stalls.

Starts ``rover drive --port 0 --ground-truth map_bw.png`` and replays the Udacity test dataset
lock-step through :class:`rover.sim.legacy_client.LegacyClient` in three conditions, interleaved
block by block (so that load from other processes hits each alike):

* ``unwatched``: no dashboard open;
* ``watched``: one reader of ``/dashboard/events`` reading everything (its update rate is reported);
* ``stalled``: one stream opened and never read (a browser tab that stopped reading). The server
  writes to it until the socket buffers are full (megabytes on loopback, longer than a block
  lasts), then its green thread waits on the write and builds nothing more.

Reported per condition: the median round trip and the drive process's CPU per round trip; also
the snapshot's own cost, timed in this process on a controller that has seen the same frames.

    python benchmarks/dashboard.py [--frames 300] [--rounds 3] [--data ../shared/udacity]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2

from rover.config import Config
from rover.controller import Controller
from rover.dashboard import MAP_PERIOD_S, snapshot
from rover.recording import frame_telemetry, read_recording
from rover.sim.legacy_client import LegacyClient

REPO = Path(__file__).resolve().parent.parent
SAMPLES = ((102.95, 96.36), (61.86, 105.154), (76.47, 78.364), (109.78, 89.84), (21.724, 102.178), (113.27, 12.97))


def process_cpu(pid: int) -> float:
    """[s] user + system CPU time so far of process ``pid`` (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def open_stream(port: int, receive_buffer: int | None = None) -> socket.socket:
    sock = socket.socket()
    if receive_buffer is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    sock.connect(("127.0.0.1", port))
    sock.sendall(f"GET /dashboard/events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    return sock


class Reader(threading.Thread):
    """Reads an event stream to the end, counting data events."""

    def __init__(self, sock: socket.socket):
        super().__init__(daemon=True)
        self.sock, self.events, self.bytes = sock, 0, 0

    def run(self) -> None:
        tail = b""
        while chunk := self.sock.recv(1 << 16):
            self.bytes += len(chunk)
            self.events += (tail + chunk).count(b"data: {")
            tail = chunk[-8:]


def start_drive(truth: Path) -> tuple[subprocess.Popen, int]:
    server = subprocess.Popen([sys.executable, "-m", "rover.cli", "drive", "--port", "0", "--ground-truth", str(truth)],
                              stderr=subprocess.PIPE, text=True)
    for line in server.stderr:
        match = re.search(r"listening on http://127\.0\.0\.1:(\d+)", line)
        if match:
            threading.Thread(target=server.stderr.read, daemon=True).start()  # keep draining its log
            return server, int(match.group(1))
    raise SystemExit("rover drive did not start")


def snapshot_cost(frames, truth: Path, with_map: bool, repeats: int = 60) -> float:
    """[ms] median of building one snapshot, after the controller has seen ``frames``."""
    controller = Controller(Config(), ground_truth=cv2.imread(str(truth), cv2.IMREAD_GRAYSCALE) > 0)
    for frame, jpeg in frames:
        controller.handle(frame_telemetry(frame, jpeg, SAMPLES))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        snapshot(controller, with_map=with_map)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="round trips per block")
    parser.add_argument("--rounds", type=int, default=3, help="blocks per condition")
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity"))
    args = parser.parse_args()
    data = Path(args.data)
    truth = data / "calibration_images" / "map_bw.png"
    frames = [(f, f.image_path.read_bytes()) for f in read_recording(data / "test_dataset").frames]
    server, port = start_drive(truth)
    conditions = ("unwatched", "watched", "stalled")
    latencies = {name: [] for name in conditions}
    cpu = {name: 0.0 for name in conditions}
    reader_stats = {"events": 0, "seconds": 0.0, "bytes": 0}
    try:
        with LegacyClient("127.0.0.1", port, timeout=30) as client:
            index = 0
            for round_ in range(args.rounds):
                for name in conditions[round_ % 3:] + conditions[:round_ % 3]:
                    reader = Reader(open_stream(port)) if name == "watched" else None
                    stalled = open_stream(port, receive_buffer=4096) if name == "stalled" else None
                    if reader is not None:
                        reader.start()
                    time.sleep(0.3)  # streams connected before timing starts
                    if reader is not None:
                        reader.events = reader.bytes = 0
                    cpu_start, wall_start = process_cpu(server.pid), time.perf_counter()
                    for _ in range(args.frames):
                        frame, jpeg = frames[index % len(frames)]
                        index += 1
                        start = time.perf_counter()
                        client.send_event("telemetry", frame_telemetry(frame, jpeg, SAMPLES))
                        client.receive_event()
                        latencies[name].append(time.perf_counter() - start)
                    cpu[name] += process_cpu(server.pid) - cpu_start
                    if reader is not None:
                        reader_stats["seconds"] += time.perf_counter() - wall_start
                        reader.sock.shutdown(socket.SHUT_RDWR)
                        reader.join(5)
                        reader_stats["events"] += reader.events
                        reader_stats["bytes"] += reader.bytes
                    if stalled is not None:
                        stalled.close()
        for name in conditions:
            ms = statistics.median(latencies[name]) * 1e3
            print(f"{name:9s}: round trip median {ms:.3f} ms, rover drive CPU "
                  f"{1e3 * cpu[name] / len(latencies[name]):.3f} ms per round trip ({len(latencies[name])} frames)")
        rate = reader_stats["events"] / max(reader_stats["seconds"], 1e-9)
        print(f"watched: {rate:.1f} updates/s, {reader_stats['bytes'] / max(reader_stats['events'], 1) / 1e3:.1f} kB "
              f"per update")
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(10)
    full, light = (snapshot_cost(frames[:120], truth, with_map) for with_map in (True, False))
    per_update = (full * MAP_PERIOD_S ** -1 + light * (10 - MAP_PERIOD_S ** -1)) / 10
    print(f"snapshot build (in this process): median {full:.3f} ms with the map image, {light:.3f} ms without; "
          f"{per_update:.3f} ms per update at 10/s with the map every {MAP_PERIOD_S} s")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
