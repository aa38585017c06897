"""The simulator's wire side against a real `rover drive` process on an ephemeral port."""

from __future__ import annotations

import subprocess
import sys
import time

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
