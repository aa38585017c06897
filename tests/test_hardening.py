"""Issue 12's attacks on ``rover drive``, each on a real socket on 127.0.0.1 against a real subprocess.

Raw frames come from benchmarks/fuzz_server.py's :class:`RawClient` (the fuzz campaign's own
client), the simulator's side from :class:`rover.sim.legacy_client.LegacyClient`.
"""

from __future__ import annotations

import importlib.util
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rover.cli import main
from rover.sim.legacy_client import LegacyClient
from test_server import SAFE_REPLY, DriveProcess, assert_command, frames, telemetry  # noqa: F401 (fixture)

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("fuzz_server", REPO / "benchmarks" / "fuzz_server.py")
fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzz)

LIMIT = 1_000_000  # server.max_message_bytes of the test server
CONFIG = f"""[server]
max_message_bytes = {LIMIT}
max_connections = 100
handshake_timeout = 1.5
send_queue_limit = 8
warning_interval = 60.0
"""


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    config = tmp_path_factory.mktemp("hardening") / "server.toml"
    config.write_text(CONFIG)
    process = DriveProcess("--config", str(config))
    process.wait_listening()
    yield process
    assert process.stop() == 0, "\n".join(process.lines)


@pytest.fixture(scope="module")
def good(frames):
    frame, jpeg = frames[3]
    return telemetry(frame, jpeg)


def peak_rss_mb(pid: int) -> float:
    return fuzz.memory_kb(pid)["VmHWM"] / 1024


def replies_then_ack(client, wire: bytes, good: dict, ack: int) -> list[dict]:
    """Send ``wire``, then a telemetry with ack id ``ack``; the replies read before that ack."""
    client.send(wire)
    client.send(fuzz.text_message(fuzz.event_text(good, ack)))
    replies = []
    for _, packet in client.read_until_ack(ack, timeout=20):
        assert fuzz.reply_problem(packet) is None, packet[:100]
        replies.append(json.loads(packet[2:]))
    return replies


def test_a_fragmented_message_past_the_limit_closes_with_1009_before_it_is_buffered(drive, good):
    before = peak_rss_mb(drive.proc.pid)
    message = fuzz.event_text({"image": "A" * (32 * LIMIT)}).encode()  # 32 MB in 16 KiB fragments
    client = fuzz.RawClient(drive.port).connect()
    client.send_watching(fuzz.fragmented(1, message, iter(lambda: 16384, None)))
    assert client.read_until_close(20) == 1009
    client.close()
    assert peak_rss_mb(drive.proc.pid) - before < 30  # the limit (1 MB) and reads, not 32 MB
    client = fuzz.RawClient(drive.port).connect()
    assert len(replies_then_ack(client, b"", good, 1)) == 1
    client.close()


def test_binary_packets_are_refused_and_the_next_telemetry_is_answered(drive, good):
    client = fuzz.RawClient(drive.port).connect()
    body = fuzz.event_text(good)[2:]
    attacks = [fuzz.text_message("451-" + body.replace('"image":', '"image":{"_placeholder":true,"num":0},"x":', 1)),
               fuzz.text_message("45" + body), fuzz.text_message("46[]"), fuzz.text_message("461-[]"),
               fuzz.client_frame(2, b"\x00\x01binary"), fuzz.text_message("b" + "QUJD")]
    for ack, wire in enumerate(attacks, start=1):
        replies = replies_then_ack(client, wire, good, ack)
        assert len(replies) == 1 and replies[0][0] == "data", ack
    client.close()


@pytest.mark.parametrize("raw", ["NaN", '"\\ud83d"', '"x\\udc00"', "1e999", "-Infinity", "[" * 5000 + "]" * 5000])
def test_json_orjson_refuses_gets_the_safe_command(drive, good, raw):
    client = fuzz.RawClient(drive.port).connect()
    text = fuzz.event_text({**good, "speed": "__RAW__"}).replace('"__RAW__"', raw)
    replies = replies_then_ack(client, fuzz.text_message(text), good, 1)
    assert len(replies) == 2
    assert replies[0][0] == "data" and {k: replies[0][1][k] for k in SAFE_REPLY} == SAFE_REPLY
    client.close()


