"""`rover drive` over real sockets: a simulator-faithful client against the maintained socketio 5 server.

The server runs as a real ``rover drive --port 0`` subprocess (the port it picked is read
from its log), the client is :class:`rover.sim.legacy_client.LegacyClient`, which behaves like
the Unity simulator's Socket.IO v2 client (no ``40``, client pings, 1016-byte fragments).
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import socketio
from hypothesis import given, settings
from hypothesis import strategies as st

from rover.config import Config
from rover.controller import Controller, guard_pickup
from rover.sim.legacy_client import FRAGMENT_BYTES, LegacyClient
from rover.protocol import Command, parse_telemetry
from rover.recording import frame_telemetry, read_recording
from rover.sim.simulator import parse_dotnet_float

COMMAND_KEYS = {"throttle", "brake", "steering_angle", "inset_image1", "inset_image2"}
SAFE_REPLY = {"throttle": "0.0000", "brake": "1.0000", "steering_angle": "0.0000"}
SAMPLES = ((10.5, 20.25), (150.0, 80.75))  # (x, z) of two remaining samples


class DriveProcess:
    """A ``rover drive`` subprocess on an ephemeral port; its log lines are collected."""

    def __init__(self, *args: str, cwd: Path | None = None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rover.cli", "drive", "--port", "0", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
        self.lines: list[str] = []
        self._port_found = threading.Event()
        self.port: int | None = None
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            match = re.search(r"listening on http://127\.0\.0\.1:(\d+)", line)
            if match:
                self.port = int(match.group(1))
                self._port_found.set()
        self._port_found.set()

    def wait_listening(self, timeout: float = 30.0) -> int:
        self._port_found.wait(timeout)
        if self.port is None:
            self.stop()
            raise AssertionError("rover drive did not start:\n" + "\n".join(self.lines))
        return self.port

    def get(self, path: str) -> bytes:
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}{path}", timeout=5) as response:
            return response.read()

    def status(self) -> dict:
        return json.loads(self.get("/status"))

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


@pytest.fixture(scope="module")
def frames(dataset_dir):
    """(recorded frame, raw JPEG bytes) of every 10th frame of the Udacity test dataset."""
    recording = read_recording(dataset_dir)
    assert len(recording.frames) > 200
    return [(f, f.image_path.read_bytes()) for f in recording.frames[::10]]


@pytest.fixture(scope="module")
def server(tmp_path_factory, ground_truth_path):
    config = tmp_path_factory.mktemp("config") / "server.toml"
    config.write_text("[server]\nstatus_interval = 0.2\nwarning_interval = 0.0\n")
    drive = DriveProcess("--config", str(config), "--ground-truth", str(ground_truth_path))
    drive.wait_listening()
    yield drive
    assert drive.stop() == 0, "\n".join(drive.lines)


def telemetry(frame, jpeg: bytes, culture: str = "en", **overrides) -> dict:
    """A telemetry payload as the simulator writes it: N4 strings in ``culture``, ';' separators."""
    return {**frame_telemetry(frame, jpeg, SAMPLES, culture), **overrides}


def assert_command(event: str, data: dict, culture: str = "en") -> None:
    """A reply the simulator accepts: ``data`` with numeric strings (read as the simulator's
    float.Parse does in ``culture``) and valid base64 JPEG insets."""
    assert event == "data", (event, data)
    assert set(data) == COMMAND_KEYS
    assert all(isinstance(v, str) for v in data.values())
    for key in ("throttle", "brake", "steering_angle"):
        assert math.isfinite(parse_dotnet_float(data[key], culture)), data[key]
    for key in ("inset_image1", "inset_image2"):
        if data[key]:
            raw = base64.b64decode(data[key], validate=True)
            assert cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR) is not None


def assert_safe(event: str, data: dict) -> None:
    assert event == "data", (event, data)
    assert {k: data[k] for k in SAFE_REPLY} == SAFE_REPLY


def assert_silent(client: LegacyClient, seconds: float = 0.3) -> None:
    """No further event arrives: every telemetry got exactly one reply."""
    with pytest.raises(TimeoutError):
        client.receive_event(timeout=seconds)


def raw_handshake(port: int, extra_headers: str = "") -> bytes:
    """Send a websocket upgrade like websocket-sharp's and return the raw response head."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
        sock.sendall((
            "GET /socket.io/?EIO=4&transport=websocket HTTP/1.1\r\n"
            f"Host: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            f"{extra_headers}\r\n").encode("ascii"))
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = sock.recv(4096)
            if not chunk:
                break
            head += chunk
    return head.split(b"\r\n\r\n")[0]


@pytest.mark.parametrize("extra", [
    "",
    "Sec-WebSocket-Extensions: permessage-deflate; client_max_window_bits\r\nSec-WebSocket-Protocol: chat\r\n",
], ids=["simulator-request", "client-offering-deflate-and-subprotocol"])
def test_101_response_carries_no_subprotocol_or_extensions(server, extra):
    head = raw_handshake(server.port, extra).decode("latin-1").lower()
    assert head.startswith("http/1.1 101"), head
    assert "sec-websocket-accept: s3pplmbitxaq9kygzzhzrbk+xoo=" in head
    assert "sec-websocket-protocol" not in head
    assert "sec-websocket-extensions" not in head


@pytest.mark.parametrize("culture", ["en", "de"])
def test_legacy_client_gets_exactly_one_answer_per_telemetry(server, frames, culture):
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        assert client.sid
        for frame, jpeg in frames:
            payload = telemetry(frame, jpeg, culture)
            assert len(json.dumps(payload)) > 4 * FRAGMENT_BYTES  # sent as several fragments
            client.send_event("telemetry", payload)
            assert_command(*client.receive_event(), culture)
        assert client.pong_received, "the client's engine.io ping '2' was not answered with '3'"
        assert_silent(client)


def test_pipelined_telemetry_chains_are_each_answered(server, frames):
    """The simulator keeps two or three request/response chains in flight."""
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        for frame, jpeg in frames[:3]:
            client.send_event("telemetry", telemetry(frame, jpeg))
        for _ in range(3):
            assert_command(*client.receive_event())
        assert_silent(client)


def test_server_pongs_a_bare_client_ping(server):
    with LegacyClient("127.0.0.1", server.port, timeout=5) as client:
        client.send_text("2")
        with pytest.raises(TimeoutError):
            client.receive_event(timeout=0.5)
        assert client.pong_received


def _malformed(frame, jpeg):
    good = telemetry(frame, jpeg)
    missing = dict(good)
    del missing["yaw"]
    return {
        "missing field": missing,
        "unparsable number": {**good, "speed": "fast"},
        "NaN": {**good, "pitch": "NaN"},
        "nan lower-case": {**good, "throttle": "nan"},
        "infinity": {**good, "roll": "Infinity"},
        "bad base64": {**good, "image": "not*base64!"},
        "truncated JPEG": {**good, "image": base64.b64encode(jpeg[: len(jpeg) // 2]).decode()},
        "not a JPEG": {**good, "image": base64.b64encode(b"GIF89a" + bytes(500)).decode()},
        "number instead of string": {**good, "steering_angle": 0.5},
        "list instead of string": {**good, "position": [99.67, 85.59]},
        "null field": {**good, "near_sample": None},
        "nested object": {**good, "yaw": {"value": "1"}},
        "huge value": {**good, "position": "1e300;5"},
        "huge string": {**good, "speed": "9" * 200_000},
        "huge image": {**good, "image": "A" * 3_000_000},
        "bad flag": {**good, "near_sample": "2"},
        "bad sample lists": {**good, "samples_y": "1.00"},
        "payload is a list": [good],
        "payload is a string": "telemetry",
        "payload is a number": 42,
        "payload is null": None,
    }


def test_every_malformed_kind_gets_the_safe_command_and_the_server_goes_on(server, frames):
    frame, jpeg = frames[5]
    before = server.status()["bad_telemetry"]
    cases = _malformed(frame, jpeg)
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        for kind, payload in cases.items():
            client.send_event("telemetry", payload)
            event, data = client.receive_event()
            assert event == "data" and {k: data[k] for k in SAFE_REPLY} == SAFE_REPLY, kind
            client.send_event("telemetry", telemetry(frame, jpeg))
            assert_command(*client.receive_event())
        assert_silent(client)
    assert server.status()["bad_telemetry"] - before == len(cases)
    warnings = [line for line in server.lines if "bad telemetry" in line and "WARNING" in line]
    assert any("'yaw'" in line and "missing" in line for line in warnings)
    assert any("'image'" in line for line in warnings)


def test_empty_telemetry_gets_manual_and_odd_event_shapes_are_answered(server, frames):
    frame, jpeg = frames[0]
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        client.send_event("telemetry", {})
        assert client.receive_event() == ("manual", {})
        client.send_text('42["telemetry"]')
        assert client.receive_event() == ("manual", {})
        client.send_text('42["telemetry",{},{}]')
        assert_safe(*client.receive_event())
        client.send_text("42[not json")
        client.send_text('42["unknown_event",{}]')
        client.send_event("telemetry", telemetry(frame, jpeg))
        assert_command(*client.receive_event())
        assert_silent(client)


def test_reconnect_keeps_the_mission_state(server, frames):
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        for frame, jpeg in frames[:5]:
            client.send_event("telemetry", telemetry(frame, jpeg))
            assert_command(*client.receive_event())
    first = server.status()
    first_map = cv2.imdecode(np.frombuffer(server.get("/map"), np.uint8), cv2.IMREAD_UNCHANGED)
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        for frame, jpeg in frames[5:8]:
            client.send_event("telemetry", telemetry(frame, jpeg))
            assert_command(*client.receive_event())
    second = server.status()
    assert second["frames"] == first["frames"] + 3
    assert second["samples_total"] == first["samples_total"] == len(SAMPLES)
    assert second["mission_time"] >= first["mission_time"]
    second_map = cv2.imdecode(np.frombuffer(server.get("/map"), np.uint8), cv2.IMREAD_UNCHANGED)
    seen_first, seen_second = first_map.any(axis=2), second_map.any(axis=2)
    assert np.count_nonzero(seen_first) > 0
    assert np.count_nonzero(seen_first & seen_second) >= 0.9 * np.count_nonzero(seen_first)  # map not reset


def test_map_and_status_endpoints(server, frames):
    frame, jpeg = frames[10]
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        client.send_event("telemetry", telemetry(frame, jpeg, time="12.5000"))
        assert_command(*client.receive_event())
    status = server.status()
    assert status["mission_time"] == 12.5
    assert (status["x"], status["y"]) == (pytest.approx(frame.x, abs=1e-4), pytest.approx(frame.y, abs=1e-4))
    for key in ("frames", "mode", "samples_located", "samples_collected", "bad_telemetry"):
        assert key in status
    assert 0 <= status["mapped_pct"] <= 100 and 0 <= status["fidelity_pct"] <= 100
    png = server.get("/map")
    assert png.startswith(b"\x89PNG")
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert bgr.shape == (200, 200, 3) and bgr.dtype == np.uint8
    rgb = bgr[..., ::-1]  # channels obstacle, rock, navigable
    rows, cols = np.nonzero(rgb[..., 2])
    assert rows.size > 0
    assert abs(np.median(cols) - frame.x) < 40 and abs(np.median(rows) - frame.y) < 40  # row = y, col = x


def test_tool_endpoints_refuse_other_paths_and_methods(server):
    def request(path: str, method: str = "GET"):
        try:
            with urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{server.port}{path}", method=method),
                                        timeout=5) as response:
                return response.status, dict(response.headers), response.read()
        except urllib.error.HTTPError as exc:
            return exc.code, dict(exc.headers), exc.read()

    assert request("/nowhere")[0] == 404
    status, headers, _ = request("/status", "POST")
    assert status == 405 and {"GET", "HEAD"} <= {m.strip() for m in headers["Allow"].split(",")} and \
        "POST" not in headers["Allow"]
    status, headers, body = request("/status", "HEAD")
    assert status == 200 and headers["Content-Type"] == "application/json" and body == b""
    status, headers, body = request("/status")
    assert int(headers["Content-Length"]) == len(body) and json.loads(body)["frames"] >= 0


def _status_lines(server) -> list[str]:
    return [line for line in server.lines if re.search(r"fps \d+\.\d \| ", line)]


def test_status_lines_are_rate_limited_and_eventlet_warning_hidden(server, frames):
    before = len(_status_lines(server))
    sent = 0
    frame, jpeg = frames[0]
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        start = time.monotonic()
        while time.monotonic() - start < 1.2:
            client.send_event("telemetry", telemetry(frame, jpeg))
            assert_command(*client.receive_event())
            sent += 1
        elapsed = time.monotonic() - start
    time.sleep(0.1)  # let the log pipe drain
    lines = _status_lines(server)[before:]
    assert 1 <= len(lines) <= elapsed / 0.2 + 1, lines  # server.status_interval = 0.2 s
    assert sent > 2 * len(lines)
    assert "mapped" in lines[-1] and "fidelity" in lines[-1] and "samples located" in lines[-1]
    assert not any("Eventlet is deprecated" in line for line in server.lines)


def test_pickup_only_when_near_stopped_and_not_busy(server, frames):
    frame, jpeg = frames[0]
    unsafe = [dict(near_sample="0"), dict(near_sample="1", speed="0.5000"),
              dict(near_sample="1", picking_up="1"), dict(near_sample="1", speed="-0.2000")]
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        for overrides in unsafe:
            client.send_event("telemetry", telemetry(frame, jpeg, **{"speed": "0.0000", **overrides}))
            event, data = client.receive_event()
            assert event != "pickup", overrides
            assert_command(event, data)


def _parsed(frame, jpeg, **overrides):
    return parse_telemetry(telemetry(frame, jpeg, **overrides))


def test_guard_pickup_lets_only_a_safe_pickup_through(frames):
    frame, jpeg = frames[0]
    pickup = Command(pickup=True)
    assert guard_pickup(pickup, _parsed(frame, jpeg, near_sample="1", speed="0.0000")).pickup
    for overrides in (dict(near_sample="0"), dict(near_sample="1", speed="0.3000"),
                      dict(near_sample="1", speed="0.0000", picking_up="1")):
        assert not guard_pickup(pickup, _parsed(frame, jpeg, **overrides)).pickup, overrides
    drive = Command(throttle=0.2, steer=3.0)
    assert guard_pickup(drive, _parsed(frame, jpeg)) == drive


def test_python_socketio_5_client_connects_and_gets_answers(server, frames):
    replies = []
    received = threading.Event()
    client = socketio.Client()

    @client.on("data")
    def on_data(data):
        replies.append(data)
        received.set()

    client.connect(f"http://127.0.0.1:{server.port}", transports=["websocket"], wait_timeout=10)
    try:
        for frame, jpeg in frames[:3]:
            received.clear()
            client.emit("telemetry", telemetry(frame, jpeg))
            assert received.wait(10)
    finally:
        client.disconnect()
    assert len(replies) == 3
    for data in replies:
        assert_command("data", data)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=30),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=12), children, max_size=4),
    max_leaves=12)


