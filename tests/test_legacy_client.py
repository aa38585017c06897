"""LegacyClient on the wire: a raw TCP peer checks it behaves like the simulator's websocket-sharp client."""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import socket
import struct
import threading

import numpy as np
import pytest
import websocket

from rover.sim.legacy_client import FRAGMENT_BYTES, LegacyClient, LegacyProtocolError, text_frames

WS_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


class RawPeer:
    """A one-connection websocket server written from RFC 6455, recording what the client sends."""

    def __init__(self, extra_101_headers: str = ""):
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.extra = extra_101_headers
        self.request = ""
        self.frames: list[tuple[int, int, bool, bytes]] = []  # (fin, opcode, masked, payload)
        self.connected = threading.Event()
        self.conn: socket.socket | None = None
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        conn, _ = self.listener.accept()
        conn.settimeout(5)
        head = b""
        while b"\r\n\r\n" not in head:
            head += conn.recv(4096)
        self.request = head.decode("latin-1")
        key = next(line.split(":", 1)[1].strip() for line in self.request.split("\r\n")
                   if line.lower().startswith("sec-websocket-key:"))
        accept = base64.b64encode(hashlib.sha1(key.encode() + WS_GUID).digest()).decode()
        conn.sendall((f"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      f"Sec-WebSocket-Accept: {accept}\r\n{self.extra}\r\n").encode())
        self.conn = conn
        self.connected.set()

    def send_text(self, text: str) -> None:
        data = text.encode()
        header = bytes([0x81, len(data)]) if len(data) < 126 else struct.pack("!BBH", 0x81, 126, len(data))
        self.conn.sendall(header + data)

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.conn.recv(n - len(out))
            assert chunk, "client closed"
            out += chunk
        return out

    def read_frame(self) -> tuple[int, int, bool, bytes]:
        first, second = self._read(2)
        length = second & 0x7F
        if length == 126:
            length = struct.unpack("!H", self._read(2))[0]
        elif length == 127:
            length = struct.unpack("!Q", self._read(8))[0]
        masked = bool(second & 0x80)
        mask = self._read(4) if masked else b"\0\0\0\0"
        payload = bytes(b ^ mask[i % 4] for i, b in enumerate(self._read(length)))
        frame = (first >> 7, first & 0x0F, masked, payload)
        self.frames.append(frame)
        return frame

    def read_message(self) -> str:
        parts = []
        while True:
            fin, _, _, payload = self.read_frame()
            parts.append(payload)
            if fin:
                return b"".join(parts).decode()

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listener.close()


@pytest.fixture
def peer():
    peer = RawPeer()
    yield peer
    peer.close()


@contextlib.contextmanager
def connected_client(peer: RawPeer):
    """A LegacyClient through its handshake with ``peer``; the peer hangs up first on exit, so the
    client's close does not wait for a close frame."""
    client = LegacyClient("127.0.0.1", peer.port, timeout=5)
    opener = threading.Thread(target=client.connect)
    opener.start()
    assert peer.connected.wait(5)
    peer.send_text('0{"sid":"abc","upgrades":[],"pingInterval":25000,"pingTimeout":20000}')
    opener.join(5)
    try:
        yield client
    finally:
        peer.close()
        client.close()


def test_handshake_like_websocket_sharp_and_client_ping(peer):
    with connected_client(peer) as client:
        request = peer.request.lower()
        assert request.startswith("get /socket.io/?eio=4&transport=websocket http/1.1")
        assert "sec-websocket-version: 13" in request
        for absent in ("origin:", "sec-websocket-protocol", "sec-websocket-extensions"):
            assert absent not in request
        assert client.sid == "abc"
        assert peer.read_message() == "2"  # the client pings first, and never sends "40"


def test_events_go_out_as_masked_1016_byte_fragments(peer):
    with connected_client(peer) as client:
        assert peer.read_message() == "2"
        payload = {"image": "A" * 3000, "note": "größe"}
        client.send_event("telemetry", payload)
        message = peer.read_message()
        assert message == "42" + json.dumps(["telemetry", payload], separators=(",", ":"), ensure_ascii=False)
        fragments = peer.frames[1:]
        assert len(fragments) == -(-len(message.encode()) // FRAGMENT_BYTES) >= 3
        assert [f[1] for f in fragments] == [1] + [0] * (len(fragments) - 1)  # text, then continuations
        assert [f[0] for f in fragments] == [0] * (len(fragments) - 1) + [1]
        assert all(len(f[3]) == FRAGMENT_BYTES for f in fragments[:-1])
        assert all(f[2] for f in peer.frames)  # every client frame is masked


def test_receive_answers_pings_and_ignores_what_the_simulator_ignores(peer):
    with connected_client(peer) as client:
        assert peer.read_message() == "2"
        for packet in ('40{"sid":"xyz"}', "40", "3", "2", "1", "6", "41", '42/other,7["data",{"a":"1"}]'):
            peer.send_text(packet)
        assert client.receive_event() == ("data", {"a": "1"})
        assert client.pong_received and client.server_pings_answered == 1
        assert peer.read_message() == "3"
        assert client.ignored_packets == ['40{"sid":"xyz"}', "40", "1", "6", "41"]
        peer.send_text('42["manual"]')
        assert client.receive_event() == ("manual", {})
        with pytest.raises(TimeoutError):
            client.receive_event(timeout=0.2)


@pytest.mark.parametrize("packet", ['42["data","not an object"]', '42[1,{}]', '42["a",{},{}]', "42[]", "42"])
def test_a_malformed_event_drops_the_connection_like_the_simulator(peer, packet):
    with connected_client(peer) as client:
        peer.send_text(packet)
        with pytest.raises(LegacyProtocolError):
            client.receive_event()
        with pytest.raises(ConnectionError):
            client.send_event("telemetry", {})


@pytest.mark.parametrize("header", ["Sec-WebSocket-Extensions: permessage-deflate", "Sec-WebSocket-Protocol: chat",
                                    "Sec-WebSocket-Version: 8"])
def test_a_101_with_protocol_extensions_or_other_version_is_rejected(header):
    peer = RawPeer(extra_101_headers=header + "\r\n")
    try:
        with pytest.raises(LegacyProtocolError, match="(?i)" + header.split(":")[0]):
            LegacyClient("127.0.0.1", peer.port, timeout=5).connect()
    finally:
        peer.close()


def test_fast_unmasking_equals_eventlets_byte_loop():
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"\s*Eventlet is deprecated", category=Warning)
        from eventlet.websocket import RFC6455WebSocket
    from rover.sio_compat import unmask

    slots = vars(RFC6455WebSocket)
    reference = slots.get("eventlet_apply_mask", slots["_apply_mask"]).__func__
    assert reference is not unmask
    rng = np.random.default_rng(7)
    for size in (0, 1, 3, 4, 5, 1016, 4099):
        data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        mask = tuple(int(v) for v in rng.integers(0, 256, 4))
        for offset in (0, 1, 2, 3, 1016):
            for length in {None, size, max(size - 3, 0)}:
                assert unmask(data, mask, length, offset) == reference(data, mask, length, offset)


@pytest.mark.parametrize("size", [0, 1, 125, 126, 1015, 1016, 1017, 3000, 70000])
def test_one_buffer_framing_equals_websocket_clients_frame_by_frame(size):
    """text_frames writes what websocket-client's ABNF would for each fragment with the same mask keys."""
    rng = np.random.default_rng(size)
    payload = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
    count = max(1, -(-size // FRAGMENT_BYTES))
    keys = rng.integers(0, 256, 4 * count, dtype=np.uint8).tobytes()
    expected = b""
    for index in range(count):
        chunk = payload[index * FRAGMENT_BYTES:(index + 1) * FRAGMENT_BYTES]
        frame = websocket.ABNF.create_frame(chunk, websocket.ABNF.OPCODE_TEXT if index == 0
                                            else websocket.ABNF.OPCODE_CONT, fin=int(index == count - 1))
        frame.get_mask_key = lambda _length, key=keys[4 * index:4 * index + 4]: key
        expected += frame.format()
    assert text_frames(payload, FRAGMENT_BYTES, keys) == expected
    with pytest.raises(ValueError, match="mask key"):
        text_frames(payload, FRAGMENT_BYTES, keys[:-1])
