"""What stands between ``rover drive`` and a hostile page or a flood of connections.

* :class:`RequestGuard`, a WSGI middleware every request passes through (the Socket.IO
  websocket, ``/status``, ``/map`` and any route added later): it refuses a ``Host`` that is not
  this server's loopback name and port (DNS rebinding: ``evil.example`` resolving to 127.0.0.1
  sends ``Host: evil.example:4567`` with a matching ``Origin``) and an ``Origin`` that is not one
  of those names either.
* :class:`ConnectionGuard`, the green pool eventlet.wsgi spawns one green thread per connection
  from: it holds at most ``max_connections`` connections, closes one that has not sent a complete
  request within ``handshake_timeout`` seconds (of its accept, or of its previous response), and
  when a new connection arrives at the cap it closes the least valuable one instead of refusing
  the newcomer: first connections waiting for a request, then idle HTTP ones, then websockets that
  never sent telemetry, and a websocket carrying telemetry (the simulator's) last.
"""

from __future__ import annotations

import logging
import os
import resource
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

os.environ.setdefault("EVENTLET_NO_GREENDNS", "yes")  # as in rover.drive_rover, whichever is imported first
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r"\s*Eventlet is deprecated", category=Warning)
    import eventlet
    from eventlet import greenio

from rover.sio_compat import BadPacketLog

log = logging.getLogger(__name__)

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
FILE_MARGIN = 64  # [descriptors] beyond the connection cap: listener, log, recording, images, map


def allowed_hosts(port: int, host: str | None = None) -> frozenset[str]:
    """The ``Host`` header values this server answers to (lower case): the loopback names with
    ``port``, plus ``host`` (``--host``) when given, plus the bare names when ``port`` is 80."""
    names = list(LOOPBACK_NAMES)
    if host:
        names.append(f"[{host}]" if ":" in host and not host.startswith("[") else host)
    values = {f"{name.lower()}:{port}" for name in names}
    if port == 80:
        values |= {name.lower() for name in names}
    return frozenset(values)


@dataclass
class _Connection:
    """What the guard knows of one client connection."""

    sock: object
    since: float  # [s, monotonic] accepted, or its last response finished
    in_request: bool = False  # the application is serving it (a websocket stays here until it ends)
    websocket: bool = False
    telemetry_at: float | None = None  # last telemetry it carried
    closed: bool = field(default=False, repr=False)

    def rank(self) -> tuple[int, float]:
        """Lower is closed first when the cap is reached."""
        if self.telemetry_at is not None:
            return 3, self.telemetry_at
        if self.websocket:
            return 2, self.since
        return (1 if self.in_request else 0), self.since


