"""``rover drive``: serve the Unity simulator (Autonomous Mode) over Socket.IO.

eventlet + Flask + :class:`rover.sio_compat.LegacyServer` (python-socketio 5 adapted to
the simulator's Socket.IO v2 client). Every ``telemetry`` event gets exactly one reply
from :meth:`Controller.handle`, which never raises. One Controller lives as long as the
server, so a reconnecting simulator continues the same mission. HTTP endpoints for tools:
``GET /map`` (the world map as a lossless PNG) and ``GET /status`` (JSON); the live dashboard
(:mod:`rover.dashboard`) at ``GET /``.
"""

from __future__ import annotations

import argparse
import binascii
import logging
import os
import signal
import socket
import threading
import warnings
from datetime import datetime
from typing import Callable

import cv2
import numpy as np
import pybase64

# eventlet's green DNS (dnspython, a quarter of the start-up time) is not needed to serve an address.
os.environ.setdefault("EVENTLET_NO_GREENDNS", "yes")
with warnings.catch_warnings():
    # eventlet announces its own deprecation on import; the server needs it, the user need not read it.
    warnings.filterwarnings("ignore", message=r"\s*Eventlet is deprecated", category=Warning)
    import eventlet
    import eventlet.wsgi

import socketio  # noqa: E402  (after eventlet, whose import the filter above covers)
from flask import Flask, Response, jsonify  # noqa: E402

from rover.config import ConfigError, load_config  # noqa: E402
from rover.controller import Controller  # noqa: E402
from rover.dashboard import Dashboard  # noqa: E402
from rover.recording import RecordingError, RecordingWriter  # noqa: E402
from rover.server_guard import (  # noqa: E402
    FILE_MARGIN, ConnectionGuard, RequestGuard, allowed_hosts, raise_open_file_limit,
)
from rover.sio_compat import (  # noqa: E402
    BadPacketLog, LegacyServer, OrjsonCodec, use_fast_websocket_reads, use_fast_websocket_unmasking,
)
from rover.supporting_functions import load_ground_truth  # noqa: E402

log = logging.getLogger(__name__)

SEND_BUFFER_BYTES = 128 * 1024  # per connection (Linux reserves twice this): a dozen replies, many dashboard updates


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="address to listen on (default: server.host, 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default: server.port, 4567; 0 = any free port)")
    parser.add_argument("--config", metavar="FILE", help="TOML file overlaid on the shipped configuration")
    parser.add_argument("--ground-truth", metavar="PNG", help="ground-truth map for mapped/fidelity figures")
    parser.add_argument("--record", metavar="DIR", help="record what the rover sees in the training-mode format")
    parser.add_argument("--force", action="store_true", help="allow --record into a non-empty DIR")


def run(args: argparse.Namespace) -> int:
    cv2.setNumThreads(1)  # one frame at a time: OpenCV's worker threads would only spin and contend for the cores
    config = load_config(args.config)
    host = args.host if args.host is not None else config.server.host
    port = args.port if args.port is not None else config.server.port
    if not 0 <= port < 65536:
        raise ConfigError(f"--port: {port} is not a TCP port")
    ground_truth = (load_ground_truth(args.ground_truth, config.mapping.world_size, option="--ground-truth")
                    if args.ground_truth else None)
    recorder = None
    if args.record:
        try:
            recorder = RecordingWriter(args.record, force=args.force)
        except RecordingError as exc:
            log.error("--record: %s", exc)
            return 2
    max_connections = config.server.max_connections
    files = raise_open_file_limit(2 * max_connections + FILE_MARGIN)
    if files < max_connections + FILE_MARGIN:
        max_connections = max(8, files - FILE_MARGIN)
        log.warning("open-file limit %d: serving at most %d connections (server.max_connections %d)",
                    files, max_connections, config.server.max_connections)
    try:  # a second server must fail, not share; the backlog absorbs a burst of connections
        listener = eventlet.listen((host, port), reuse_port=False, backlog=1024)
    except OSError as exc:
        log.error("cannot listen on %s:%d: %s", host, port, exc)
        if recorder is not None:
            recorder.close()
        return 1
    server = DriveServer(Controller(config, ground_truth), recorder, host=host, max_connections=max_connections)
    bound_host, bound_port = listener.getsockname()[:2]
    stop = StopRequest()
    stop.install()  # before the line below, which tells a parent process it may now signal us
    log.info("rover drive listening on http://%s:%d (Socket.IO for the simulator, /map, /status)",
             bound_host, bound_port)
    log.info("dashboard: http://%s:%d/", bound_host, bound_port)
    if recorder is not None:
        log.info("recording to %s", recorder.directory)
    try:
        server.serve(listener, stop)
    finally:
        if recorder is not None:
            recorder.close()
        log.info("stopped after %d frames", server.controller.state.frames)
    return 0


class StopRequest:
    """Set by SIGINT/SIGTERM (Ctrl-C, or ``rover mission`` ending us); the serve loop polls it.

    A handler that raised instead would land in whichever greenlet runs at that moment,
    possibly inside a Socket.IO handler that swallows it, and the server would go on.
    """

    def __init__(self):
        self.requested = False

    def __call__(self) -> bool:
        return self.requested

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, self._request)

    def _request(self, signum, frame) -> None:
        self.requested = True