@pytest.mark.parametrize("text", ['42["telemetry",{"speed":', '42["telemetry"' + ",{" * 10, '42["telemetry",{}]x'])
def test_a_telemetry_event_with_broken_json_is_still_answered(drive, good, text):
    client = fuzz.RawClient(drive.port).connect()
    replies = replies_then_ack(client, fuzz.text_message(text), good, 1)
    assert len(replies) == 2 and {k: replies[0][1][k] for k in SAFE_REPLY} == SAFE_REPLY
    client.close()


@pytest.mark.parametrize("wire", [fuzz.client_frame(1, b""), fuzz.text_message("x"), fuzz.text_message("7"),
                                  fuzz.text_message("9{}"), fuzz.text_message("\ufeff42[]"), fuzz.text_message("0")],
                         ids=["empty", "x", "7", "9", "bom", "client-open"])
def test_odd_frames_are_ignored_without_an_http_500_in_the_websocket(drive, good, wire):
    client = fuzz.RawClient(drive.port).connect()
    replies = replies_then_ack(client, wire, good, 1)  # a 500 in the stream raises Malformed
    assert len(replies) == 1
    client.close()


def _half_requests(port: int, count: int) -> list[socket.socket]:
    sockets = []
    for _ in range(count):
        sock = socket.create_connection(("127.0.0.1", port))
        sock.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1")
        sockets.append(sock)
    return sockets


def _closed_by_server(sock: socket.socket, timeout: float) -> bool:
    sock.settimeout(timeout)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except socket.timeout:
        return False


def test_half_sent_requests_are_closed_after_the_handshake_timeout(drive):
    """A request head trickled a byte at a time never trips a per-read timeout; the deadline holds."""
    sockets = _half_requests(drive.port, 20)
    start = time.monotonic()
    try:
        open_ = list(sockets)
        while open_ and time.monotonic() - start < 8.0:
            time.sleep(0.3)
            for sock in list(open_):
                try:
                    sock.sendall(b"0")
                except OSError:
                    open_.remove(sock)
        assert not open_
        assert time.monotonic() - start < 4.0  # handshake_timeout 1.5 s
    finally:
        for sock in sockets:
            sock.close()
    assert drive.status()["connections"]["timed_out"] >= 20


def test_a_flood_of_idle_connections_neither_locks_out_nor_drops_the_simulator(drive, frames):
    frame, jpeg = frames[0]
    with LegacyClient("127.0.0.1", drive.port, timeout=10) as simulator:
        simulator.send_event("telemetry", telemetry(frame, jpeg))
        assert_command(*simulator.receive_event())
        flood = _half_requests(drive.port, 1100)  # more than eventlet's 1024 green threads
        try:
            with LegacyClient("127.0.0.1", drive.port, timeout=10) as newcomer:
                newcomer.send_event("telemetry", telemetry(frame, jpeg))
                assert_command(*newcomer.receive_event())
            for _ in range(3):  # the connection carrying telemetry is the last one closed at the cap
                simulator.send_event("telemetry", telemetry(frame, jpeg))
                assert_command(*simulator.receive_event())
            status = drive.status()
            assert status["connections"]["open"] <= 100 and status["connections"]["closed_at_cap"] >= 1000
        finally:
            for sock in flood:
                sock.close()


