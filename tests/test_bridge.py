"""A real floor neck as the camera maps it: generated world 5's ~1.6 m gap between a boulder and a wall.

The rover's own camera frames, rendered by the simulator on the approach down the canyon, are
mapped by the controller's perception; the 1 m map reads the neck (its floor dark by the wall
feet on both sides) as wall, so no plain path leads on, but a bridge does, through the neck.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rover import planning
from rover.config import load_config
from rover.decision import own_map
from rover.perception import Perceiver, Pose, WorldMap
from rover.sim.simulator import RoverSim
from rover.sim.world import generate_world

NECK = (117.6, 61.5)  # [m] the middle of the gap, measured on the world's 0.1 m collision grid
START = (113, 68)  # the rover's cell up the canyon
TRACK = [(112.0 + 0.25 * i, 72.0 - 0.75 * i, -70.0) for i in range(11)]  # driving down it to (114.5, 64.5)
LOOKS = [(114.5, 64.5, yaw) for yaw in range(-40, -121, -10)] + [(115.5, 64.0, yaw) for yaw in (-60, -70, -80)]


@pytest.fixture(scope="module")
def mapped():
    """(world, decision config, passable, barred-free cost) after the approach's frames."""
    world = generate_world(5)
    sim = RoverSim(world)
    sim.reset(seed=1)
    config = load_config(None)
    perceiver = Perceiver(config.perception, config.mapping)
    worldmap = WorldMap(config.mapping.world_size, config.mapping)
    visited = np.zeros((worldmap.size, worldmap.size), bool)
    for x, y, yaw in TRACK + LOOKS:
        floor = float(world.heights[int(y / world.resolution), int(x / world.resolution)])
        sim.body = dataclasses.replace(sim.body, x=x, z=y, yaw=yaw % 360.0, terrain_pitch=0.0, accel_pitch=0.0,
                                       roll=0.0, elevation=floor)
        worldmap.add(perceiver.perceive(sim.render(), Pose(x, y, yaw % 360.0)))
        visited[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2] = True
    decision = config.decision
    navigable, _ = own_map(worldmap, decision.passable_share, decision.min_evidence)
    passable = navigable | visited
    cost = planning.traversal_cost(planning.clearance_map(passable), decision.wall_margin, decision.wall_weight)
    return world, decision, passable, cost


def test_the_map_reads_the_neck_as_wall_and_a_bridge_leads_through_it_to_the_canyon_beyond(mapped):
    world, decision, passable, cost = mapped
    beyond = np.zeros_like(passable)
    beyond[50:60, 116:123] = True  # the canyon past the neck, toward the sample at (121.9, 54.6)
    beyond &= passable
    assert beyond.sum() >= 3  # glimpsed through the neck
    assert planning.shortest_path(cost, START, beyond) is None

    bridge = planning.bridge_cells(passable, np.zeros_like(passable), decision.bridge_reach)
    bridged = cost.copy()
    bridged[bridge] = decision.bridge_cost
    cells = planning.shortest_path(bridged, START, beyond)
    assert cells is not None
    crossed = [(x, y) for x, y in cells if bridge[y, x]]
    assert 1 <= len(crossed) <= 3
    r = world.resolution
    for x, y in crossed:  # each crossed cell is the neck: floor in it, next to the gap's middle
        assert math.dist((x + 0.5, y + 0.5), NECK) <= 1.6
        assert not world.blocked[int(y / r):int((y + 1) / r), int(x / r):int((x + 1) / r)].all()

    barred = np.zeros_like(passable)
    for x, y in crossed:
        barred[y, x] = True  # the rover stopped dead there: no bridge through those cells any more
    again = cost.copy()
    again[planning.bridge_cells(passable, barred, decision.bridge_reach)] = decision.bridge_cost
    retry = planning.shortest_path(again, START, beyond)
    assert retry is None or not set(retry) & set(crossed)
