"""A seeded fuzz campaign against a real ``rover drive``: what a broken or hostile client can do to it.

Starts ``rover drive --port 0`` as a subprocess and runs ``--cases`` cases drawn from six families
with a seeded random generator, over raw sockets on 127.0.0.1 (every frame built here, masked as a
client's must be):

* fields: one good telemetry with a field dropped, retyped or given a hostile value (N4 in both
  cultures, NaN / Infinity / lone surrogates / 1e999 as raw JSON literals, huge numbers and strings,
  broken or oversized images, extra and duplicate keys, deep nesting, a payload that is not an object);
* framing: Socket.IO / engine.io packets of every type and malformed prefix (``45``/``451-`` binary
  events, ``4x``, empty messages, unknown types, acks, namespaces, truncated JSON) before a telemetry;
* fragmentation: a telemetry in random fragment sizes (zero-length ones too) with pings and pongs
  in between;
* oversize: messages up to ``--max-bytes`` (16 MB) above the server's limit, whole or in 1 KiB /
  64 KiB fragments, which must close the line with 1009;
* encodings: invalid UTF-8, unmasked frames, RSV bits, reserved opcodes, long control frames,
  stray continuations (each must close with RFC 6455's status), a BOM before the packet, binary frames;
* connection faults, on sockets of their own: half-sent handshakes, resets mid-frame, bad upgrade
  requests, foreign Host / Origin headers, a client that never reads, bursts of idle connections.

Every case but a closing one ends with a telemetry carrying an ack id, so the replies a case
produced are exactly the events read before that ack. A telemetry-shaped event (a ``42`` packet
whose JSON starts ``["telemetry"``) must get one reply, which must be what the simulator accepts
(``data`` with numeric strings and base64 JPEG insets, ``manual`` or ``pickup``). A bystander
client drives good telemetry through the whole campaign and must be answered every time.

Prints cases, replies, missing replies, malformed replies, wrong close statuses, crashes, the
reply latency percentiles, the server's RSS growth and peak, and its log volume.

    python benchmarks/fuzz_server.py --cases 10000 --seed 1 [--max-bytes 16000000] [--json]
"""

from __future__ import annotations

import argparse
import base64
import binascii
import collections
import json
import math
import os
import random
import re
import resource
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from rover.protocol import encode_telemetry
from rover.recording import frame_telemetry, read_recording
from rover.sim.legacy_client import LegacyClient, client_frame

REPO = Path(__file__).resolve().parent.parent
SOCKET_IO_PATH = "/socket.io/?EIO=4&transport=websocket"
LIMIT = 8_000_000  # the server's max_message_bytes in this campaign (the shipped default)
TELEMETRY_SHAPED = re.compile(r'42\d*\[\s*"telemetry"')
FIELDS = ("steering_angle", "throttle", "brake", "speed", "position", "pitch", "yaw", "roll", "near_sample",
          "picking_up", "sample_count", "samples_x", "samples_y", "image")


class Closed(ConnectionError):
    """The server closed the connection; ``code`` is its close status (None: no close frame)."""

    def __init__(self, code: int | None):
        super().__init__(f"closed by the server (status {code})")
        self.code = code


class Malformed(ValueError):
    """Bytes from the server that are not a websocket frame a client can read."""


def fragmented(opcode: int, payload: bytes, sizes) -> bytes:
    """``payload`` as a data message cut at ``sizes`` (an iterator of fragment lengths)."""
    pieces, pos = [], 0
    while pos < len(payload) or not pieces:
        size = next(sizes)
        pieces.append(payload[pos:pos + size])
        pos += size
    return b"".join(client_frame(opcode if i == 0 else 0, piece, fin=i == len(pieces) - 1)
                    for i, piece in enumerate(pieces))


def text_message(text: str | bytes, fragment_bytes: int = 1016) -> bytes:
    """A text message as the simulator sends it: 1016-byte masked fragments."""
    raw = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
    return fragmented(1, raw, iter(lambda: fragment_bytes, None))


