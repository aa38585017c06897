"""Worlds: the Unity world rebuilt from its files and the procedurally generated canyons."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from rover.sim.dynamics import SimParams, blocked_points, footprint
from rover.sim.world import (UNITY_START, WorldParams, boulder_corridors, cast_shadow, generate_world, load_heights,
                             unity_world)
from rover.supporting_functions import load_spawn_points


@pytest.fixture(scope="module")
def unity(unity_dir, ground_truth_path):
    return unity_world(ground_truth_path, unity_dir / "terrain_height_zx_513.npy",
                       unity_dir / "sample_spawn_points_xz.csv")


def test_unity_world_matches_its_files(unity, ground_truth_path):
    assert unity.start == UNITY_START and len(unity.spawn_points) == 33
    truth = cv2.imread(str(ground_truth_path), cv2.IMREAD_GRAYSCALE) > 0
    assert np.array_equal(unity.ground_truth > 0, truth)
    assert unity.height_at(99.67, 85.589) == pytest.approx(0.0, abs=1e-3)
    assert unity.heights.max() > 30  # the canyon walls reach 38.7 m


def test_every_recorded_position_is_drivable_and_every_mapped_cell_is_free(unity, dataset_dir):
    with open(dataset_dir / "robot_log.csv", newline="") as handle:
        rows = list(csv.reader(handle, delimiter=";"))[1:]
    xz = np.array([[float(r[5]), float(r[6])] for r in rows])
    assert not unity.is_blocked(xz[:, 0], xz[:, 1]).any()
    rows_, cols = np.nonzero(unity.ground_truth)
    blocked = unity.is_blocked(cols + 0.5, rows_ + 0.5)
    assert blocked.mean() < 0.01


def test_isolated_unmapped_floor_becomes_boulders(unity):
    assert unity.is_blocked(94.2, 83.8) and unity.is_blocked(97.8, 79.8)  # two of the scene's obstacle rocks
    assert unity.height_at(94.2, 83.8) > SimParams().body_front  # tall enough to be seen and to stop the rover


def test_the_scenes_wall_rocks_are_boulders_and_rocks_are_as_tall_as_they_are_wide(unity):
    for x, z in ((110.0, 87.29), (107.15, 80.02), (114.88, 92.9)):  # Rocks 02/03 at scale 3.8-6, against walls
        assert unity.boulders[unity.cell(x, z)] or unity.boulders[unity.cell(x - 1.5, z)]
    count, labels = cv2.connectedComponents(unity.boulders.astype(np.uint8), connectivity=8)
    walls = cv2.dilate((unity.blocked & ~unity.boulders).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    params = WorldParams()
    free_standing = [i for i in range(1, count) if not (walls & (labels == i)).any()]
    assert len(free_standing) >= 4  # map_bw's four isolated holes near the start, at least
    for i in free_standing:
        diameter = 2 * np.sqrt((labels == i).sum() * unity.resolution ** 2 / np.pi)
        peak = float(unity.heights[labels == i].max())
        assert params.boulder_height_range[0] <= peak <= params.boulder_height_range[1]
        assert 0.5 * 0.5 * diameter <= peak <= 0.5 * 1.75 * diameter  # the law, the lumps' +-3 sigma included
    assert unity.height_at(97.8, 79.8) < 0.8  # the low rock cluster by the start (scene: top ~0.45-0.6 m)


@pytest.mark.parametrize("name", ["unity", "generated"])
def test_boulders_block_no_corridor_and_leave_no_squeeze(name, request):
    report = boulder_corridors(request.getfixturevalue(name))
    assert report["boulders"] >= 4
    assert report["blocked_corridors"] == 0 and report["cut_off_m2"] == 0.0 and report["narrow_gaps"] == 0


def test_spawn_points_and_start_are_free(unity):
    assert not unity.is_blocked(unity.spawn_points[:, 0], unity.spawn_points[:, 1]).any()
    assert blocked_points(unity, *unity.start, 56.8, footprint(SimParams())) == 0


def test_bad_world_files_are_named(tmp_path):
    bad_csv = tmp_path / "spawns.csv"
    bad_csv.write_text("index,x,z\n1,abc,3\n")
    with pytest.raises(ValueError, match="spawns.csv: line 2"):
        load_spawn_points(bad_csv)
    bad_npy = tmp_path / "h.npy"
    np.save(bad_npy, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="square"):
        load_heights(bad_npy, 0.1)


@pytest.fixture(scope="module")
def generated():
    return generate_world(7)


def test_generated_world_is_a_function_of_its_seed(generated):
    again = generate_world(7)
    assert np.array_equal(generated.heights, again.heights) and np.array_equal(generated.albedo, again.albedo)
    assert not np.array_equal(generate_world(8).ground_truth, generated.ground_truth)


def test_generated_world_is_one_canyon_network_with_narrow_branches_and_boulders(generated):
    truth = generated.ground_truth > 0
    assert 1500 < truth.sum() < 8000
    count, labels = cv2.connectedComponents(truth.astype(np.uint8))
    start_label = labels[int(generated.start[1]), int(generated.start[0])]
    assert start_label > 0 and (labels == start_label).sum() > 0.9 * truth.sum()  # one connected network
    width = 2 * cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_L2, 5)
    assert width.max() <= 2 * 11 + 2  # junctions up to 11 m radius, canyons up to 15 m wide
    _, _, stats, _ = cv2.connectedComponentsWithStats(generated.blocked.astype(np.uint8), connectivity=8)
    islands = stats[1:, cv2.CC_STAT_AREA] * generated.resolution ** 2  # [m^2] blocked patches
    assert ((islands > 0.5) & (islands < 10)).sum() >= 5  # free-standing boulders
    skeleton_ends = cv2.filter2D(truth.astype(np.uint8), -1, np.ones((9, 9), np.float32)) < 30
    assert (skeleton_ends & truth).any()  # narrow canyons and their tips


def test_generated_world_walls_slope_and_spawns_are_near_walls(generated):
    assert len(generated.spawn_points) >= 30
    assert not generated.is_blocked(generated.spawn_points[:, 0], generated.spawn_points[:, 1]).any()
    free = (~generated.blocked).astype(np.uint8)
    clearance = cv2.distanceTransform(free, cv2.DIST_L2, 5) * generated.resolution
    rows, cols = generated.cell(generated.spawn_points[:, 0], generated.spawn_points[:, 1])
    assert np.median(clearance[rows, cols]) < 1.5
    heights = generated.heights
    wall = heights > 1.0
    assert 0.0 < np.percentile(np.hypot(*np.gradient(heights, generated.resolution))[wall], 50) < 10.0
    assert blocked_points(generated, *generated.start, 0.0, footprint(SimParams())) == 0


def pickup_pose_exists(world, x, z) -> bool:
    """Is there a free rover pose whose near_sample capsule reaches a sample at (x, z)?"""
    params = SimParams()
    outline = footprint(params)
    for yaw in range(0, 360, 10):
        heading = np.radians(yaw)
        for ahead in np.linspace(params.near_sample_ahead - 0.5, params.near_sample_ahead, 6):
            ox, oz = x - ahead * np.cos(heading), z - ahead * np.sin(heading)
            if blocked_points(world, ox, oz, yaw, outline) == 0:
                return True
    return False


@pytest.mark.parametrize("name", ["unity", "generated"])
def test_every_spawn_point_can_be_picked_up(name, request):
    world = request.getfixturevalue(name)
    assert all(pickup_pose_exists(world, x, z) for x, z in world.spawn_points)


def test_single_point_queries_equal_the_array_queries(unity):
    """The physics' plain-float height and blocked lookups give exactly what the vectorised ones do."""
    rng = np.random.default_rng(3)
    points = np.vstack([rng.uniform(-2, 202, (4000, 2)),  # some outside the world
                        rng.uniform(90, 110, (4000, 2)),  # floor, walls and obstacle rocks near the start
                        [[0, 0], [199.99, 199.99], [200, 100], [-0.01, 50]]])
    heights = unity.height_at(points[:, 0], points[:, 1])
    blocked = unity.is_blocked(points[:, 0], points[:, 1])
    assert 0 < blocked.mean() < 1 and np.ptp(heights) > 1
    assert [unity.height_at_point(x, z) for x, z in points.tolist()] == heights.tolist()
    assert [unity.blocked_at(x, z) for x, z in points.tolist()] == blocked.tolist()


