"""The compat layer's websocket reader against eventlet's own, on the same client byte streams."""

from __future__ import annotations

import json
import os
import socket
import struct
import warnings

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover.sim.legacy_client import client_frame as frame
from rover.sio_compat import OrjsonCodec, read_messages, use_fast_websocket_reads

os.environ.setdefault("EVENTLET_NO_GREENDNS", "yes")  # as rover.drive_rover imports eventlet
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r"\s*Eventlet is deprecated", category=Warning)
    from eventlet.websocket import RFC6455WebSocket

use_fast_websocket_reads()
EVENTLET_READER = vars(RFC6455WebSocket)["eventlet_iter_frames"]


def fragments(opcode: int, payload: bytes, size: int) -> list[bytes]:
    """A data message split into frames of ``size`` payload bytes, as websocket-sharp sends long text."""
    pieces = [payload[i:i + size] for i in range(0, len(payload), size)] or [b""]
    return [frame(opcode if i == 0 else 0, piece, fin=i == len(pieces) - 1) for i, piece in enumerate(pieces)]


def server_frames(data: bytes) -> list[tuple[int, bytes]]:
    """(opcode, payload) of the unmasked frames a server wrote; a close frame's payload cut to its status code."""
    out, pos = [], 0
    while pos + 2 <= len(data):
        opcode, length = data[pos] & 0x0F, data[pos + 1] & 0x7F
        pos += 2
        if length == 126:
            length, pos = struct.unpack_from("!H", data, pos)[0], pos + 2
        elif length == 127:
            length, pos = struct.unpack_from("!Q", data, pos)[0], pos + 8
        payload = data[pos:pos + length]
        out.append((opcode, payload[:2] if opcode == 8 else payload))
        pos += length
    return out


class KeptOpen:
    """A socket whose close() only shuts down writing, so the peer still reads what was sent before it."""

    def __init__(self, sock: socket.socket):
        self._sock = sock

    def close(self) -> None:
        self._sock.shutdown(socket.SHUT_WR)

    def __getattr__(self, name):
        return getattr(self._sock, name)


def run(reader, stream: bytes, max_frame_length: int = 8 << 20) -> tuple[list, list[tuple[int, bytes]], str]:
    """Feed ``stream`` to a server-side websocket read by ``reader``: (messages, frames sent back, outcome)."""
    ours, theirs = socket.socketpair()
    try:
        ws = RFC6455WebSocket(KeptOpen(ours), {"PATH_INFO": "/socket.io/"}, version=13,
                              max_frame_length=max_frame_length)
        theirs.sendall(stream)
        theirs.shutdown(socket.SHUT_WR)
        messages, outcome = [], "end of stream"
        try:
            for message in reader(ws):
                messages.append(message)
        except Exception as exc:  # the reader re-raises what it does not know, after closing with 1011
            outcome = type(exc).__name__
        if not ws.websocket_closed:
            ours.shutdown(socket.SHUT_WR)
        sent = b""
        while chunk := theirs.recv(65536):
            sent += chunk
        return messages, server_frames(sent), outcome
    finally:
        ours.close()
        theirs.close()


def same_as_eventlet(stream: bytes, max_frame_length: int = 8 << 20) -> tuple:
    expected = run(EVENTLET_READER, stream, max_frame_length)
    assert run(read_messages, stream, max_frame_length) == expected
    return expected


def test_a_fragmented_telemetry_with_pings_in_between_reads_as_eventlet_reads_it():
    text = '42["telemetry",{"image":"' + "QUJD" * 3000 + '","speed":"1,0000"}]'
    pieces = fragments(1, text.encode(), 1016)
    stream = frame(9, b"ping!") + b"".join(pieces[:3]) + frame(10, b"") + b"".join(pieces[3:]) + frame(1, b"2")
    messages, sent, outcome = same_as_eventlet(stream)
    assert messages == [text, "2"] and sent == [(10, b"ping!")] and outcome == "end of stream"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([1, 2]), st.binary(max_size=3000), st.integers(1, 1100),
                          st.booleans()), max_size=6))
def test_random_message_streams_read_as_eventlet_reads_them(messages):
    stream = b""
    for opcode, payload, size, ping_first in messages:
        if opcode == 1:
            payload = payload.decode("latin-1").encode()  # valid UTF-8 of any code points up to 255
        if ping_first:
            stream += frame(9, payload[:125])
        stream += b"".join(fragments(opcode, payload, size))
    got, _, outcome = same_as_eventlet(stream)
    assert len(got) == len(messages) and outcome == "end of stream"


@pytest.mark.parametrize("stream, status", [
    (frame(1, b"plain", masked=False), 1002),  # clients must mask
    (frame(1, b"x", rsv=4), 1002),  # no extension negotiated
    (frame(3, b"x"), 1002),  # reserved opcode
    (frame(0, b"x"), 1002),  # continuation with nothing to continue
    (frame(1, b"a", fin=False) + frame(1, b"b"), 1002),  # a new message inside a fragmented one
    (frame(9, b"p" * 126), 1002),  # control frames carry at most 125 bytes
    (frame(9, b"p", fin=False), 1002),  # and are never fragmented
    (frame(1, b"\xff\xfe"), 1007),  # text must be UTF-8 (eventlet says 1011 and raises; RFC 6455 says 1007)
    (frame(2, b"b" * 2000), 1009),  # above the frame limit (1000 bytes here)
    (frame(8, struct.pack("!H", 1000)), 1000),  # the client's close is echoed
])
def test_protocol_violations_close_with_rfc_6455s_status(stream, status):
    stream = frame(1, b"first") + stream + frame(1, b"never read")
    messages, sent, outcome = run(read_messages, stream, max_frame_length=1000)
    assert messages == ["first"] and outcome == "end of stream"
    assert sent == [(8, struct.pack("!H", status))]
    if status != 1007:
        assert run(EVENTLET_READER, stream, max_frame_length=1000) == (messages, sent, outcome)


@given(st.recursive(st.none() | st.booleans() | st.integers(-2 ** 63, 2 ** 63 - 1) | st.text(),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
                    max_leaves=12))
def test_orjson_codec_writes_and_reads_packets_as_the_standard_library_does(data):
    compact = json.dumps(data, separators=(",", ":"), ensure_ascii=False)
    assert json.loads(OrjsonCodec.dumps(data, separators=(",", ":"))) == data
    assert OrjsonCodec.loads(compact) == json.loads(compact)