CONTROLLER = Controller(Config())


@settings(max_examples=300, deadline=None)
@given(st.one_of(JSON_VALUES, st.dictionaries(
    st.sampled_from(["steering_angle", "throttle", "brake", "speed", "position", "pitch", "yaw", "roll",
                     "near_sample", "picking_up", "sample_count", "samples_x", "samples_y", "image", "time"]),
    JSON_VALUES | st.text(max_size=20), max_size=15)))
def test_controller_handle_never_raises_and_always_answers_with_strings(payload):
    event, data = CONTROLLER.handle(payload)
    assert event in ("data", "manual")
    assert all(isinstance(v, str) for v in data.values())
    if event == "data":
        assert {k: data[k] for k in SAFE_REPLY} == SAFE_REPLY


def test_controller_mission_clock_and_status_interval(frames):
    wall = [100.0]
    controller = Controller(Config(), clock=lambda: wall[0])
    frame, jpeg = frames[0]
    controller.handle(telemetry(frame, jpeg))
    assert controller.state.mission_time == 0.0
    assert controller.poll_status_line() is None  # starts the interval
    for _ in range(4):
        wall[0] += 0.25
        controller.handle(telemetry(frame, jpeg))
    assert controller.state.mission_time == pytest.approx(1.0)
    line = controller.poll_status_line()
    assert line is not None and controller.fps == pytest.approx(4.0)
    assert controller.poll_status_line() is None  # at most one line per interval
    controller.handle(telemetry(frame, jpeg, time="42.0000"))
    assert controller.state.mission_time == 42.0


