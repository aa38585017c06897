"""A client that talks to the controller exactly like the Unity simulator's Socket.IO v2 client.

The simulator bundles an old Socket.IO client on websocket-sharp (sim-facts §6). What a
server must cope with, and what this class therefore reproduces:

* it opens a websocket straight to ``/socket.io/?EIO=4&transport=websocket`` (no polling
  handshake), sending no Origin, no Sec-WebSocket-Protocol and no extensions;
* it rejects a 101 response that carries Sec-WebSocket-Protocol or Sec-WebSocket-Extensions
  (or a Sec-WebSocket-Version other than 13);
* it never sends the namespace CONNECT ``40``; it emits ``42["name",{...}]`` right away;
* it pings from the client side (``2``, expecting ``3``) and also answers server pings;
* it sends every text message longer than 1016 bytes as masked fragments of 1016 bytes;
* of the server's packets it acts only on OPEN ``0{"sid":..}``, PING, PONG and
  ``42`` events; ``40{...}``, ``41``, ``1``, ``5``, ``6`` and unknown types are ignored;
* an event that is not ``[name]`` or ``[name, object]``, or a binary frame, makes it drop
  the connection (the simulator's websocket-sharp closes abnormally and reconnects).

API (stable; the headless simulator's socket client builds on it)::

    client = LegacyClient("127.0.0.1", 4567, timeout=5.0)
    client.connect()                       # handshake, reads OPEN, sends the "2" ping
    client.send_event("telemetry", {...})  # 42["telemetry",{...}] in 1016-byte fragments
    name, data = client.receive_event()    # next 42 event; pings answered on the way
    client.close()

It is also a context manager (``with LegacyClient(...) as client:``).
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import struct
import time

import numpy as np
import orjson
import websocket

log = logging.getLogger(__name__)

FRAGMENT_BYTES = 1016  # websocket-sharp's fragment length for outgoing text messages
SOCKET_IO_PATH = "/socket.io/?EIO=4&transport=websocket"
_EVENT_PREFIX = re.compile(r"42(/[^,\[]*,)?\d*")  # 42, optional "/nsp,", optional ack id


def text_frames(payload: bytes, fragment_bytes: int, mask_keys: bytes) -> bytes:
    """One text message as client frames on the wire: ``fragment_bytes`` fragments, each masked.

    The masking (payload XOR its fragment's 4-byte key) runs on all fragments at once as 32-bit
    words. ``mask_keys``: 4 bytes per fragment, for ceil(len(payload) / fragment_bytes) fragments
    (one for an empty payload).
    """
    count = max(1, -(-len(payload) // fragment_bytes))
    if len(mask_keys) != 4 * count:
        raise ValueError(f"{count} fragments need {4 * count} mask key bytes, got {len(mask_keys)}")
    data = np.frombuffer(payload, np.uint8)
    words = np.zeros((count, -(-fragment_bytes // 4) * 4), np.uint8)
    full = len(payload) // fragment_bytes
    words[:full, :fragment_bytes] = data[:full * fragment_bytes].reshape(full, fragment_bytes)
    rest = data[full * fragment_bytes:]
    if full < count:
        words[full, :rest.size] = rest
    keys = np.frombuffer(mask_keys, np.uint32).reshape(count, 1)
    masked = (words.view(np.uint32) ^ keys).view(np.uint8)
    parts = []
    for index in range(count):
        length = fragment_bytes if index < full else rest.size
        first = (0x80 if index == count - 1 else 0) | (websocket.ABNF.OPCODE_TEXT if index == 0
                                                       else websocket.ABNF.OPCODE_CONT)
        if length < 126:
            parts.append(struct.pack("!BB", first, 0x80 | length))
        elif length < 1 << 16:
            parts.append(struct.pack("!BBH", first, 0x80 | 126, length))
        else:
            parts.append(struct.pack("!BBQ", first, 0x80 | 127, length))
        parts.append(mask_keys[4 * index:4 * index + 4])
        parts.append(masked[index, :length].tobytes())
    return b"".join(parts)


def event_json(name: str, payload: object) -> str:
    """``[name, payload]`` as compact JSON, non-ASCII as is (``json.dumps(..., separators=(",", ":"),
    ensure_ascii=False)``). A flat dict of strings, as every telemetry is, goes through orjson,
    whose text for strings is the same to the byte and 15 times quicker; anything else (numbers,
    whose spelling differs) through the standard library."""
    if type(name) is str and type(payload) is dict and all(
            type(key) is str and type(value) is str for key, value in payload.items()):
        try:
            return orjson.dumps([name, payload]).decode()
        except orjson.JSONEncodeError:  # a lone surrogate: the standard library writes it as it is
            pass
    return json.dumps([name, payload], separators=(",", ":"), ensure_ascii=False)


def _load_json(text: str) -> object:
    """json.loads, through orjson where it can (twice as quick on a reply with two insets); what
    orjson refuses (NaN, lone surrogates, integers past 64 bits) the standard library reads."""
    try:
        return orjson.loads(text)
    except orjson.JSONDecodeError:
        return json.loads(text)


def client_frame(opcode: int, payload: bytes, fin: bool = True, masked: bool = True, rsv: int = 0) -> bytes:
    """Any one client frame as RFC 6455 section 5.2 lays it out (masked with a random key unless told
    not to), for tests and fuzzing that need frames no well-behaved client sends."""
    length = len(payload)
    head = bytes([(0x80 if fin else 0) | rsv << 4 | opcode])
    flag = 0x80 if masked else 0
    if length < 126:
        head += bytes([flag | length])
    elif length < 65536:
        head += bytes([flag | 126]) + struct.pack("!H", length)
    else:
        head += bytes([flag | 127]) + struct.pack("!Q", length)
    if not masked:
        return head + payload
    key = os.urandom(4)
    stream = np.resize(np.frombuffer(key, np.uint8), length)
    return head + key + (np.frombuffer(payload, np.uint8) ^ stream).tobytes()


class LegacyProtocolError(ConnectionError):
    """Something the simulator's client would have rejected (it then drops the connection)."""


class LegacyClient:
    """A simulator-faithful Socket.IO v2-over-websocket client; see the module docstring.

    :param host: server address, normally ``127.0.0.1``.
    :param port: server TCP port (the simulator always uses 4567).
    :param timeout: seconds for the handshake and the default for :meth:`receive_event`.
    :param fragment_bytes: fragment length for outgoing text messages.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 4567, timeout: float = 5.0,
                 fragment_bytes: int = FRAGMENT_BYTES):
        self.host = host
        self.port = port
        self.timeout = timeout
        self.fragment_bytes = fragment_bytes
        self.sid: str | None = None  # engine.io session id from the last OPEN packet
        self.handshake_headers: dict[str, str] = {}  # the 101 response's headers, lower-case names
        self.pong_received = False  # a "3" arrived after our "2"
        self.server_pings_answered = 0
        self.ignored_packets: list[str] = []  # non-event packets seen (first 40 chars each)
        self._ws: websocket.WebSocket | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}{SOCKET_IO_PATH}"

    def connect(self) -> None:
        """Open the websocket, check the 101 like websocket-sharp, read OPEN, send the ``2`` ping."""
        self._ws = websocket.create_connection(
            self.url, timeout=self.timeout, suppress_origin=True, enable_multithread=True,
            skip_utf8_validation=True)  # websocket-client checks UTF-8 in pure Python: ~8 ms a reply
        self.handshake_headers = {k.lower(): v for k, v in (self._ws.getheaders() or {}).items()}
        for name in ("sec-websocket-protocol", "sec-websocket-extensions"):
            if name in self.handshake_headers:
                self._abort()
                raise LegacyProtocolError(f"101 response carries {name}: {self.handshake_headers[name]}")
        version = self.handshake_headers.get("sec-websocket-version")
        if version is not None and version.strip() != "13":
            self._abort()
            raise LegacyProtocolError(f"101 response carries Sec-WebSocket-Version {version}")
        deadline = time.monotonic() + self.timeout
        while self.sid is None:
            self._handle_packet(self._recv_text(max(deadline - time.monotonic(), 0.001)))
        self.pong_received = False
        self.send_text("2")

    def send_event(self, name: str, payload: object) -> None:
        """Emit ``42[name, payload]`` (compact JSON) as the simulator does, fragmented."""
        self.send_text("42" + event_json(name, payload))

    def send_text(self, text: str) -> None:
        """Send one text message, split into masked fragments of ``fragment_bytes`` when longer.

        All fragments leave in one write (not one send per fragment: the syscalls were most of
        the cost of a telemetry message).
        """
        ws = self._require()
        raw = text.encode("utf-8")
        count = max(1, -(-len(raw) // self.fragment_bytes))
        wire = text_frames(raw, self.fragment_bytes, os.urandom(4 * count))
        with ws.lock:
            if ws.sock is None:
                raise ConnectionError("LegacyClient is not connected")
            ws.sock.sendall(wire)

    def receive_event(self, timeout: float | None = None) -> tuple[str, dict]:
        """Wait for the next ``42`` event and return (name, data); data is ``{}`` for ``[name]``.

        Server pings are answered with ``3`` and other packets ignored on the way.
        Raises TimeoutError when nothing usable arrives in ``timeout`` seconds (default: the
        client's timeout), LegacyProtocolError for what the simulator would drop the line on.
        """
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            event = self._handle_packet(self._recv_text(max(deadline - time.monotonic(), 0.001)))
            if event is not None:
                return event

    def close(self) -> None:
        """Close the websocket (idempotent)."""
        if self._ws is not None:
            try:
                self._ws.close(timeout=0.5)
            except (OSError, websocket.WebSocketException):
                pass
            self._ws = None

    def _abort(self) -> None:
        """Drop the TCP connection without a close frame, as websocket-sharp does on an error (1006)."""
        if self._ws is not None:
            self._ws.shutdown()
            self._ws = None

    def __enter__(self) -> "LegacyClient":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _require(self) -> websocket.WebSocket:
        if self._ws is None:
            raise ConnectionError("LegacyClient is not connected")
        return self._ws

    def _recv_text(self, timeout: float) -> str:
        ws = self._require()
        ws.settimeout(timeout)
        try:
            opcode, data = ws.recv_data()
        except (websocket.WebSocketTimeoutException, socket.timeout):
            raise TimeoutError(f"nothing from the server within {timeout:.3f} s") from None
        except websocket.WebSocketConnectionClosedException as exc:
            self._ws = None
            raise ConnectionError(f"server closed the connection: {exc}") from None
        if opcode == websocket.ABNF.OPCODE_CLOSE:
            self.close()
            raise ConnectionError("server sent a websocket close frame")
        if opcode != websocket.ABNF.OPCODE_TEXT:
            self._abort()
            raise LegacyProtocolError("binary frame received (the simulator drops the connection)")
        return data.decode("utf-8")

    def _handle_packet(self, packet: str) -> tuple[str, dict] | None:
        """Act on one engine.io packet like the simulator's Decoder; return an event if it is one."""
        kind = packet[:1]
        if kind == "0":
            try:
                self.sid = json.loads(packet[1:])["sid"]
            except (ValueError, KeyError, TypeError):
                self._abort()
                raise LegacyProtocolError(f"OPEN packet without a sid: {packet[:80]!r}") from None
        elif kind == "2":
            self.send_text("3")
            self.server_pings_answered += 1
        elif kind == "3":
            self.pong_received = True
        elif packet.startswith("42"):
            return self._decode_event(packet)
        else:
            self.ignored_packets.append(packet[:40])
        return None

    def _decode_event(self, packet: str) -> tuple[str, dict]:
        prefix = _EVENT_PREFIX.match(packet)
        body = packet[prefix.end():]
        try:
            value = _load_json(body) if len(body) >= 2 else None
        except ValueError:
            value = None
        if (not isinstance(value, list) or not 1 <= len(value) <= 2 or not isinstance(value[0], str)
                or (len(value) == 2 and not isinstance(value[1], dict))):
            self._abort()
            raise LegacyProtocolError(f"malformed event {packet[:80]!r} (the simulator drops the connection)")
        return value[0], value[1] if len(value) == 2 else {}