class ConnectionGuard(eventlet.GreenPool):
    """An eventlet GreenPool for ``eventlet.wsgi.server(custom_pool=...)``; see the module docstring."""

    def __init__(self, max_connections: int, handshake_timeout: float, bad_packets: BadPacketLog,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__(size=2 * max_connections + FILE_MARGIN)  # evicted threads take a moment to end
        self.max_connections = max_connections
        self.handshake_timeout = handshake_timeout
        self.bad_packets = bad_packets
        self.clock = clock
        self.connections: dict[int, _Connection] = {}  # by id() of the client socket
        self.evicted = 0
        self.timed_out = 0
        self._watchdog = None

    def spawn(self, function, connection, *args, **kwargs):
        """Called by eventlet.wsgi for every accepted connection ``[address, socket, state]``."""
        if self._watchdog is None:
            self._watchdog = eventlet.spawn(self._expire_forever)
        sock = connection[1]
        key = id(sock)
        self.connections[key] = _Connection(sock, self.clock())
        while len(self.connections) > self.max_connections:
            victim = min((c for k, c in self.connections.items() if k != key), key=_Connection.rank)
            self.evicted += 1
            self.bad_packets.report("connection closed at the connection cap",
                                    f"{self.max_connections} open; closed the least active")
            self._close(victim)

        def serve():
            try:
                return function(connection, *args, **kwargs)
            finally:
                self.connections.pop(key, None)

        return super().spawn(serve)

    def connection_of(self, environ: dict) -> _Connection | None:
        wsgi_input = environ.get("eventlet.input")
        sock = wsgi_input.get_socket() if wsgi_input is not None else None
        return self.connections.get(id(sock))

    def note_telemetry(self, environ: dict | None) -> None:
        """The connection of ``environ`` carries telemetry: it is the last to be closed at the cap."""
        connection = self.connection_of(environ) if environ else None
        if connection is not None:
            connection.telemetry_at = self.clock()

    def expire(self) -> None:
        """Close every connection that has waited longer than ``handshake_timeout`` for a request."""
        deadline = self.clock() - self.handshake_timeout
        for connection in [c for c in self.connections.values() if not c.in_request and c.since < deadline]:
            self.timed_out += 1
            self.bad_packets.report("connection without a request within the handshake timeout",
                                    f"{self.handshake_timeout:g} s")
            self._close(connection)

    def stop(self) -> None:
        """Stop the handshake-timeout watchdog (the server has stopped)."""
        if self._watchdog is not None:
            self._watchdog.kill()
            self._watchdog = None

    def _expire_forever(self) -> None:
        while True:
            eventlet.sleep(min(1.0, self.handshake_timeout / 4))
            self.expire()

    def _close(self, connection: _Connection) -> None:
        """Shut the socket down: the green thread serving it sees the end of its stream and ends."""
        self.connections.pop(id(connection.sock), None)
        connection.closed = True
        greenio.shutdown_safe(connection.sock)

    def stats(self) -> dict:
        return {"open": len(self.connections), "max": self.max_connections, "closed_at_cap": self.evicted,
                "timed_out": self.timed_out}


class RequestGuard:
    """WSGI middleware: Host and Origin checks for every request, and connection bookkeeping.

    :param app: the application (Socket.IO + Flask) behind it.
    :param hosts: accepted ``Host`` values, see :func:`allowed_hosts`.
    :param connections: the :class:`ConnectionGuard` the server spawns connections from, or None.
    """

    def __init__(self, app, hosts: Iterable[str], bad_packets: BadPacketLog,
                 connections: ConnectionGuard | None = None):
        self.app = app
        self.bad_packets = bad_packets
        self.connections = connections
        self.allow(hosts)

    def allow(self, hosts: Iterable[str]) -> None:
        """Accept these ``Host`` values (and the same as ``Origin``) from now on."""
        self.hosts = frozenset(h.lower() for h in hosts)
        self.origins = frozenset(f"{scheme}://{h}" for h in self.hosts for scheme in ("http", "https"))

    def refusal(self, environ: dict) -> str | None:
        """Why this request is refused, or None."""
        host = environ.get("HTTP_HOST", "").strip().lower()
        if host not in self.hosts:
            return f"Host {host[:80]!r} is not this server"
        origin = environ.get("HTTP_ORIGIN")
        if origin is not None and origin.strip().lower() not in self.origins:
            return f"Origin {origin[:80]!r} is not this server"
        return None

    def __call__(self, environ: dict, start_response):
        problem = self.refusal(environ)
        if problem is not None:
            self.bad_packets.report("request refused (Host/Origin)", problem)
            body = f"403 Forbidden: {problem}\n".encode("utf-8", "replace")
            start_response("403 Forbidden", [("Content-Type", "text/plain; charset=utf-8"),
                                              ("Content-Length", str(len(body))), ("Connection", "close")])
            return [body]
        connection = self.connections.connection_of(environ) if self.connections is not None else None
        if connection is None:
            return self.app(environ, start_response)
        connection.in_request = True
        connection.websocket = environ.get("HTTP_UPGRADE", "").lower() == "websocket"
        try:
            result = self.app(environ, start_response)
        except BaseException:
            self._finished(connection)
            raise
        if isinstance(result, list):  # complete already (and eventlet sizes it for Content-Length)
            self._finished(connection)
            return result
        return _Closing(result, lambda: self._finished(connection))

    def _finished(self, connection: _Connection) -> None:
        connection.in_request = connection.websocket = False
        connection.since = self.connections.clock()


class _Closing:
    """A WSGI response iterable that calls ``on_close`` once the server is done with it."""

    def __init__(self, result, on_close: Callable[[], None]):
        self._result = result
        self._on_close = on_close

    def __iter__(self):
        return iter(self._result)

    def close(self) -> None:
        try:
            if hasattr(self._result, "close"):
                self._result.close()
        finally:
            self._on_close()


def raise_open_file_limit(needed: int) -> int:
    """Raise this process's soft limit on open files to ``needed`` (at most the hard limit).

    Returns the soft limit now in force; a server that runs out of descriptors stops accepting.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < needed:
        target = needed if hard == resource.RLIM_INFINITY else min(needed, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as exc:
            log.warning("cannot raise the open-file limit to %d: %s", target, exc)
    return soft
