"""The simulator's wire side against a real `rover drive` process on an ephemeral port."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from rover.sim.mission import DriveProcess
from rover.sim.sim_client import SimClient
from rover.sim.simulator import RoverSim
from rover.sim.world import flat_world


@pytest.fixture(scope="module")
def world():
    return flat_world()


@pytest.fixture
def drive(tmp_path):
    process = DriveProcess(None, tmp_path / "drive.log")
    process.wait_ready()
    yield process
    process.close()


def test_two_telemetry_per_connect_and_one_per_command_against_rover_drive(world, drive):
    sim = RoverSim(world)
    sim.reset(seed=1)
    seen = []

    def until(telemetry, info):
        seen.append(telemetry is not None)
        return info["frames"] >= 60

    stats = SimClient(sim, port=drive.port).run(until, wall_limit=30.0, connect_limit=10.0)
    assert stats.connections == 1
    assert stats.telemetry_sent == stats.events_received + 2
    assert all(seen) and sim.dropped_commands == 0
    assert drive.status()["frames"] >= 50


def test_reconnects_and_sends_two_more_telemetry_after_a_dropped_line(world, drive):
    sim = RoverSim(world)
    sim.reset(seed=1)
    client = SimClient(sim, port=drive.port)
    state = {"dropped": False}

    def drop_once(telemetry, info):
        if info["frames"] == 20 and not state["dropped"]:
            state["dropped"] = True
            raise ConnectionError("line dropped by the test")
        return info["frames"] >= 60

    stats = client.run(drop_once, wall_limit=30.0, connect_limit=10.0)
    assert stats.connections == 2
    assert stats.telemetry_sent == stats.events_received + 4


def test_rover_sim_cli_refuses_a_bad_port():
    result = subprocess.run([sys.executable, "-m", "rover.cli", "sim", "--port", "70000"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "--port" in result.stderr


def test_realtime_paces_simulated_time_to_the_wall_clock(world, drive):
    sim = RoverSim(world, frame_dt=0.04)
    sim.reset(seed=1)
    started = time.monotonic()
    SimClient(sim, port=drive.port, realtime=True).run(lambda t, info: info["time"] >= 1.0, wall_limit=20.0,
                                                       connect_limit=10.0)
    assert time.monotonic() - started >= 0.95


def test_pings_again_after_each_pong_like_the_simulator(world, drive):
    sim = RoverSim(world)
    sim.reset(seed=1)
    client = SimClient(sim, port=drive.port, ping_interval=0.2)
    started = time.monotonic()
    stats = client.run(lambda t, info: time.monotonic() - started > 1.5, wall_limit=20.0, connect_limit=10.0)
    assert stats.pings_sent >= 3


SLOW_CONTROLLER = '''
import os, sys, time
os.environ.setdefault("EVENTLET_NO_GREENDNS", "yes")
import warnings
warnings.filterwarnings("ignore")
import eventlet, eventlet.wsgi, socketio
from rover.sio_compat import LegacyServer
sio = LegacyServer(async_mode="eventlet", async_handlers=False)
count = [0]

@sio.on("telemetry")
def telemetry(sid, data):
    count[0] += 1
    if count[0] == 15:
        time.sleep(1.0)  # one stall (a loaded machine), blocking the whole controller
    elif 30 <= count[0] < 45:
        time.sleep(0.1)  # a spell of replies slower than the frame interval
    sio.emit("data", {"steering_angle": "0.0000", "throttle": "0.0000", "brake": "1.0000"}, to=sid)

listener = eventlet.listen(("127.0.0.1", 0))
print(listener.getsockname()[1], flush=True)
eventlet.wsgi.server(listener, socketio.WSGIApp(sio), log_output=False)
'''


def test_realtime_keeps_the_wall_clock_and_never_catches_up_after_a_slow_controller(world, tmp_path):
    """Unity's world runs on wall time: a late reply gets a later frame whose simulated time has
    advanced by the wall time that passed, and no frames come faster afterwards to make up for it."""
    script = tmp_path / "slow_controller.py"
    script.write_text(SLOW_CONTROLLER)
    process = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        port = int(process.stdout.readline())
        sim = RoverSim(world, frame_dt=0.04)
        sim.reset(seed=1)
        frames = []

        def record(telemetry, info):
            frames.append((time.monotonic(), info["time"]))
            return info["time"] >= 3.5

        SimClient(sim, port=port, realtime=True).run(record, wall_limit=30.0, connect_limit=10.0)
    finally:
        process.kill()
        process.wait()
    wall, simulated = np.array(frames).T
    wall_steps, sim_steps = np.diff(wall), np.diff(simulated)
    ten_frames = wall[10:] - wall[:-10]  # single intervals jitter with the machine's load; ten do not
    assert ten_frames.min() >= 10 * 0.04 - 0.03  # never a catch-up burst of frames
    offset = (wall - wall[0]) - (simulated - simulated[0])
    assert np.ptp(offset) < 0.1  # simulated time keeps the wall clock's pace throughout
    stall = int(np.argmax(wall_steps))
    assert wall_steps[stall] > 0.9 and sim_steps[stall] == pytest.approx(wall_steps[stall], abs=0.03)
    assert (sim_steps > 0.09).sum() >= 5  # the slow spell (two chains in flight): fewer, longer frames
