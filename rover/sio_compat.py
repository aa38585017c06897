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

Verified against python-socketio 5.19.0, python-engineio 4.15.3 and eventlet 0.41.4 (the
hooks used: ``socketio.Server._handle_event``, ``_handle_connect``,
``_engineio_server_class``, ``engineio.Server._trigger_event`` on ``connect`` (called after
the session's socket is registered and before the websocket loop starts) and
``engineio.socket.Socket.receive``). tests/test_server.py exercises all of it with a
simulator-faithful client, so a dependency upgrade that moves these hooks fails there.

Separately, :func:`use_fast_websocket_unmasking` replaces eventlet's byte-by-byte unmasking
of client frames (every simulator frame is masked: about 3 ms of server CPU per telemetry,
more than the whole perception pipeline) by an equivalent big-integer XOR, and
:func:`use_fast_websocket_reads` parses client frames from large socket reads (eventlet reads
each frame's header, length, mask and payload separately: about 30 green reads and as many
Python-level steps for one telemetry in 1016-byte fragments).
"""

from __future__ import annotations

from collections.abc import Iterator

import engineio
import numpy as np
import orjson
import socketio
from engineio import packet as eio_packet
from engineio.socket import Socket

_STRIPPED_HANDSHAKE_HEADERS = ("HTTP_SEC_WEBSOCKET_PROTOCOL", "HTTP_SEC_WEBSOCKET_EXTENSIONS")


class PingAnsweringSocket(Socket):
    """An engine.io socket that also answers client-initiated pings (engine.io v3 style)."""

    def receive(self, pkt):
        if pkt.packet_type == eio_packet.PING:
            self.send(eio_packet.Packet(eio_packet.PONG, data=pkt.data))
            return
        super().receive(pkt)


class LegacyEngineServer(engineio.Server):
    """engine.io server whose sessions answer client pings and never negotiate ws extensions."""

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

    Takes the same arguments as ``socketio.Server``.
    """

    def _engineio_server_class(self):
        return LegacyEngineServer

    def _handle_event(self, eio_sid, namespace, id, data):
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
    """
    from eventlet.websocket import ConnectionClosedError, FailedConnectionError

    buffer = bytearray()
    pos = 0

    def need(count: int) -> None:
        nonlocal buffer, pos
        while len(buffer) - pos < count:
            chunk = ws.socket.recv(max(count, 65536))
            if not chunk:
                raise ConnectionClosedError()
            del buffer[:pos]
            pos = 0
            buffer += chunk

    parts: list[bytes] | None = None  # masked payloads of the data message being received
    keys: list[bytes] = []  # their masks, each repeated to its payload's length
    kind = 1  # its opcode: 1 text, 2 binary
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
            keys.append((key * (length // 4 + 1))[:length])
            if fin:  # one XOR for the whole message rather than one per 1016-byte fragment
                data = np.bitwise_xor(np.frombuffer(b"".join(parts), np.uint8),
                                      np.frombuffer(b"".join(keys), np.uint8)).tobytes()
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
    """

    @staticmethod
    def dumps(obj, **_options) -> str:
        return orjson.dumps(obj).decode()

    loads = staticmethod(orjson.loads)
