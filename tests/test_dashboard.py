"""The live dashboard: its snapshot of the controller, its page and assets, and its event stream.

The browser itself is in tests/test_dashboard_browser.py.
"""

from __future__ import annotations

import base64
import json
import re
import socket
import threading
import urllib.error
import urllib.request
from importlib import resources

import cv2
import numpy as np
import orjson
import pytest

from rover.config import Config
from rover.controller import Controller
from rover.dashboard import ASSETS, PAGE, camera_overlay, snapshot
from rover.perception import Pose
from rover.recording import frame_telemetry
from rover.sim.legacy_client import LegacyClient
from test_server import SAMPLES, DriveProcess, assert_command, telemetry

SVG_NAMESPACE = "http://www.w3.org/2000/svg"  # an identifier in the script, never fetched


def decode(uri: str) -> np.ndarray:
    head, body = uri.split(",", 1)
    assert head in ("data:image/png;base64", "data:image/jpeg;base64")
    image = cv2.imdecode(np.frombuffer(base64.b64decode(body), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image[..., ::-1]


@pytest.fixture(scope="module")
def driven(dataset_dir, ground_truth_path):
    """A controller with a ground truth after 60 frames of the Udacity dataset."""
    from rover.recording import read_recording

    truth = cv2.imread(str(ground_truth_path), cv2.IMREAD_GRAYSCALE) > 0
    controller = Controller(Config(), ground_truth=truth)
    recording = read_recording(dataset_dir)
    for frame in recording.frames[:60]:
        controller.handle(frame_telemetry(frame, frame.image_path.read_bytes(), SAMPLES))
    return controller, recording.frames[:60]


def test_snapshot_holds_the_controllers_state_and_images(driven):
    controller, frames = driven
    state = snapshot(controller)
    assert orjson.loads(orjson.dumps(state)) == state  # plain JSON
    assert state["frames"] == 60 and state["mode"] == controller.state.navigation.mode.value
    last = frames[-1]
    assert (state["x"], state["y"]) == (pytest.approx(last.x, abs=1e-3), pytest.approx(last.y, abs=1e-3))
    assert state["home"] == [pytest.approx(frames[0].x, abs=1e-3), pytest.approx(frames[0].y, abs=1e-3)]
    command = controller.last_command
    assert (state["throttle"], state["brake"], state["steer"]) == (command.throttle, command.brake, command.steer)
    assert 0 < state["mapped_pct"] <= 100 and 50 < state["fidelity_pct"] <= 100
    assert state["samples"] == [[10.5, 20.2, False], [150.0, 80.8, False]]  # none collected (rounded to 0.1 m)
    assert state["samples_total"] == 2
    assert decode(state["camera"]).shape == (160, 320, 3)
    vision = decode(state["vision"])
    assert vision.shape == (160, 320, 3) and (vision[..., 2] > 128).any()  # navigable ground in view
    picture = decode(state["map"])  # north-up: row 0 is the map's top (y = 199)
    assert picture.shape == (200, 200, 3)
    nav_rows, nav_cols = np.nonzero(picture[..., 2] > 100)
    assert abs(np.median(nav_cols) - last.x) < 40 and abs(np.median(199 - nav_rows) - last.y) < 40
    # The trail: cells the rover drove over are lifted to at least grey.
    row, col = 199 - int(frames[30].y), int(frames[30].x)
    assert (picture[row, col] >= 100).all()


def test_camera_overlay_tints_the_ground_by_class_and_leaves_the_sky(driven):
    controller, frames = driven
    telemetry_ = controller.last_telemetry
    pose = Pose(telemetry_.x, telemetry_.y, telemetry_.yaw, telemetry_.pitch, telemetry_.roll)
    image = telemetry_.image
    overlay = camera_overlay(controller, image, pose)
    _, _, first_row = controller.perceiver.homographies(pose)
    assert first_row > 0 and np.array_equal(overlay[:first_row], image[:first_row])
    ground = image[first_row:]
    terrain = controller.perceiver.terrain_mask(image, first_row) > 0
    assert terrain.any() and (~terrain).any()
    def blue_over_red(rgb):
        return rgb[..., 2].astype(int) - rgb[..., 0].astype(int)

    shift = blue_over_red(overlay[first_row:]) - blue_over_red(ground)
    assert shift[terrain].mean() > 50 and shift[~terrain].mean() < -50  # navigable bluer, obstacle redder


@pytest.fixture(scope="module")
def server(ground_truth_path):
    drive = DriveProcess("--ground-truth", str(ground_truth_path))
    drive.wait_listening()
    yield drive
    assert drive.stop() == 0, "\n".join(drive.lines)


def test_the_page_and_its_assets_come_from_the_package_and_fetch_nothing_from_elsewhere(server):
    page = server.get("/").decode()
    assert server.lines and any(f"dashboard: http://127.0.0.1:{server.port}/" in line for line in server.lines)
    shipped = resources.files("rover").joinpath("static", "dashboard")
    assert page.encode() == shipped.joinpath(PAGE).read_bytes()
    references = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", page)
    assert set(references) == {"/dashboard/dashboard.css", "/dashboard/dashboard.js", "data:,"}
    for name, mimetype in ASSETS.items():
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/dashboard/{name}", timeout=5) as response:
            assert response.headers["Content-Type"].startswith(mimetype)
            body = response.read()
        assert body == shipped.joinpath(name).read_bytes()
        assert set(re.findall(rb"[a-z]+://[^\s\"'`]*", body)) <= {SVG_NAMESPACE.encode()}, name
    for path in ("/dashboard/index.html", "/dashboard/..%2Fdashboard.py", "/dashboard/nothing.js"):
        with pytest.raises(urllib.error.HTTPError) as refused:
            server.get(path)
        assert refused.value.code == 404


def read_events(sock: socket.socket, count: int) -> list[dict]:
    """The next ``count`` data events of a server-sent event stream (after its response head)."""
    events, buffer = [], b""
    while len(events) < count:
        chunk = sock.recv(65536)
        assert chunk, "the event stream closed"
        buffer += chunk
        while b"\n\n" in buffer:
            block, buffer = buffer.split(b"\n\n", 1)
            data = [line[6:] for line in block.split(b"\n") if line.startswith(b"data: ")]
            if data:
                events.append(json.loads(b"".join(data)))
    return events


def open_stream(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.sendall(f"GET /dashboard/events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAccept: text/event-stream\r\n\r\n"
                 .encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 200") and b"text/event-stream" in head, head
    return sock


def test_the_event_stream_sends_the_latest_state_not_a_queue_of_frames(server, dataset_dir):
    from rover.recording import read_recording

    frames = [(f, f.image_path.read_bytes()) for f in read_recording(dataset_dir).frames[:120]]
    watcher, stalled = open_stream(server.port), open_stream(server.port)  # the second is never read
    stop = threading.Event()
    answered = []

    def simulator():
        with LegacyClient("127.0.0.1", server.port, timeout=10) as client:
            while not stop.is_set():
                for frame, jpeg in frames:
                    client.send_event("telemetry", telemetry(frame, jpeg))
                    event, data = client.receive_event()
                    assert_command(event, data)
                    answered.append(1)

    driver = threading.Thread(target=simulator, daemon=True)
    driver.start()
    try:
        events = read_events(watcher, 12)
    finally:
        stop.set()
        driver.join(30)
    seen = [event["frames"] for event in events]
    assert all(b > a for a, b in zip(seen, seen[1:])), seen  # each event newer than the last, none repeated
    assert seen[-1] - seen[1] > len(seen) - 2, seen  # frames in between were skipped, not queued
    assert len(answered) > seen[-1] - seen[0]
    assert server.status()["frames"] >= seen[-1]  # the server answers its other routes meanwhile
    watcher.close()
    stalled.close()
