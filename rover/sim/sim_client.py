"""The simulator's side of the socket: drives a :class:`RoverSim` against a controller server.

Behaves as the Unity simulator does on the wire (sim-facts §5, §6): it connects with the
legacy client (raw websocket, no namespace CONNECT, client ping, 1016-byte fragments), sends
two telemetry messages per (re)connect (websocket open + engine.io OPEN), answers every
``data``/``manual``/``pickup``/``fixed_turn`` with exactly one telemetry message, sends nothing
for a command the simulator would drop, and reconnects immediately when the line drops.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

from rover.sim.legacy_client import LegacyClient, LegacyProtocolError
from rover.sim.simulator import RoverSim

log = logging.getLogger(__name__)

RECONNECT_DELAY = 0.005  # [s] the simulator's reconnectDelay (5 ms, no backoff)
PING_INTERVAL = 25.0  # [s] wall time after a pong before the simulator's client pings again
REPLY_EVENTS = ("data", "manual", "pickup", "fixed_turn")

# Called after every frame with (telemetry payload or None, info); return True to stop.
FrameHook = Callable[[dict | None, dict], bool]


@dataclass
class ClientStats:
    connections: int = 0
    telemetry_sent: int = 0
    events_received: int = 0
    ignored_events: int = 0  # events the simulator has no handler for
    pings_sent: int = 0  # "2" packets after the one each connect sends
    replies_drained: int = 0  # replies to the last telemetry, read (not answered) when the run ends


def _ignore(_telemetry: dict | None, _info: dict) -> bool:
    return False


class SimClient:
    """Runs one :class:`RoverSim` over the socket until ``on_frame`` says stop or ``wall_limit`` passes."""

    def __init__(self, sim: RoverSim, host: str = "127.0.0.1", port: int = 4567, realtime: bool = False,
                 receive_timeout: float = 1.0, ping_interval: float = PING_INTERVAL):
        self.sim = sim
        self.host = host
        self.port = port
        self.realtime = realtime
        self.receive_timeout = receive_timeout
        self.ping_interval = ping_interval
        self.stats = ClientStats()
        self._next_frame: float | None = None  # [s] monotonic time the next real-time frame is due

    def run(self, on_frame: FrameHook = _ignore, wall_limit: float | None = None,
            connect_limit: float | None = None, peer_alive: Callable[[], bool] = lambda: True) -> ClientStats:
        """Connect (retrying like the simulator) and exchange messages until told to stop.

        :param on_frame: called after every simulated frame; returning True ends the run.
        :param wall_limit: stop after this many wall-clock seconds.
        :param connect_limit: give up (ConnectionError) if no connection succeeds within this many seconds.
        :param peer_alive: checked whenever the line is quiet or down; False raises ConnectionError
            (the simulator itself would wait forever, a mission should not).
        """
        self._peer_alive = peer_alive
        started = time.monotonic()
        client = LegacyClient(self.host, self.port, timeout=max(self.receive_timeout, 1.0))
        while True:
            try:
                client.connect()
            except (OSError, LegacyProtocolError) as exc:
                client.close()
                self._check_peer()
                now = time.monotonic()
                if connect_limit is not None and self.stats.connections == 0 and now - started > connect_limit:
                    raise ConnectionError(f"no controller at {self.host}:{self.port}: {exc}") from None
                if wall_limit is not None and now - started > wall_limit:
                    return self.stats
                time.sleep(RECONNECT_DELAY)
                continue
            self.stats.connections += 1
            log.info("connected to %s:%d (connection %d)", self.host, self.port, self.stats.connections)
            try:
                if self._exchange(client, on_frame, started, wall_limit):
                    return self.stats
            except (OSError, LegacyProtocolError, ConnectionError) as exc:
                self._check_peer()
                log.warning("connection lost (%s); reconnecting", exc)
            finally:
                client.close()

    def _exchange(self, client: LegacyClient, on_frame: FrameHook, started: float,
                  wall_limit: float | None) -> bool:
        """One connection's lifetime; True when the run should end."""
        sent_before, replies = self.stats.telemetry_sent, 0

        def finish() -> bool:
            self._drain(client, self.stats.telemetry_sent - sent_before - replies)
            return True

        for _ in range(2):
            if self._frame(client, "open", None, on_frame):
                return finish()
        last_ping = time.monotonic()  # LegacyClient.connect sent the first "2"
        while True:
            now = time.monotonic()
            if wall_limit is not None and now - started > wall_limit:
                return finish()
            if client.pong_received and now - last_ping >= self.ping_interval:
                client.pong_received = False
                client.send_text("2")
                self.stats.pings_sent += 1
                last_ping = now
            try:
                name, data = client.receive_event(self.receive_timeout)
            except TimeoutError:
                self._check_peer()
                continue
            self.stats.events_received += 1
            if name in REPLY_EVENTS:
                replies += 1
            else:
                self.stats.ignored_events += 1
            if self._frame(client, name, data, on_frame):
                return finish()

    def _drain(self, client: LegacyClient, outstanding: int, timeout: float = 5.0) -> None:
        """Wait for the controller to answer the telemetry still in flight, so that its state
        (map, counters) has seen every frame the simulator produced when the run ends."""
        deadline = time.monotonic() + timeout
        while outstanding > 0 and time.monotonic() < deadline:
            try:
                name, _ = client.receive_event(max(deadline - time.monotonic(), 0.001))
            except TimeoutError:
                return
            if name in REPLY_EVENTS:
                outstanding -= 1
                self.stats.replies_drained += 1

    def _check_peer(self) -> None:
        if not self._peer_alive():
            raise ConnectionError(f"the controller at {self.host}:{self.port} has gone away")

    def _frame(self, client: LegacyClient, event: str, data: object, on_frame: FrameHook) -> bool:
        late = self._wait_for_frame() if self.realtime else 0.0
        telemetry, _, _, _, info = self.sim.step(event, data, late=late)
        if telemetry is not None:
            client.send_event("telemetry", telemetry)
            self.stats.telemetry_sent += 1
        return on_frame(telemetry, info)

    def _wait_for_frame(self) -> float:
        """Real time as Unity keeps it: frames at most every ``frame_dt`` of wall time, each frame's
        simulated time advancing by the wall time since the last one. An event that arrives early
        waits for its frame; one that arrives late gets its frame at once and returns how late it
        is, which the simulator lets pass under the old command. Time lost is never made up by
        running faster, so simulated time keeps pace with the wall clock and a slow controller
        simply gets fewer frames a second."""
        now = time.monotonic()
        due = now if self._next_frame is None else self._next_frame
        if now < due:
            time.sleep(due - now)
        late = max(now - due, 0.0)
        self._next_frame = max(now, due) + self.sim.frame_dt
        return late