def upgrade_request(port: int, host: str | None = None, origin: str | None = None, path: str = SOCKET_IO_PATH,
                    extra: str = "") -> bytes:
    lines = [f"GET {path} HTTP/1.1", f"Host: {host or f'127.0.0.1:{port}'}", "Upgrade: websocket",
             "Connection: Upgrade", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    return ("\r\n".join(lines) + "\r\n" + extra + "\r\n").encode("latin-1")


def ready(sock: socket.socket, timeout: float, write: bool = False) -> tuple[bool, bool]:
    """(readable, writable) within ``timeout`` s; poll, not select, which fails above descriptor 1023."""
    poller = select.poll()
    poller.register(sock, select.POLLIN | (select.POLLOUT if write else 0))
    events = 0
    for _, mask in poller.poll(max(timeout, 0) * 1000):
        events |= mask
    return bool(events & (select.POLLIN | select.POLLHUP | select.POLLERR)), bool(events & select.POLLOUT)


def http_status(head: bytes) -> int | None:
    match = re.match(rb"HTTP/1\.[01] (\d{3})", head)
    return int(match.group(1)) if match else None


class RawClient:
    """A websocket client built from raw frames, that reads the server's frames itself.

    ``connect()`` sends the simulator's upgrade request and reads the engine.io OPEN; then
    ``send(bytes)`` writes anything and ``next_event()`` / ``wait_ack()`` read engine.io packets,
    answering server pings. Every server frame is checked: a non-frame (an HTTP response written
    into the websocket) or a binary frame raises :class:`Malformed`; a close raises :class:`Closed`.
    """

    def __init__(self, port: int, timeout: float = 20.0, rcvbuf: int | None = None):
        self.port = port
        self.timeout = timeout
        self.rcvbuf = rcvbuf
        self.sock: socket.socket | None = None
        self.buffer = bytearray()
        self.head = b""

    def connect(self, request: bytes | None = None) -> RawClient:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if self.rcvbuf:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
        sock.settimeout(self.timeout)
        sock.connect(("127.0.0.1", self.port))
        self.sock = sock
        sock.sendall(request or upgrade_request(self.port))
        while b"\r\n\r\n" not in self.buffer:
            self._fill(self.timeout)
        end = self.buffer.index(b"\r\n\r\n") + 4
        self.head, self.buffer = bytes(self.buffer[:end]), self.buffer[end:]
        if http_status(self.head) != 101:
            raise Closed(None)
        packet = self.next_packet()
        if not packet.startswith("0{"):
            raise Malformed(f"expected OPEN, got {packet[:40]!r}")
        return self

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError:
            raise Closed(None) from None

    def send_watching(self, data: bytes) -> None:
        """Send ``data`` while reading what the server sends, and stop once it has closed the line.

        A server that closes early (1009 above its size limit) then resets the connection, which on
        Linux discards whatever the client had not read yet, close frame included; reading as we
        write keeps it.
        """
        view, pos = memoryview(data), 0
        while pos < len(data):
            readable, writable = ready(self.sock, self.timeout, write=True)
            if readable:
                try:
                    chunk = self.sock.recv(1 << 20)
                except OSError:
                    chunk = b""
                if not chunk:
                    return
                self.buffer += chunk
                if any(opcode == 8 for opcode in self._frame_opcodes()):
                    return
            elif writable:
                try:
                    pos += self.sock.send(view[pos:pos + (1 << 16)])
                except OSError:
                    return
            else:
                raise TimeoutError("the server neither reads nor writes")

    def _frame_opcodes(self):
        """Opcodes of the complete frames in the buffer (without consuming them)."""
        data, pos = self.buffer, 0
        while pos + 2 <= len(data):
            length, header = data[pos + 1] & 0x7F, 2
            if length >= 126:
                header = 4 if length == 126 else 10
                if pos + header > len(data):
                    return
                length = int.from_bytes(data[pos + 2:pos + header], "big")
            if pos + header + length > len(data):
                return
            yield data[pos] & 0x0F
            pos += header + length

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _fill(self, timeout: float) -> None:
        if not ready(self.sock, timeout)[0]:
            raise TimeoutError("nothing from the server")
        try:
            chunk = self.sock.recv(1 << 20)
        except OSError:
            chunk = b""
        if not chunk:
            raise Closed(None)
        self.buffer += chunk

    def next_frame(self, timeout: float) -> tuple[int, bytes]:
        deadline = time.monotonic() + timeout
        while True:
            frame = self._parse_frame()
            if frame is not None:
                return frame
            self._fill(deadline - time.monotonic())

    def _parse_frame(self) -> tuple[int, bytes] | None:
        data = self.buffer
        if len(data) < 2:
            return None
        first, second = data[0], data[1]
        if first & 0x70 or second & 0x80 or (first & 0x0F) not in (0, 1, 2, 8, 9, 10) or not first & 0x80:
            raise Malformed(f"not a server frame: {bytes(data[:40])!r}")
        length, header = second & 0x7F, 2
        if length >= 126:
            header = 4 if length == 126 else 10
            if len(data) < header:
                return None
            length = int.from_bytes(data[2:header], "big")
        if len(data) < header + length:
            return None
        payload = bytes(data[header:header + length])
        del data[:header + length]
        return first & 0x0F, payload

    def next_packet(self, timeout: float | None = None) -> str:
        """The next engine.io text packet; pings answered, pongs skipped."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            opcode, payload = self.next_frame(deadline - time.monotonic())
            if opcode == 8:
                raise Closed(int.from_bytes(payload[:2], "big") if len(payload) >= 2 else None)
            if opcode in (9, 10):
                if opcode == 9:
                    self.send(client_frame(10, payload))
                continue
            if opcode != 1:
                raise Malformed(f"binary frame from the server ({len(payload)} bytes)")
            try:
                text = payload.decode("utf-8")
            except UnicodeDecodeError:
                raise Malformed("server text frame is not UTF-8") from None
            if text == "2":
                self.send(client_frame(1, b"3"))
                continue
            return text

    def read_until_ack(self, ack: int, timeout: float | None = None) -> list[tuple[float, str]]:
        """(arrival time, packet) of every ``42`` event before the ack ``43<ack>``."""
        events = []
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            packet = self.next_packet(deadline - time.monotonic())
            if packet.startswith("42"):
                events.append((time.monotonic(), packet))
            elif packet.startswith(f"43{ack}["):
                return events

    def read_until_close(self, timeout: float) -> int | None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.next_packet(deadline - time.monotonic())
            except Closed as exc:
                return exc.code


def reply_problem(packet: str) -> str | None:
    """Why a ``42`` reply would choke the simulator, or None (sim-facts §5-§6)."""
    try:
        value = json.loads(packet[2:])
    except ValueError:
        return "reply is not JSON"
    if not (isinstance(value, list) and len(value) == 2 and isinstance(value[1], dict)):
        return f"reply is not [name, object]: {packet[:60]!r}"
    name, data = value
    if name in ("manual", "pickup"):
        return None
    if name != "data":
        return f"unknown reply {name!r}"
    if not all(isinstance(v, str) for v in data.values()):
        return "a reply value is not a string"
    for key in ("throttle", "brake", "steering_angle"):
        try:
            number = float(data[key].replace(",", "."))
        except (KeyError, ValueError):
            return f"reply {key} missing or not a number"
        if not math.isfinite(number):
            return f"reply {key} not finite"
    for key in ("inset_image1", "inset_image2"):
        inset = data.get(key, "")
        if inset:
            try:
                raw = base64.b64decode(inset, validate=True)
            except (binascii.Error, ValueError):
                return f"{key} is not base64"
            if not raw.startswith(b"\xff\xd8"):
                return f"{key} is not a JPEG"
    return None


class Telemetry:
    """Good telemetry payloads: real frames when the Udacity dataset is there, else a rendered one."""

    def __init__(self, data: Path):
        self.payloads = []
        try:
            recording = read_recording(data)
            for frame in recording.frames[::25]:
                self.payloads.append(frame_telemetry(frame, frame.image_path.read_bytes(), [(10.5, 20.25)]))
        except (OSError, ValueError):
            pass
        if not self.payloads:
            image = np.full((160, 320, 3), (200, 180, 160), np.uint8)
            image[:60] = (90, 70, 60)
            jpeg = cv2.imencode(".jpg", image)[1].tobytes()
            self.payloads.append(encode_telemetry(
                steering_angle=0, throttle=0, brake=0, speed=0, x=99.67, y=85.59, pitch=0, yaw=56.8, roll=0,
                near_sample=False, picking_up=False, samples=[(10.5, 20.25)],
                image=base64.b64encode(jpeg).decode()))

    def pick(self, rng: random.Random) -> dict:
        return dict(rng.choice(self.payloads))


def event_text(payload, ack: int | None = None) -> str:
    return f"42{'' if ack is None else ack}" + json.dumps(["telemetry", payload], separators=(",", ":"),
                                                           ensure_ascii=False)


HOSTILE_VALUES = [None, True, 0, 1.5, -1, [], {}, [1, 2], {"value": "1"}, "", " ", "NaN", "nan", "Infinity",
                  "-inf", "1e309", "1,234.5678", "1.234,5678", "99,6700", "-0.0000", "360.0000", "\uff11\uff12",
                  "\u2212 1", "0x10", "1_000", "1;2;3", "\x00", "9" * 400, "-" * 70, "1e5", "1E-7", "+.5", ".",
                  "\u00e4\u00f6\u00fc", "\U0001F600", "<script>", "1,2,3", "___.01", "0,0000;0,0000"]
RAW_LITERALS = ["NaN", "Infinity", "-Infinity", '"\\ud83d"', '"\\udc00x"', "1e999", "-1e999",
                "123456789012345678901234567890", "-0", "true", "1.5e-400", '"\\u0000"', "[" * 3000 + "]" * 3000]


class Campaign:
    """Runs the cases and keeps the score."""

    def __init__(self, port: int, telemetry: Telemetry, rng: random.Random, max_bytes: int, server_pid: int):
        self.port = port
        self.telemetry = telemetry
        self.rng = rng
        self.max_bytes = max_bytes
        self.server_pid = server_pid
        self.conn: RawClient | None = None
        self.ack = 0
        self.score = collections.Counter()
        self.latencies: list[float] = []
        self.problems: collections.Counter = collections.Counter()
        self.bystander = RawClient(port).connect()
        self.bystander_latencies: list[float] = []

    # ---- bookkeeping -------------------------------------------------------------------------
    def connection(self) -> RawClient:
        if self.conn is None:
            self.conn = RawClient(self.port).connect()
        return self.conn

    def drop(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.conn = None

    def note(self, problem: str) -> None:
        self.problems[problem] += 1

    def exchange(self, family: str, wire: bytes, expected: int, label: str = "") -> None:
        """Send ``wire`` and a sync telemetry; ``expected`` replies are owed for the wire's own events.
        ``label`` names the case in the problem list."""
        self.ack += 1
        sync = text_message(event_text(self.telemetry.pick(self.rng), self.ack))
        conn = self.connection()
        start = time.monotonic()
        self.score["telemetry_shaped"] += expected + 1
        try:
            conn.send(wire)
            conn.send(sync)
            events = conn.read_until_ack(self.ack)
        except Closed as exc:
            self.score["unexpected_closes"] += 1
            self.score["missing_replies"] += expected + 1
            self.note(f"{family}: connection closed unexpectedly (status {exc.code})")
            self.drop()
            return
        except TimeoutError:
            self.score["missing_replies"] += expected + 1
            self.note(f"{family}: no ack within {conn.timeout} s")
            self.drop()
            return
        except Malformed as exc:
            self.score["malformed_replies"] += 1
            self.note(f"{family}: {exc}")
            self.drop()
            return
        self.score["replies"] += len(events)
        if len(events) < expected + 1:
            self.score["missing_replies"] += expected + 1 - len(events)
            self.note(f"{family}: {expected + 1 - len(events)} replies missing {label}")
        elif len(events) > expected + 1:
            self.score["extra_replies"] += len(events) - expected - 1
        for arrival, packet in events:
            self.latencies.append(arrival - start)
            problem = reply_problem(packet)
            if problem is not None:
                self.score["malformed_replies"] += 1
                self.note(f"{family}: {problem}")

    def expect_close(self, family: str, wire: bytes, statuses: tuple[int | None, ...]) -> None:
        conn = self.connection()
        try:
            conn.send_watching(wire)
            status = conn.read_until_close(30.0)
        except TimeoutError:
            status = "none within 30 s"
        except Malformed as exc:
            self.score["malformed_replies"] += 1
            self.note(f"{family}: {exc}")
            status = statuses[0]
        if status not in statuses:
            self.score["wrong_close_status"] += 1
            self.note(f"{family}: close status {status}, expected {statuses}")
        self.drop()

    def check_bystander(self) -> None:
        self.ack += 1
        start = time.monotonic()
        try:
            self.bystander.send(text_message(event_text(self.telemetry.pick(self.rng), self.ack)))
            events = self.bystander.read_until_ack(self.ack, timeout=20.0)
        except (Closed, TimeoutError, Malformed) as exc:
            self.score["bystander_missed"] += 1
            self.note(f"bystander: {type(exc).__name__} {exc}")
            self.bystander.close()
            self.bystander = RawClient(self.port).connect()
            return
        self.bystander_latencies.append(time.monotonic() - start)
        self.score["bystander_answered"] += 1
        if len(events) != 1 or reply_problem(events[0][1]) is not None:
            self.score["bystander_missed"] += 1
            self.note("bystander: wrong reply")

    # ---- the families -----------------------------------------------------------------------
    def case_fields(self) -> None:
        rng = self.rng
        payload = self.telemetry.pick(rng)
        raw = None
        choice = rng.random()
        if choice < 0.15:
            payload.pop(rng.choice(FIELDS), None)
        elif choice < 0.45:
            payload[rng.choice(FIELDS + ("time",))] = rng.choice(HOSTILE_VALUES)
        elif choice < 0.6:
            payload[rng.choice(FIELDS + ("time",))] = "__RAW__"
            raw = rng.choice(RAW_LITERALS)
        elif choice < 0.75:
            payload["image"] = self._bad_image(payload["image"])
        elif choice < 0.82:
            for _ in range(rng.choice([1, 10, 1000])):
                payload["".join(rng.choice("abcxyz_\u00e9") for _ in range(rng.randint(1, 30)))] = "1"
        elif choice < 0.88:
            count = rng.choice([2, 50, 2000])
            payload["samples_x"] = ";".join(f"{rng.uniform(0, 200):.2f}" for _ in range(count))
            payload["samples_y"] = ";".join(f"{rng.uniform(0, 200):.2f}" for _ in range(rng.choice([count, 1])))
        elif choice < 0.94:
            payload = rng.choice([[payload], "telemetry", 42, None, True, [], {}])
        else:
            depth = rng.choice([10, 900, 5000])
            payload = {"speed": "__RAW__"}
            raw = "[" * depth + "]" * depth
        text = event_text(payload)
        if raw is not None:
            text = text.replace('"__RAW__"', raw, 1)
        if rng.random() < 0.05:  # a duplicated key, the second one hostile
            text = text.replace('"speed":', '"speed":"1.0000","speed":', 1)
        self.exchange("fields", text_message(text), 1)

    def _bad_image(self, good: str) -> str:
        rng = self.rng
        kind = rng.randrange(9)
        if kind == 0:
            return good[:rng.randrange(len(good))]
        if kind == 1:
            return base64.b64encode(os.urandom(rng.randint(1, 5000))).decode()
        if kind == 2:
            return base64.b64encode(cv2.imencode(".png", np.zeros((160, 320, 3), np.uint8))[1].tobytes()).decode()
        if kind == 3:
            size = rng.choice([(64, 64), (640, 320), (1, 1), (160, 320)])
            return base64.b64encode(cv2.imencode(".jpg", np.zeros((size[1], size[0], 3), np.uint8))[1]).decode()
        if kind == 4:
            return "A" * rng.choice([4, 1000, 3_000_000, 5_900_000])
        if kind == 5:
            return "\n".join(good[i:i + 76] for i in range(0, len(good), 76))
        if kind == 6:
            return good.replace("+", "-").replace("/", "_")
        if kind == 7:
            return good.rstrip("=")
        raw = bytearray(base64.b64decode(good))
        for _ in range(rng.randint(1, 50)):
            raw[rng.randrange(2, len(raw))] = rng.randrange(256)
        return base64.b64encode(bytes(raw)).decode()

    def case_framing(self) -> None:
        rng = self.rng
        good = event_text(self.telemetry.pick(rng))
        body = good[2:]
        packets = ["45" + body, "451-" + body.replace('"image":', '"image":{"_placeholder":true,"num":0},"x":', 1),
                   '452-["telemetry",{"_placeholder":true,"num":0},{"_placeholder":true,"num":1}]', "46" + body,
                   "461-[]", "45", "46", "4x", "4", "4" + body, "47" + body, "49", "4-1", "40", '40{"a":1}', "40/nsp,",
                   "41", "43[]", "431[]", "44", '44{"message":"x"}', "", "x", "7", "9", "b" + base64.b64encode(b"x").decode(),
                   "0", '0{"sid":"x"}', "5", "6", "2probe", "3", "2" * 200, "42", "42[]", "42{}", '42"telemetry"', "42[1]",
                   "42[null]", '42["unknown",{}]', "42[not json", '42["telemetry"', '42["telemetry",', body,
                   '42["telemetry",{}]', '42["telemetry"]', '42["telemetry",{},{}]', '42["telemetry",null]',
                   "42" + "9" * 120 + body, "421" + body, "42/," + body, "42/other," + body, good[:rng.randrange(len(good))],
                   good + "trailing", good.replace('"telemetry"', '"Telemetry"'), '42["telemetry",{' + '"k":' * 50]
        packet = rng.choice(packets)
        if packet == "1" or rng.random() < 0.01:
            self.expect_close("framing", text_message("1"), (1000, None))  # engine.io CLOSE: the client hangs up
            return
        if rng.random() < 0.08:  # a binary websocket message instead
            self.exchange("framing", client_frame(2, os.urandom(rng.randint(0, 3000))), 0)
            return
        wire = text_message(packet)
        shaped = 1 if TELEMETRY_SHAPED.match(packet) or packet.startswith("42/,") and packet[4:].startswith(
            '["telemetry"') and _is_json(packet[4:]) else 0
        self.exchange("framing", wire, shaped, repr(packet[:30]))  # "421...": an ack too, which the reader skips

    def case_fragmentation(self) -> None:
        rng = self.rng
        raw = event_text(self.telemetry.pick(rng)).encode()
        frames, pos, first = [], 0, True
        while pos < len(raw):
            size = rng.choice([0, 1, 2, 125, 126, 1016, 4096, 65535, 65536, 70000, rng.randint(1, 20000)])
            piece = raw[pos:pos + size]
            pos += size
            frames.append(client_frame(1 if first else 0, piece, fin=pos >= len(raw)))
            first = False
            if rng.random() < 0.1:
                frames.append(client_frame(rng.choice([9, 10]), os.urandom(rng.randint(0, 125))))
        self.exchange("fragmentation", b"".join(frames), 1)

    def case_oversize(self) -> None:
        rng = self.rng
        size = rng.randint(LIMIT + 1, self.max_bytes)
        head = event_text({"image": ""}).encode()[:-3]
        raw = head + b"A" * (size - len(head) - 3) + b'"}]'
        shape = rng.choice(["whole", "1k", "64k", "random"])
        if shape == "whole":
            wire = client_frame(1, raw)
        else:
            fixed = {"1k": 1024, "64k": 65536}.get(shape)
            wire = fragmented(1, raw, iter(lambda: fixed or rng.randint(1, 300_000), None))
        self.expect_close("oversize", wire, (1009,))

    def case_encoding(self) -> None:
        rng = self.rng
        good = event_text(self.telemetry.pick(rng)).encode()
        kind = rng.randrange(9)
        if kind == 0:
            cut = rng.randrange(len(good))
            self.expect_close("encoding", text_message(good[:cut] + b"\xff\xfe" + good[cut:]), (1007,))
        elif kind == 1:
            self.expect_close("encoding", client_frame(1, good[:2000], masked=False), (1002,))
        elif kind == 2:
            self.expect_close("encoding", client_frame(1, good[:100], rsv=rng.choice([1, 2, 4])), (1002,))
        elif kind == 3:
            self.expect_close("encoding", client_frame(rng.choice([3, 4, 5, 6, 7, 11, 15]), b"x"), (1002,))
        elif kind == 4:
            self.expect_close("encoding", client_frame(9, b"p" * rng.randint(126, 2000)), (1002,))
        elif kind == 5:
            self.expect_close("encoding", client_frame(0, good[:500]), (1002,))
        elif kind == 6:
            self.exchange("encoding", text_message("\ufeff".encode() + good), 0)  # a BOM: not an engine.io type
        elif kind == 7:
            self.exchange("encoding", client_frame(2, good), 0)  # telemetry as a binary message: refused
        else:
            self.exchange("encoding", text_message(good.decode().encode("utf-16-le")[:5000]), 0)

    def case_connection_fault(self) -> None:
        rng = self.rng
        kind = rng.randrange(9)
        port = self.port
        if kind == 0:  # half a handshake, then gone
            with socket.create_connection(("127.0.0.1", port)) as sock:
                sock.sendall(upgrade_request(port)[:rng.randrange(1, 100)])
        elif kind == 1:  # a reset in the middle of a fragmented telemetry
            client = RawClient(port).connect()
            wire = text_message(event_text(self.telemetry.pick(rng)))
            client.sock.sendall(wire[:rng.randrange(1, len(wire))])
            client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            client.close()
        elif kind == 2:  # upgrade requests the server must refuse with a 4xx, never a 500
            request = rng.choice([
                upgrade_request(port).replace(b"Sec-WebSocket-Version: 13", b"Sec-WebSocket-Version: 7"),
                upgrade_request(port).replace(b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n", b""),
                upgrade_request(port, path="/socket.io/?EIO=2&transport=websocket"),
                upgrade_request(port, path="/socket.io/?EIO=4&transport=carrier-pigeon"),
                upgrade_request(port, path="/socket.io/?EIO=4&transport=websocket&sid=nope"),
                b"GARBAGE / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % port,
                b"GET /" + b"a" * 9000 + b" HTTP/1.1\r\n\r\n"])
            self._expect_http(request, range(400, 500), "bad upgrade")
        elif kind == 3:  # DNS rebinding: a foreign Host, with a matching Origin
            self._expect_http(upgrade_request(port, host=f"evil.example:{port}", origin=f"http://evil.example:{port}"),
                              (403,), "foreign Host")
        elif kind == 4:
            self._expect_http(upgrade_request(port, origin="http://evil.example"), (400, 403), "foreign Origin")
        elif kind == 5:  # a client that sends telemetry and never reads the replies
            client = RawClient(port, rcvbuf=4096).connect()
            client.sock.settimeout(5.0)
            try:
                for _ in range(rng.choice([5, 60])):
                    client.sock.sendall(text_message(event_text(self.telemetry.pick(rng))))
            except OSError:
                pass
            client.close()
        elif kind == 6:  # a burst of idle connections
            sockets = [socket.create_connection(("127.0.0.1", port)) for _ in range(rng.choice([10, 100]))]
            for sock in sockets:
                sock.close()
        elif kind == 7:  # connect and close at once, with and without the upgrade
            client = RawClient(port)
            try:
                client.connect()
            finally:
                client.close()
        else:  # HTTP endpoints under a bad request
            self._expect_http(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Length: 99999999\r\n\r\n" % port,
                              (200,), "status with a body promised")
        self.exchange("connection", b"", 0)

    def _expect_http(self, request: bytes, statuses, what: str) -> None:
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=20) as sock:
                sock.sendall(request)
                head = b""
                while b"\r\n" not in head:
                    chunk = sock.recv(4096)
                    if not chunk:
                        break
                    head += chunk
        except OSError as exc:
            head = str(exc).encode()
        status = http_status(head)
        if status not in statuses:
            self.score["wrong_http_status"] += 1
            self.note(f"{what}: HTTP {status} ({head[:40]!r})")

    FAMILIES = (("fields", 0.40), ("framing", 0.25), ("fragmentation", 0.12), ("oversize", 0.02),
                ("encoding", 0.09), ("connection_fault", 0.12))

    def run(self, cases: int) -> None:
        names = [f"case_{name}" for name, _ in self.FAMILIES]
        weights = [w for _, w in self.FAMILIES]
        for index in range(cases):
            name = self.rng.choices(names, weights)[0]
            self.score[name[5:]] += 1
            self.score["cases"] += 1
            getattr(self, name)()
            if index % 25 == 0:
                self.check_bystander()


def idle_connections_check(port: int, count: int, telemetry: Telemetry, rng: random.Random,
                           frames: int = 100) -> dict:
    """Hold ``count`` idle connections open (a third silent TCP, a third half-sent requests, a third
    websockets that never send a packet), then connect the simulator's client and drive ``frames``
    telemetry through it while they stay open. Returns the figures."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < count + 256:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, count + 256), hard))
    held, started = [], time.monotonic()
    for index in range(count):
        kind = index % 3
        if kind == 2:
            client = RawClient(port)
            try:
                held.append(client.connect().sock)
            except (Closed, TimeoutError, OSError):
                client.close()
            continue
        sock = socket.create_connection(("127.0.0.1", port))
        if kind == 1:
            sock.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1")
        held.append(sock)
    opened = time.monotonic() - started
    answered, latencies = 0, []
    try:
        with LegacyClient("127.0.0.1", port, timeout=20) as simulator:
            for _ in range(frames):
                start = time.monotonic()
                simulator.send_event("telemetry", telemetry.pick(rng))
                name, data = simulator.receive_event()
                latencies.append(time.monotonic() - start)
                answered += name == "data" and reply_problem("42" + json.dumps([name, data])) is None
        connected = True
    except (ConnectionError, TimeoutError, OSError):
        connected = False
    still_open = sum(not _closed(sock) for sock in held)
    for sock in held:
        sock.close()
    return {"idle_connections": count, "opened_in_s": round(opened, 1), "simulator_connected": connected,
            "simulator_frames": frames, "simulator_answered": answered,
            "simulator_max_ms": round(max(latencies, default=0) * 1000, 1),
            "idle_still_open_by_server": still_open}


def _closed(sock: socket.socket) -> bool:
    """Has the server closed this connection (without blocking)?"""
    try:
        return ready(sock, 0)[0] and not sock.recv(65536, socket.MSG_PEEK)
    except OSError:
        return True


def _is_json(text: str) -> bool:
    try:
        json.loads(text)
        return True
    except ValueError:
        return False


def memory_kb(pid: int) -> dict[str, int]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            fields[name] = int(value.split()[0])
    return fields


def percentile_ms(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.array(values) * 1000.0, q)), 1) if values else float("nan")


