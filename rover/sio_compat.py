"""Make the maintained python-socketio 5 / python-engineio 4 server accept the simulator's client.

The Unity simulator speaks Socket.IO v2 over a websocket opened straight to
``/socket.io/?EIO=4&transport=websocket`` (sim-facts §6). Against an unmodified
python-socketio 5.19 / python-engineio 4.15.3 server that client fails in two ways:

1. It never sends the namespace CONNECT ``40``, so python-socketio drops every event it
   emits ("None is not connected to namespace /") and the rover gets no command.
2. It pings from the client side (``2``). engine.io v4 only expects pings from the server;
   ``Socket.receive`` raises UnknownPacketError for a client PING, which the websocket loop
   swallows, so the client's ping is never answered.

The alternative, python-socketio 4.6.1 / python-engineio 3.13.2 (which did both by
itself), is unmaintained. So we keep the maintained 5.x / 4.x releases and add, here:

* :class:`LegacyServer` (a ``socketio.Server``): when an EVENT arrives for the default
  namespace on an engine.io session that has not connected it, it performs that connect
  first (``connect`` handler, ``40{"sid":..}`` to the client, which the simulator ignores)
  and then dispatches the event. A client that does send ``40`` is untouched.
* :class:`LegacyEngineServer` (an ``engineio.Server``, selected through socketio's
  ``_engineio_server_class`` hook): every new session's socket is a
  :class:`PingAnsweringSocket`, which answers a client PING with a PONG carrying the same
  data. Server-side pings keep working (the simulator answers them with ``3``).
  It also drops the request's Sec-WebSocket-Protocol/Extensions headers before the
  handshake, so the 101 response never carries them (websocket-sharp rejects it if it does);
  eventlet only adds them when a client asks, which the simulator does not, so this only
  guards against other clients changing what the server promises.

Hostile or broken input (issue 12) is kept from the libraries' weak spots here too: messages
engine.io cannot decode (empty, unknown type) are skipped before it sees them, binary packets
are refused, a telemetry whose JSON cannot be read is still answered, a client that does not
read its replies is dropped once ``send_queue_limit`` packets wait for it, and every refusal is
counted and logged once per kind through :class:`BadPacketLog`.

Verified against python-socketio 5.19.0 / 5.20.0, python-engineio 4.15.3 and eventlet 0.41.4
(the hooks used: ``socketio.Server._handle_event``, ``_handle_eio_message``, ``_binary_packet``,
``_handle_connect``, ``_engineio_server_class``, ``engineio.Server._trigger_event`` on
``connect`` (called after the session's socket is registered and before the websocket loop
starts), ``engineio.socket.Socket.receive``, ``send``, ``queue`` and ``_websocket_handler``). tests/test_server.py exercises all of it with a
simulator-faithful client, so a dependency upgrade that moves these hooks fails there.

Separately, :func:`use_fast_websocket_unmasking` replaces eventlet's byte-by-byte unmasking
of client frames (every simulator frame is masked: about 3 ms of server CPU per telemetry,
more than the whole perception pipeline) by an equivalent big-integer XOR, and
:func:`use_fast_websocket_reads` parses client frames from large socket reads (eventlet reads
each frame's header, length, mask and payload separately: about 30 green reads and as many
Python-level steps for one telemetry in 1016-byte fragments).
"""

from __future__ import annotations

import json
import logging
import re
import socket
import time
from collections.abc import Callable, Iterator

import engineio
import numpy as np
import orjson
import socketio
from engineio import packet as eio_packet
from engineio.socket import Socket

_STRIPPED_HANDSHAKE_HEADERS = ("HTTP_SEC_WEBSOCKET_PROTOCOL", "HTTP_SEC_WEBSOCKET_EXTENSIONS")
_ENGINE_PACKET_TYPES = "0123456"  # OPEN CLOSE PING PONG MESSAGE UPGRADE NOOP
DEFAULT_SEND_QUEUE_LIMIT = 32  # [packets] waiting for a client that does not read before it is dropped