def test_record_writes_a_recording_that_reads_back_equal(tmp_path, frames):
    target = tmp_path / "rec"
    target.mkdir()
    (target / "notes.txt").write_text("an earlier run")
    refused = subprocess.run([sys.executable, "-m", "rover.cli", "drive", "--port", "0", "--record", str(target)],
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2
    assert "not empty" in refused.stderr and "--force" in refused.stderr
    drive = DriveProcess("--record", str(target), "--force")
    port = drive.wait_listening()
    sent = frames[:6]
    try:
        with LegacyClient("127.0.0.1", port, timeout=10) as client:
            for frame, jpeg in sent:
                client.send_event("telemetry", telemetry(frame, jpeg))
                assert_command(*client.receive_event())
            client.send_event("telemetry", {**telemetry(*sent[0]), "yaw": "bad"})
            assert_safe(*client.receive_event())
    finally:
        assert drive.stop() == 0, "\n".join(drive.lines)
    recording = read_recording(target)
    assert recording.skipped == []
    assert len(recording.frames) == len(sent)
    for got, (frame, jpeg) in zip(recording.frames, sent):
        expected = parse_telemetry(telemetry(frame, jpeg))
        for name in ("steering_angle", "throttle", "brake", "speed", "x", "y", "pitch", "yaw", "roll"):
            assert getattr(got, name) == getattr(expected, name), name
        assert got.image_path.read_bytes() == jpeg
    assert (target / "notes.txt").exists()


def test_drive_refuses_a_busy_port():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "rover.cli", "drive", "--port", str(port)],
                                capture_output=True, text=True, timeout=60, env={**os.environ})
    assert result.returncode == 1
    assert f"cannot listen on 127.0.0.1:{port}" in result.stderr