def start_server(config: Path) -> tuple[subprocess.Popen, int, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "rover.cli", "drive", "--port", "0", "--config", str(config)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, errors="replace")
    lines: list[str] = []
    found = threading.Event()
    port = []

    def drain():
        for line in proc.stderr:
            lines.append(line)
            match = re.search(r"listening on http://127\.0\.0\.1:(\d+)", line)
            if match:
                port.append(int(match.group(1)))
                found.set()
        found.set()

    threading.Thread(target=drain, daemon=True).start()
    found.wait(60)
    if not port:
        proc.kill()
        raise SystemExit("rover drive did not start:\n" + "".join(lines))
    return proc, port[0], lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--max-bytes", type=int, default=16_000_000, help="largest oversize message (bytes)")
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity" / "test_dataset"))
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    parser.add_argument("--idle", type=int, default=0, metavar="N",
                        help="first hold N idle connections open and drive the simulator's client through them")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    telemetry = Telemetry(Path(args.data))
    with tempfile.TemporaryDirectory() as scratch:
        config = Path(scratch) / "fuzz.toml"
        config.write_text(f"[server]\nmax_message_bytes = {LIMIT}\n")
        proc, port, lines = start_server(config)
        try:
            idle = idle_connections_check(port, args.idle, telemetry, rng) if args.idle else None
            campaign = Campaign(port, telemetry, rng, args.max_bytes, proc.pid)
            for _ in range(20):  # warm-up: caches, first map redraws
                campaign.check_bystander()
            campaign.score.clear()
            memory_start = memory_kb(proc.pid)
            started = time.monotonic()
            campaign.run(args.cases)
            elapsed = time.monotonic() - started
            alive = proc.poll() is None
            memory_end = memory_kb(proc.pid) if alive else {"VmRSS": 0, "VmHWM": 0}
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
            crashed = proc.returncode not in (0, -signal.SIGTERM)
    score = campaign.score
    log_text = "".join(lines)
    result = {
        "cases": score["cases"], "seed": args.seed, "seconds": round(elapsed, 1),
        "families": {name: score[name] for name, _ in Campaign.FAMILIES},
        "telemetry_shaped": score["telemetry_shaped"], "replies": score["replies"],
        "missing_replies": score["missing_replies"], "extra_replies": score["extra_replies"],
        "malformed_replies": score["malformed_replies"], "wrong_close_status": score["wrong_close_status"],
        "wrong_http_status": score["wrong_http_status"], "unexpected_closes": score["unexpected_closes"],
        "crashes": int(crashed or not alive),
        "bystander_answered": score["bystander_answered"], "bystander_missed": score["bystander_missed"],
        "bystander_max_ms": round(max(campaign.bystander_latencies, default=0) * 1000, 1),
        "latency_ms": {"p50": percentile_ms(campaign.latencies, 50), "p99": percentile_ms(campaign.latencies, 99),
                       "max": percentile_ms(campaign.latencies, 100)},
        "rss_mb": {"start": round(memory_start["VmRSS"] / 1024, 1), "end": round(memory_end["VmRSS"] / 1024, 1),
                   "growth": round((memory_end["VmRSS"] - memory_start["VmRSS"]) / 1024, 1),
                   "peak": round(memory_end["VmHWM"] / 1024, 1)},
        "log_lines": len(lines), "log_bytes": len(log_text), "tracebacks": log_text.count("Traceback"),
        "problems": dict(campaign.problems.most_common(20)),
    }
    if idle is not None:
        result["idle"] = idle
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['cases']} cases (seed {args.seed}) in {result['seconds']} s: {result['families']}")
        print(f"telemetry-shaped events {result['telemetry_shaped']}, replies {result['replies']}, "
              f"missing {result['missing_replies']}, malformed {result['malformed_replies']}, "
              f"wrong close status {result['wrong_close_status']}, wrong HTTP status {result['wrong_http_status']}, "
              f"unexpected closes {result['unexpected_closes']}, crashes {result['crashes']}")
        print(f"bystander answered {result['bystander_answered']}, missed {result['bystander_missed']}, "
              f"slowest {result['bystander_max_ms']} ms")
        lat = result["latency_ms"]
        print(f"reply latency p50 {lat['p50']} ms, p99 {lat['p99']} ms, max {lat['max']} ms")
        rss = result["rss_mb"]
        print(f"server RSS {rss['start']} -> {rss['end']} MB (growth {rss['growth']} MB), peak {rss['peak']} MB")
        print(f"server log: {result['log_lines']} lines, {result['log_bytes']} bytes, {result['tracebacks']} tracebacks")
        if idle is not None:
            print(f"{idle['idle_connections']} idle connections held (opened in {idle['opened_in_s']} s; "
                  f"{idle['idle_still_open_by_server']} still open on the server's side at the end): the simulator's "
                  f"client connected {idle['simulator_connected']}, answered {idle['simulator_answered']} of "
                  f"{idle['simulator_frames']}, slowest {idle['simulator_max_ms']} ms")
        for problem, count in result["problems"].items():
            print(f"  {count:6d}  {problem}")
    failed = (result["missing_replies"] or result["malformed_replies"] or result["crashes"]
              or result["bystander_missed"] or result["wrong_close_status"] or result["wrong_http_status"]
              or (idle is not None and idle["simulator_answered"] < idle["simulator_frames"]))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