class BadPacketLog:
    """Counts bad input by kind and logs at most one line per kind every ``interval`` seconds.

    A hostile or broken client can send thousands of bad packets a second; each kind is worth one
    line (with its running count), never a traceback per packet. ``counts`` feeds ``/status``.
    Also usable as a :class:`logging.Filter` on python-socketio's and python-engineio's loggers,
    so that whatever they still complain about is rate-limited the same way (without tracebacks).
    """

    def __init__(self, logger: logging.Logger, interval: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.interval = interval
        self.clock = clock
        self.counts: dict[str, int] = {}
        self._last_logged: dict[str, float] = {}

    def report(self, kind: str, detail: str = "") -> None:
        count = self.counts[kind] = self.counts.get(kind, 0) + 1
        if self._due(kind):
            self.logger.warning("bad packet: %s (%d so far)%s", kind, count, f": {detail[:120]}" if detail else "")

    def _due(self, kind: str) -> bool:
        now = self.clock()
        if now - self._last_logged.get(kind, -float("inf")) < self.interval:
            return False
        self._last_logged[kind] = now
        return True

    def filter(self, record: logging.LogRecord) -> bool:
        """Let a library's log record through once per interval per message template, minus its traceback."""
        if record.levelno < logging.WARNING:
            return True
        kind = f"{record.name}: {record.msg}"[:80]
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if not self._due(kind):
            return False
        suffix = f" ({self.counts[kind]} so far)"
        if record.exc_info and record.exc_info[1] is not None:
            error = record.exc_info[1]
            suffix = f" ({type(error).__name__}: {str(error)[:120]}){suffix}".replace("%", "%%")
        record.exc_info = record.exc_text = None
        record.msg = f"{record.msg}{suffix}"
        return True


def engine_packet_problem(message: str | bytes) -> str | None:
    """Why a websocket message is not an engine.io v4 text packet the legacy protocol uses, or None.

    python-engineio raises (and eventlet then writes an HTTP 500 into the websocket) on an empty
    message or a non-digit type; binary messages only carry Socket.IO binary attachments, which the
    simulator never sends and which python-socketio would take the next telemetry for.
    """
    if not isinstance(message, str):
        return "binary websocket message"
    if not message:
        return "empty websocket message"
    if message[0] not in _ENGINE_PACKET_TYPES:
        return "unknown engine.io packet type"
    return None


class _CheckedWebSocket:
    """The eventlet websocket an engine.io session reads from, minus the messages it must not see."""

    def __init__(self, ws, bad_packets: BadPacketLog | None):
        self._ws = ws
        self._bad_packets = bad_packets

    def wait(self):
        while True:
            message = self._ws.wait()
            problem = None if message is None else engine_packet_problem(message)
            if problem is None:
                return message
            if self._bad_packets is not None:
                self._bad_packets.report(problem, repr(message[:40]))

    def __getattr__(self, name):
        return getattr(self._ws, name)


class PingAnsweringSocket(Socket):
    """An engine.io socket that answers client-initiated pings (engine.io v3 style), skips messages
    engine.io cannot decode, and drops a client that lets more than the server's
    ``send_queue_limit`` packets pile up unread."""

    _ws = None

    def receive(self, pkt):
        if pkt.packet_type == eio_packet.PING:
            echo = pkt.data if isinstance(pkt.data, str) and pkt.data.isascii() and len(pkt.data) <= 125 else None
            self.send(eio_packet.Packet(eio_packet.PONG, data=echo))
            return
        if pkt.packet_type not in (eio_packet.PONG, eio_packet.MESSAGE, eio_packet.UPGRADE, eio_packet.CLOSE):
            self._report("engine.io packet a client must not send", eio_packet.packet_names[pkt.packet_type])
            return
        super().receive(pkt)

    def send(self, pkt):
        if self.queue.qsize() >= getattr(self.server, "send_queue_limit", DEFAULT_SEND_QUEUE_LIMIT):
            self._report("client does not read its replies", f"{self.queue.qsize()} packets queued; disconnected")
            self.close(wait=False, abort=True)
            if self._ws is not None:  # ends both the reader and a writer blocked on the full socket
                try:
                    self._ws.socket.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            return
        super().send(pkt)

    def _websocket_handler(self, ws):
        self._ws = ws
        return super()._websocket_handler(_CheckedWebSocket(ws, getattr(self.server, "bad_packets", None)))

    def _report(self, kind: str, detail: str) -> None:
        bad_packets = getattr(self.server, "bad_packets", None)
        if bad_packets is not None:
            bad_packets.report(kind, detail)


class LegacyEngineServer(engineio.Server):
    """engine.io server whose sessions answer client pings and never negotiate ws extensions."""

    bad_packets: BadPacketLog | None = None
    send_queue_limit: int = DEFAULT_SEND_QUEUE_LIMIT

    def handle_request(self, environ, start_response):
        for key in _STRIPPED_HANDSHAKE_HEADERS:
            environ.pop(key, None)
        return super().handle_request(environ, start_response)

    def _trigger_event(self, event, *args, **kwargs):
        if event == "connect":
            session = self.sockets.get(args[0])
            if session is not None and type(session) is Socket:
                session.__class__ = PingAnsweringSocket
        return super()._trigger_event(event, *args, **kwargs)


class LegacyServer(socketio.Server):
    """socketio.Server that connects the default namespace implicitly for legacy clients.

    Takes the same arguments as ``socketio.Server``, plus:

    :param bad_packets: where packets it refuses are counted and logged (rate-limited).
    :param answered_events: event names that must be answered even when their packet's JSON is
        unreadable (the simulator stalls on an unanswered telemetry): the handler then gets the
        packet's text instead of the decoded object, and treats it as the bad input it is.
    :param send_queue_limit: packets queued for one client before it counts as not reading.

    Binary Socket.IO packets (``45``/``46``) and binary websocket messages are refused: the
    legacy protocol has none, and python-socketio would otherwise wait for attachments and take
    the next telemetry for one (or, without an attachment count, refuse everything that follows).
    """

    def __init__(self, *args, bad_packets: BadPacketLog | None = None, answered_events: tuple[str, ...] = (),
                 send_queue_limit: int = DEFAULT_SEND_QUEUE_LIMIT, **kwargs):
        super().__init__(*args, **kwargs)
        self.bad_packets = bad_packets
        self.eio.bad_packets = bad_packets
        self.eio.send_queue_limit = send_queue_limit
        names = "|".join(re.escape(name) for name in answered_events)
        self._answered_event = re.compile(rf'2\d*\[\s*"({names})"') if answered_events else None
        self._events_dispatched = 0  # so that an event whose handler failed is not answered twice

    def _engineio_server_class(self):
        return LegacyEngineServer

    def _handle_eio_message(self, eio_sid, data):
        if isinstance(data, (bytes, bytearray)):
            self._report("binary websocket message", f"{len(data)} bytes")
            return
        if not isinstance(data, str):  # engine.io decoded a "4<JSON>" message itself: no Socket.IO type
            self._report("undecodable Socket.IO packet", f"4{str(data)[:40]}")
            return
        if data[:1] in ("5", "6"):
            self._binary_packet.pop(eio_sid, None)
            self._report("binary Socket.IO packet (45/46)", repr(data[:40]))
            return
        dispatched = self._events_dispatched
        try:
            super()._handle_eio_message(eio_sid, data)
        except Exception as exc:
            answered = self._answered_event.match(data) if self._answered_event is not None else None
            if answered is not None and self._events_dispatched == dispatched:
                self._report("unreadable JSON in an answered event", f"{type(exc).__name__}: {str(exc)[:80]}")
                self._handle_event(eio_sid, "/", None, [answered.group(1), data[:200]])
            else:
                self._report("undecodable Socket.IO packet", f"{type(exc).__name__}: {str(exc)[:80]}; {data[:40]!r}")

    def _report(self, kind: str, detail: str) -> None:
        if self.bad_packets is not None:
            self.bad_packets.report(kind, detail)

    def _handle_event(self, eio_sid, namespace, id, data):
        self._events_dispatched += 1
        namespace = namespace or "/"
        if namespace == "/" and self.manager.sid_from_eio_sid(eio_sid, namespace) is None:
            self.logger.info("implicit namespace connect for legacy client %s", eio_sid)
            self._handle_connect(eio_sid, namespace, None)
        super()._handle_event(eio_sid, namespace, id, data)


def unmask(data: bytes, mask, length: int | None = None, offset: int = 0) -> bytes:
    """XOR ``data[:length]`` with the 4-byte websocket ``mask``, starting at mask position ``offset``.

    Same contract as ``eventlet.websocket.RFC6455WebSocket._apply_mask``, without a Python
    loop per byte.
    """
    if length is None:
        length = len(data)
    if length <= 0:
        return b""
    key = bytes(mask[(offset + i) % 4] for i in range(4))
    stream = (key * (length // 4 + 1))[:length]
    value = int.from_bytes(data[:length], "big") ^ int.from_bytes(stream, "big")
    return value.to_bytes(length, "big")


def use_fast_websocket_unmasking() -> None:
    """Make eventlet's websocket use :func:`unmask` (process-wide; idempotent; same results).

    eventlet's own function stays reachable as ``RFC6455WebSocket.eventlet_apply_mask``, so the
    two can be compared in any process.
    """
    from eventlet.websocket import RFC6455WebSocket

    if "eventlet_apply_mask" not in vars(RFC6455WebSocket):
        RFC6455WebSocket.eventlet_apply_mask = vars(RFC6455WebSocket)["_apply_mask"]
    RFC6455WebSocket._apply_mask = staticmethod(unmask)


def read_messages(ws) -> Iterator[str | bytes]:
    """The messages of a server-side eventlet ``RFC6455WebSocket``, parsed from large socket reads.

    Replaces eventlet's ``_iter_frames`` (see :func:`use_fast_websocket_reads`) with the same
    outward behaviour: text messages as str, binary as bytes; pings answered and a close frame
    handled by eventlet's own ``_handle_control_frame``; a protocol violation closes the line
    with RFC 6455's status (1002 malformed, 1007 bad UTF-8 where eventlet says 1011, 1009 frame
    too large). tests/test_sio_compat.py holds it to eventlet's reader on the same byte streams.

    Unlike eventlet's reader, ``max_frame_length`` bounds the whole message, not only each
    frame: a message fragmented past it closes with 1009 as soon as the running total passes the
    limit, so a fragmented message costs at most the limit (plus one read) in memory.
    """
    from eventlet.websocket import ConnectionClosedError, FailedConnectionError

    buffer = bytearray()
    pos = 0

    def need(count: int) -> None:
        nonlocal buffer, pos
        while len(buffer) - pos < count:
            chunk = ws.socket.recv(min(max(count - len(buffer) + pos, 65536), 1 << 20))
            if not chunk:
                raise ConnectionClosedError()
            del buffer[:pos]
            pos = 0
            buffer += chunk

    parts: list[bytes] | None = None  # masked payloads of the data message being received
    keys: list[bytes] = []  # their 4-byte masks (repeated to each payload's length only once it is whole)
    kind = 1  # its opcode: 1 text, 2 binary
    message_bytes = 0  # its payload so far
    try:
        while True:
            need(2)
            first, second = buffer[pos], buffer[pos + 1]
            fin, opcode, length = first & 0x80, first & 0x0F, second & 0x7F
            if first & 0x70:
                raise FailedConnectionError(1002, "RSV bits set without a negotiated extension")
            if opcode not in (0, 1, 2, 8, 9, 10):
                raise FailedConnectionError(1002, "Unknown opcode received.")
            if not second & 0x80:
                raise FailedConnectionError(1002, "A client MUST mask all frames that it sends to the server")
            header = 2
            if length >= 126:
                header = 4 if length == 126 else 10
                need(header)
                length = int.from_bytes(buffer[pos + 2:pos + header], "big")
            if opcode & 8:
                if not fin or length > 125:
                    raise FailedConnectionError(1002, "Control frames must be final and at most 125 bytes")
            elif (opcode != 0) == (parts is not None):
                raise FailedConnectionError(1002, "Continuation frame out of place")
            if length > ws.max_frame_length:
                raise FailedConnectionError(
                    1009, f"Incoming frame of {length} bytes is above length limit of {ws.max_frame_length} bytes.")
            if not opcode & 8:
                message_bytes = length if opcode else message_bytes + length
                if message_bytes > ws.max_frame_length:
                    raise FailedConnectionError(1009, f"Fragmented message above {ws.max_frame_length} bytes.")
            need(header + 4 + length)
            start = pos + header + 4
            payload, key = bytes(buffer[start:start + length]), bytes(buffer[start - 4:start])
            pos = start + length
            if opcode & 8:
                ws._handle_control_frame(opcode, unmask(payload, key))
                continue
            if opcode:
                parts, keys, kind = [], [], opcode
            parts.append(payload)
            keys.append(key)
            if fin:  # one XOR for the whole message rather than one per 1016-byte fragment
                data = np.bitwise_xor(np.frombuffer(b"".join(parts), np.uint8),
                                      np.frombuffer(b"".join((k * (len(p) // 4 + 1))[:len(p)]
                                                             for k, p in zip(keys, parts)), np.uint8)).tobytes()
                parts = None
                if kind == 1:
                    try:
                        data = data.decode("utf-8")
                    except UnicodeDecodeError:
                        raise FailedConnectionError(1007, "Text data must be valid utf-8") from None
                yield data
    except FailedConnectionError as exc:
        ws.close(close_data=(exc.status, exc.message))
    except ConnectionClosedError:
        return
    except Exception:
        ws.close(close_data=(1011, "Internal Server Error"))
        raise


def use_fast_websocket_reads() -> None:
    """Make eventlet's server-side RFC 6455 websockets read with :func:`read_messages` (process-wide;
    idempotent). eventlet's reader stays reachable as ``RFC6455WebSocket.eventlet_iter_frames``.

    Client-side websockets and ones with a negotiated extension (never ours: the handshake drops
    them) keep eventlet's reader.
    """
    from eventlet.websocket import RFC6455WebSocket

    if "eventlet_iter_frames" in vars(RFC6455WebSocket):
        return
    eventlet_iter_frames = RFC6455WebSocket.eventlet_iter_frames = RFC6455WebSocket._iter_frames

    def _iter_frames(self):  # a generator, as eventlet's: __init__ creates it before setting client/extensions
        yield from (eventlet_iter_frames(self) if self.client or self.extensions else read_messages(self))

    RFC6455WebSocket._iter_frames = _iter_frames


class OrjsonCodec:
    """The ``json`` module python-socketio and python-engineio encode and decode packets with, on orjson.

    Pass it as ``socketio.Server(json=OrjsonCodec)``. A telemetry reply (two base64 insets) is
    encoded in 3 us instead of 35. orjson output is always compact, so the ``separators``
    the packet classes ask for are what it writes anyway; numbers too large for 64 bits
    parse as floats, never as the huge integers engineio's own wrapper guards against.

    What orjson refuses to read but JSON text may hold (``NaN``, a lone surrogate such as
    ``"\\ud83d"``, a number beyond a double) is read by the standard library instead, so a
    telemetry carrying it reaches the handler and gets the safe command; nesting too deep for
    either is a ValueError, never a RecursionError.
    """

    @staticmethod
    def dumps(obj, **_options) -> str:
        return orjson.dumps(obj).decode()

    @staticmethod
    def loads(text):
        try:
            return orjson.loads(text)
        except orjson.JSONDecodeError as exc:
            if "depth limit" in str(exc):
                raise
        try:
            return json.loads(text)
        except RecursionError:
            raise ValueError("JSON nested too deeply") from None
