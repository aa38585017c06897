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
:func:`use_buffered_websocket_reads` serves eventlet's many small socket reads (each frame's
header, length, mask and payload: about 30 for one telemetry in 1016-byte fragments) from
one large read.
"""

from __future__ import annotations

import engineio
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


class BufferedReads:
    """A socket whose ``recv`` is served from a buffer refilled by one large read of the real socket.

    Same contract as ``socket.recv`` (at most ``size`` bytes, b"" at end of stream, the real
    socket's timeouts and errors); every other attribute is the wrapped socket's.
    """

    CHUNK = 65536  # [bytes] asked of the real socket per refill

    def __init__(self, sock):
        self._sock = sock
        self._buffer = b""
        self._offset = 0

    def recv(self, size: int) -> bytes:
        if self._offset >= len(self._buffer):
            self._buffer = self._sock.recv(max(size, self.CHUNK))
            self._offset = 0
        chunk = self._buffer[self._offset:self._offset + size]
        self._offset += len(chunk)
        return chunk

    def __getattr__(self, name):
        return getattr(self._sock, name)


def use_buffered_websocket_reads() -> None:
    """Make eventlet's RFC 6455 websockets read through :class:`BufferedReads` (process-wide; idempotent)."""
    from eventlet.websocket import RFC6455WebSocket

    if "eventlet_init" in vars(RFC6455WebSocket):
        return
    eventlet_init = RFC6455WebSocket.eventlet_init = RFC6455WebSocket.__init__

    def __init__(self, sock, *args, **kwargs):
        eventlet_init(self, sock, *args, **kwargs)
        self.socket = BufferedReads(self.socket)

    RFC6455WebSocket.__init__ = __init__
