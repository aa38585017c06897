"""Closed loop: the whole controller drives the headless simulator in-process (generated world, no data files).

Each test runs well under a minute of wall time: the simulator advances 0.04 s per exchange.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rover.config import Config
from rover.controller import Controller
from rover.state import Mode
from rover.sim.dynamics import SimParams
from rover.sim.simulator import RoverSim
from rover.supporting_functions import map_metrics
from rover.sim.world import generate_world


@pytest.fixture(scope="module")
def world():
    return generate_world(1)


def drive(sim: RoverSim, controller: Controller, telemetry: dict, until: float, stop=None):
    """Exchange commands and telemetry until ``until`` simulated seconds or ``stop(info)``; yields each info."""
    info = {"time": 0.0}
    while info["time"] < until:
        event, payload = controller.handle(telemetry)
        telemetry, _, frozen, _, info = sim.step(event, payload)
        assert not frozen, "a pickup was sent away from a sample: the simulator froze"
        assert telemetry is not None, f"the simulator dropped a command: {sim.last_drop_reason}"
        yield info
        if stop is not None and stop(info):
            return


def test_rover_leaves_the_start_and_maps_ground(world):
    sim = RoverSim(world)
    telemetry, _ = sim.reset(seed=1)
    controller = Controller(Config(), ground_truth=world.ground_truth)
    farthest = 0.0
    # 80 s: this seed first looks into the mouths near the start and picks up two samples there (~30 s).
    for info in drive(sim, controller, telemetry, until=80.0):
        body = info["body"]
        farthest = max(farthest, math.dist((body.x, body.z), world.start))
    metrics = map_metrics(controller.state.worldmap.image(), world.ground_truth)
    assert farthest > 15.0
    assert metrics.mapped_pct > 8.0 and metrics.fidelity_pct > 80.0
    assert np.count_nonzero(controller.state.navigation.visited) > 50


def _world_with_one_sample_ahead(world, seed: int, distance: float):
    """The world with its only spawn point ``distance`` m straight ahead of the rover's start pose.

    Returns (world, seed) for the first seed from ``seed`` on whose random start yaw looks down
    navigable ground, so the sample lies in the rover's way.
    """
    for candidate in range(seed, seed + 50):
        probe = RoverSim(dataclasses.replace(world, spawn_points=np.array([[0.0, 0.0]])), SimParams(sample_count=1))
        probe.reset(seed=candidate)
        yaw = math.radians(probe.body.yaw)
        line = [(world.start[0] + d * math.cos(yaw), world.start[1] + d * math.sin(yaw))
                for d in np.arange(0.0, distance + 2.0, 0.5)]
        if all(world.ground_truth[int(z), int(x)] for x, z in line):
            x, z = line[int(distance / 0.5)]
            return dataclasses.replace(world, spawn_points=np.array([[x, z]])), candidate
    raise AssertionError("no seed faces open ground")


def test_rover_picks_up_a_sample_placed_in_its_way_and_drives_on(world):
    placed, seed = _world_with_one_sample_ahead(world, 1, 6.0)
    sim = RoverSim(placed, SimParams(sample_count=1))
    telemetry, _ = sim.reset(seed=seed)
    controller = Controller(Config(), ground_truth=placed.ground_truth)
    modes = []
    picked_at = None
    for info in drive(sim, controller, telemetry, until=50.0):
        modes.append(controller.state.navigation.mode)
        if picked_at is None and info["samples_collected"] == 1:
            picked_at = info["time"]
        if picked_at is not None and info["time"] > picked_at + 3.0:
            break
    assert picked_at is not None, f"modes seen: {sorted({m.value for m in modes})}"
    assert Mode.APPROACH in modes and Mode.PICKUP in modes
    assert picked_at < 30.0
    body = sim.body
    assert math.dist((body.x, body.z), placed.start) > 3.0  # it went to the sample
    assert controller.state.navigation.mode is not Mode.PICKUP  # and resumed afterwards


def test_rover_with_every_sample_aboard_plans_home_and_stops_within_3_m_of_the_start(world):
    placed, seed = _world_with_one_sample_ahead(world, 1, 6.0)
    sim = RoverSim(placed, SimParams(sample_count=1))
    telemetry, _ = sim.reset(seed=seed)
    config = Config()
    config = dataclasses.replace(config, decision=dataclasses.replace(config.decision, return_by=30.0))
    controller = Controller(config, ground_truth=placed.ground_truth)
    modes = set()

    def settled(info) -> bool:
        return controller.state.navigation.mode is Mode.DONE and info["body"].horizontal_speed < 0.01

    for info in drive(sim, controller, telemetry, until=90.0, stop=settled):
        modes.add(controller.state.navigation.mode)
    assert info["samples_collected"] == 1
    assert Mode.HOME in modes and controller.state.navigation.mode is Mode.DONE
    assert math.dist((sim.body.x, sim.body.z), placed.start) <= 3.0
    assert info["time"] < 90.0