class DriveServer:
    """The Socket.IO + HTTP application around one :class:`Controller` (and optional recorder).

    Every request, websocket or HTTP, passes :class:`RequestGuard` (Host/Origin checks) and every
    connection :class:`ConnectionGuard` (cap, handshake timeout); see rover/server_guard.py.
    ``host`` is the address it listens on (``--host`` or server.host), accepted in Host headers too.
    """

    def __init__(self, controller: Controller, recorder: RecordingWriter | None = None, host: str | None = None,
                 max_connections: int | None = None):
        self.controller = controller
        self.recorder = recorder
        self.host = host
        settings = controller.config.server
        use_fast_websocket_unmasking()
        use_fast_websocket_reads()
        self.bad_packets = BadPacketLog(logging.getLogger("rover.drive_rover.packets"), settings.warning_interval)
        library_log = logging.getLogger("rover.drive_rover.socketio")
        library_log.setLevel(logging.WARNING)
        library_log.addFilter(self.bad_packets)
        self.sio = LegacyServer(
            async_mode="eventlet", async_handlers=False, json=OrjsonCodec,
            max_http_buffer_size=settings.max_message_bytes, logger=library_log, engineio_logger=library_log,
            bad_packets=self.bad_packets, answered_events=("telemetry",), send_queue_limit=settings.send_queue_limit)
        self.sio.on("telemetry", self._on_telemetry)
        self.app = Flask(__name__)
        self.app.add_url_rule("/map", "map", self._map_png)
        self.app.add_url_rule("/status", "status", self._status_json)
        self.dashboard = Dashboard(controller, sleep=eventlet.sleep)
        self.dashboard.register(self.app)
        self.connections = ConnectionGuard(max_connections or settings.max_connections, settings.handshake_timeout,
                                           self.bad_packets)
        self.wsgi = RequestGuard(socketio.WSGIApp(self.sio, self.app), (), self.bad_packets, self.connections)

    def serve(self, listener, stopped: Callable[[], bool], poll: float = 0.1) -> None:
        """Serve on an eventlet listening socket until ``stopped()`` is true (checked every ``poll`` s).

        Open connections are abandoned rather than awaited: a connected simulator never hangs up.
        """
        self.wsgi.allow(allowed_hosts(listener.getsockname()[1], self.host))
        if listener.family in (socket.AF_INET, socket.AF_INET6):
            # Accepted sockets inherit both. Without TCP_NODELAY Nagle holds a reply written while the
            # previous one is unacknowledged, and the simulator's delayed ACK stalled such a reply up to
            # 40 ms. A bounded send buffer keeps a client that does not read from parking megabytes of
            # replies in the kernel, so it shows as send_queue_limit packets waiting for it.
            listener.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        worker = eventlet.spawn(eventlet.wsgi.server, listener, self.wsgi, log=_WsgiLog(), debug=False,
                                custom_pool=self.connections,
                                socket_timeout=self.controller.config.server.handshake_timeout)
        try:
            while not stopped() and not worker.dead:
                eventlet.sleep(poll)
            if worker.dead:
                worker.wait()  # re-raises whatever ended the server
            else:
                worker.kill()
        finally:
            self.connections.stop()

    def _on_telemetry(self, sid: str, *args) -> None:
        payload = args[0] if len(args) == 1 else ({} if not args else list(args))
        event, reply = self.controller.handle(payload)
        self.sio.emit(event, reply, to=sid)
        self.connections.note_telemetry(self.sio.get_environ(sid))
        if self.recorder is not None and self.controller.answered_telemetry is not None:
            self._record(self.controller.answered_telemetry, payload)
        line = self.controller.poll_status_line()
        if line is not None:
            log.info("%s", line)
        # The reply waits in engine.io's queue for its writer greenlet, which runs only when this one
        # blocks. The simulator keeps two telemetry in flight, so the next one is usually waiting
        # already: without this yield its whole handling would pass before this reply left.
        eventlet.sleep(0)

    def _record(self, telemetry, payload: dict) -> None:
        try:
            jpeg = pybase64.b64decode(payload["image"], validate=True)
            self.recorder.write(telemetry, datetime.now(), jpeg=jpeg)
        except (OSError, ValueError, binascii.Error) as exc:
            log.error("recording failed, stopped recording: %s", exc)
            self.recorder.close()
            self.recorder = None

    def _map_png(self) -> Response:
        image = self.controller.state.worldmap.image()
        ok, png = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
        if not ok:
            return Response("map encoding failed", status=500)
        return Response(png.tobytes(), mimetype="image/png")

    def _status_json(self) -> Response:
        return jsonify({**self.controller.status(), "bad_packets": dict(self.bad_packets.counts),
                        "connections": self.connections.stats()})


class _WsgiLog:
    """eventlet.wsgi's logger: its per-request and start/exit lines go to debug, errors stay errors."""

    _log = logging.getLogger("rover.drive_rover.wsgi")

    def info(self, message: str, *args) -> None:
        self._log.debug(message, *args)

    debug = info

    def error(self, message: str, *args) -> None:
        self._log.error(message, *args)