@pytest.mark.parametrize("azimuth", [0.0, 37.0, 150.0, -60.0])
def test_a_wall_casts_its_shadow_away_from_the_sun_as_long_as_its_height_over_the_suns_slope(azimuth):
    """A 2 m block on flat floor under a 45 deg sun: shade on the far side only, 2 m long (cells of 0.1 m)."""
    resolution, n = 0.1, 200
    heights = np.zeros((n, n), np.float32)
    heights[95:105, 95:105] = 2.0  # a 1 m x 1 m block centred at (10, 10) m
    a, e = np.radians(azimuth), np.radians(45.0)
    sun = (np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e))
    shade = cast_shadow(heights, resolution, sun, bias=0.05)
    centres = (np.arange(n) + 0.5) * resolution
    x, z = np.meshgrid(centres, centres)
    along = (x - 10.0) * np.cos(a) + (z - 10.0) * np.sin(a)  # [m] towards the sun from the block's centre
    across = -(x - 10.0) * np.sin(a) + (z - 10.0) * np.cos(a)
    floor = heights == 0
    behind = floor & (np.abs(across) < 0.3) & (along < -0.8)
    assert shade[behind & (along > -2.3)].mean() > 0.95  # shaded from the block's far face out to ~2.5 m
    assert not shade[behind & (along < -3.3)].any()  # and no further
    assert not shade[floor & (along > 0.8)].any()  # nothing on the sunny side
    assert not cast_shadow(heights, resolution, (0.0, 0.0, 1.0)).any()  # a sun overhead shades nothing


def test_the_unity_sun_shades_the_floor_north_west_of_tall_walls(unity):
    """The baked light: floor in the asset sun's cast shadow is darker than sunlit floor by Unity's shadow
    (strength 0.38 of the sun, trilight ambient): blue about 0.85 of sunlit, as the real frames read."""
    params = WorldParams()
    shade = cast_shadow(unity.heights, unity.resolution, params.sun_direction, params.shadow_bias)
    clear = cv2.distanceTransform((~unity.blocked).astype(np.uint8), cv2.DIST_L2, 5) * unity.resolution
    core = cv2.erode(shade.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    sunny = cv2.dilate(shade.astype(np.uint8), np.ones((7, 7), np.uint8)) == 0
    open_floor = clear > 2.5
    assert 0.05 < core[open_floor].mean() < 0.3
    shaded_blue = np.median(unity.albedo[open_floor & core][:, 2])
    sunlit_blue = np.median(unity.albedo[open_floor & sunny][:, 2])
    assert 0.82 < shaded_blue / sunlit_blue < 0.88