def test_a_client_that_never_reads_is_disconnected_and_others_are_answered(drive, frames):
    frame, jpeg = frames[0]
    reader_less = fuzz.RawClient(drive.port, rcvbuf=4096).connect()
    reader_less.sock.settimeout(10)
    wire = fuzz.text_message(fuzz.event_text(telemetry(frame, jpeg)))
    sent = 0
    with LegacyClient("127.0.0.1", drive.port, timeout=10) as simulator:
        try:
            for sent in range(1, 601):
                reader_less.sock.sendall(wire)
                if sent % 50 == 0:
                    simulator.send_event("telemetry", telemetry(frame, jpeg))
                    assert_command(*simulator.receive_event())
        except OSError:
            pass  # the server shut the connection down
        received = 0
        try:
            while True:
                reader_less.next_packet(timeout=10)
                received += 1
        except fuzz.Closed:
            pass
        assert received < sent
        simulator.send_event("telemetry", telemetry(frame, jpeg))
        assert_command(*simulator.receive_event())
    reader_less.close()
    assert drive.status()["bad_packets"]["client does not read its replies"] >= 1


def _http(port: int, path: str, host: str, origin: str | None = None, upgrade: bool = False) -> int | None:
    request = fuzz.upgrade_request(port, host=host, origin=origin, path=path) if upgrade else (
        f"GET {path} HTTP/1.1\r\nHost: {host}\r\n" + (f"Origin: {origin}\r\n" if origin else "") +
        "Connection: close\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(request)
        return fuzz.http_status(sock.recv(4096))


@pytest.mark.parametrize("path, upgrade", [("/status", False), ("/map", False), ("/nowhere", False),
                                           ("/", False), ("/dashboard/dashboard.js", False),
                                           ("/dashboard/state", False), ("/dashboard/events", False),
                                           ("/socket.io/?EIO=4&transport=polling", False),
                                           (fuzz.SOCKET_IO_PATH, True)])
def test_dns_rebinding_is_refused_on_every_route(drive, path, upgrade):
    port = drive.port
    assert _http(port, path, f"evil.example:{port}", f"http://evil.example:{port}", upgrade) == 403
    assert _http(port, path, f"evil.example:{port}", None, upgrade) == 403
    assert _http(port, path, f"127.0.0.1:{port + 1}", None, upgrade) == 403  # another port is another server
    assert _http(port, path, f"127.0.0.1:{port}", "http://evil.example", upgrade) == 403
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", f"LOCALHOST:{port}"):
        assert _http(port, path, host, f"http://{host}", upgrade) not in (403, None), host


def test_allowed_hosts_add_the_host_option():
    from rover.server_guard import allowed_hosts

    assert "0.0.0.0:4567" in allowed_hosts(4567, "0.0.0.0")
    assert "[fe80::1]:4567" in allowed_hosts(4567, "fe80::1")
    assert "evil.example:4567" not in allowed_hosts(4567)
    assert "localhost" in allowed_hosts(80) and "localhost" not in allowed_hosts(4567)


def test_bad_packets_are_logged_once_per_kind_and_counted_in_status(drive, good):
    client = fuzz.RawClient(drive.port).connect()
    before = drive.status()["bad_packets"]
    kinds = {"empty websocket message": fuzz.client_frame(1, b""),
             "binary Socket.IO packet (45/46)": fuzz.text_message("45[]"),
             "undecodable Socket.IO packet": fuzz.text_message("42[not json"),
             "unknown engine.io packet type": fuzz.text_message("x")}
    for _ in range(100):
        client.send(b"".join(kinds.values()))
    replies = replies_then_ack(client, b"", good, 1)
    assert len(replies) == 1
    counts = drive.status()["bad_packets"]
    for kind in kinds:
        assert counts[kind] - before.get(kind, 0) == 100, kind
        assert sum(f"bad packet: {kind} (" in line for line in drive.lines) <= 1, kind  # warning_interval 60 s
    assert not any("Traceback" in line for line in drive.lines)
    client.close()


def test_record_into_a_folder_with_separators_in_its_name_replays_every_frame(tmp_path, frames):
    target = tmp_path / "run;2\nnight"
    recorder = DriveProcess("--record", str(target))
    port = recorder.wait_listening()
    try:
        with LegacyClient("127.0.0.1", port, timeout=10) as client:
            for frame, jpeg in frames[:4]:
                client.send_event("telemetry", telemetry(frame, jpeg))
                assert_command(*client.receive_event())
    finally:
        assert recorder.stop() == 0, "\n".join(recorder.lines)
    rows = (target / "robot_log.csv").read_text().splitlines()[1:]
    assert len(rows) == 4 and all(row.startswith("IMG/robocam_") for row in rows)
    result = subprocess.run([sys.executable, "-m", "rover.cli", "replay", str(target), "--no-video",
                             "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("4 of 4 frames used")


@pytest.mark.parametrize("name", ["x" * 300, "a-file/run"], ids=["300-characters", "under-a-file"])
def test_record_into_an_unusable_folder_name_exits_2_with_a_clear_error(tmp_path, caplog, name):
    (tmp_path / "a-file").write_text("not a folder")
    assert main(["drive", "--port", "0", "--record", str(tmp_path) + "/" + name]) == 2  # before it listens
    assert "--record" in caplog.text and "cannot write a recording" in caplog.text


HOSTILE_CONFIGS = {
    "deep": ("x = " + "[" * 5000 + "]" * 5000, "nested too deeply"),
    "huge-int": ("[server]\nport = " + "9" * 5000, "not valid TOML"),
    "world-size": ("[mapping]\nworld_size = 1000000", "mapping.world_size must be within"),
    "message-limit": ("[server]\nmax_message_bytes = 100000000000", "server.max_message_bytes must be within"),
    "connections": ("[server]\nmax_connections = 1000000", "server.max_connections must be within"),
    "long-list": ("[decision]\nrecovery_turn = [" + "1.0, " * 5000 + "1.0]", "at most 1000"),
    "nested-value": ("[decision]\nthrottle = " + "[" * 100 + "]" * 100, "decision.throttle: expected a number"),
}


@pytest.mark.parametrize("kind", HOSTILE_CONFIGS)
def test_hostile_config_files_exit_2_with_a_clear_error(tmp_path, caplog, kind):
    toml, message = HOSTILE_CONFIGS[kind]
    config = tmp_path / "hostile.toml"
    config.write_text(toml)
    assert main(["config", "show", "--config", str(config)]) == 2
    assert message in caplog.text and len(caplog.text) < 2000


@pytest.mark.parametrize("kind", ["deep", "world-size"])
def test_rover_drive_refuses_a_hostile_config_before_it_allocates(tmp_path, kind):
    toml, message = HOSTILE_CONFIGS[kind]
    config = tmp_path / "hostile.toml"
    config.write_text(toml)
    result = subprocess.run([sys.executable, "-m", "rover.cli", "drive", "--port", "0", "--config", str(config)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr


def _recording(root: Path, rows: list[str], images: bool = True) -> Path:
    root.mkdir()
    if images:
        (root / "IMG").mkdir()
    (root / "robot_log.csv").write_text("\n".join(
        ["Path;SteerAngle;Throttle;Brake;Speed;X_Position;Y_Position;Pitch;Yaw;Roll", *rows]) + "\n")
    return root


@pytest.mark.parametrize("kind", ["header-only", "junk-rows", "no-IMG"])
def test_replay_with_no_usable_frame_exits_2_saying_so(tmp_path, caplog, kind):
    row = "IMG/robocam_1.jpg;0;0;0;0;99.6;85.5;0;56.8;0"
    rows = {"header-only": [], "junk-rows": ["junk;" * 9 + "junk"] * 100_000 + ["\x00" * 50], "no-IMG": [row] * 5}
    data = _recording(tmp_path / "rec", rows[kind], images=kind != "no-IMG")
    assert main(["replay", str(data), "--no-video", "--out", str(tmp_path / "out")]) == 2
    assert "no usable frame" in caplog.text