def test_a_message_over_the_size_limit_drops_only_that_connection(server, frames):
    frame, jpeg = frames[0]
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        client.send_event("telemetry", telemetry(frame, jpeg, image="A" * 8_100_000))  # > server.max_message_bytes
        with pytest.raises(ConnectionError):
            client.receive_event(timeout=10)
    with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
        client.send_event("telemetry", telemetry(frame, jpeg))
        assert_command(*client.receive_event())


@pytest.mark.parametrize("args, message", [
    (["--ground-truth", "/nonexistent/map.png"], "--ground-truth: /nonexistent/map.png: cannot read"),
    (["--ground-truth", "{grid}"], "expected 200x200"),
    (["--port", "70000"], "--port: 70000 is not a TCP port"),
])
def test_drive_argument_errors_exit_2_naming_the_option(calibration_dir, args, message):
    args = [a.format(grid=calibration_dir / "example_grid1.jpg") for a in args]
    result = subprocess.run([sys.executable, "-m", "rover.cli", "drive", *args],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert message in result.stderr
    assert "WARN" not in result.stderr  # no OpenCV noise


def test_status_counts_located_samples_not_rock_sightings():
    """Two sightings of one sample and a stray detection locate one sample of two (3 m rule)."""
    controller = Controller(Config())
    controller.state.sample_positions = ((50.0, 60.0), (120.0, 30.0))
    controller.state.rocks_located = [(51.0, 61.0), (49.5, 58.2), (80.0, 80.0)]
    assert controller.status()["samples_located"] == 1
