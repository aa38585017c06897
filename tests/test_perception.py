"""Perception on real calibration frames and on the camera model's own geometry."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover.config import DecisionConfig, MappingConfig, PerceptionConfig
from rover.decision import LANE_RANGE, LANE_STEP, lane_slice_count, lane_slices, ring_bin_count, ring_bins
from rover.perception import (
    MAP_FULL_VOTES, NAVIGABLE, OBSTACLE, FloorShares, Perceiver, Perception, Pose, WorldMap, calibrated_warp, color_thresh,
    destination_points,
    ground_to_image, image_to_ground, rover_to_world, to_polar, top_down_to_ground, world_to_rover,
)
from rover.recording import read_recording
from rover.supporting_functions import navigable_cells

MAPPING = MappingConfig()
CONFIG = PerceptionConfig()


def load_rgb(path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def apply(homography: np.ndarray, points) -> np.ndarray:
    return cv2.perspectiveTransform(np.float64(points).reshape(-1, 1, 2), homography).reshape(-1, 2)


@pytest.mark.parametrize("name", ["example_rock1.jpg", "example_rock2.jpg"])
def test_rock_threshold_finds_the_rock(calibration_dir, name):
    image = load_rgb(calibration_dir / name)
    mask = color_thresh(image, CONFIG.rock_low, CONFIG.rock_high)
    assert mask.sum() > 100  # the sample is a blob of a few hundred pixels
    ys, xs = mask.nonzero()
    assert xs.max() - xs.min() < 40 and ys.max() - ys.min() < 40  # one compact blob, not scattered noise
    perception = Perceiver(CONFIG).perceive(image, Pose(100.0, 100.0, 0.0))
    assert perception.rock_dist is not None and 0.9 < perception.rock_dist < 1.6  # about 1.2 m ahead
    assert abs(perception.rock_angle) < math.radians(5)  # straight ahead in both images
    assert len(perception.rocks_world) == 1


def _rock_scene(floor_under: bool) -> np.ndarray:
    """Floor below row 110, a wall above it; an 8 px wide rock at rows 86-92, 10 px left of the centre,
    with floor (or wall) in the rows right under it."""
    image = np.full((160, 320, 3), (90, 75, 65), np.uint8)
    image[110:] = (230, 215, 190)
    if floor_under:
        image[92:110, 140:156] = (230, 215, 190)
    image[86:92, 144:152] = (200, 180, 20)
    return image


def test_a_rock_with_floor_under_it_is_ranged_by_its_base():
    perception = Perceiver(CONFIG).perceive(_rock_scene(floor_under=True), Pose(100.0, 100.0, 0.0))
    to_ground = image_to_ground(CONFIG)
    forward, left = apply(to_ground, [(147.5, 91.5)])[0]
    assert perception.rock_dist == pytest.approx(math.hypot(forward, left), rel=1e-6)
    assert perception.rocks_world == [pytest.approx((100.0 + forward, 100.0 + left))]


def test_a_rock_without_floor_under_it_is_ranged_by_its_width():
    """A sample on a wall's slope, or behind something nearer: its base would project past it."""
    perception = Perceiver(CONFIG).perceive(_rock_scene(floor_under=False), Pose(100.0, 100.0, 0.0))
    bearing = math.atan2(159.5 - 147.5, CONFIG.focal_px)
    distance = CONFIG.focal_px * CONFIG.rock_size / 8
    ahead, left = CONFIG.camera_forward + distance * math.cos(bearing), distance * math.sin(bearing)
    assert perception.rock_dist == pytest.approx(math.hypot(ahead, left), rel=1e-6)
    assert perception.rocks_world == [pytest.approx((100.0 + ahead, 100.0 + left))]


def test_a_rock_too_narrow_to_range_is_dropped():
    image = np.zeros((160, 320, 3), np.uint8)
    image[100:103, 200:202] = (200, 180, 20)  # 2 px wide with no floor under it: a pixel is metres
    perception = Perceiver(CONFIG).perceive(image, Pose(100.0, 100.0, 0.0))
    assert perception.rock_dist is None and perception.rocks_world == []


def test_a_rock_whose_base_lies_beyond_range_is_a_target_but_not_mapped():
    image = np.zeros((160, 320, 3), np.uint8)
    image[76:82, 157:163] = (200, 180, 20)  # its base near the horizon, beyond rock_range on the ground
    perception = Perceiver(CONFIG).perceive(image, Pose(100.0, 100.0, 0.0))
    assert perception.rocks_world == []
    by_width = CONFIG.camera_forward + CONFIG.focal_px * CONFIG.rock_size / 6
    assert perception.rock_dist == pytest.approx(by_width, abs=0.05)
    assert abs(perception.rock_angle) < 1.0


@pytest.mark.parametrize("name", ["example_grid1.jpg", "example_grid2.jpg"])
def test_no_rock_in_the_grid_images(calibration_dir, name):
    image = load_rgb(calibration_dir / name)
    assert color_thresh(image, CONFIG.rock_low, CONFIG.rock_high).sum() == 0
    perception = Perceiver(CONFIG).perceive(image, Pose(100.0, 100.0, 0.0))
    assert perception.rock_dist is None and perception.rocks_world == []


@pytest.mark.parametrize("terrain_low, shade_low", [((160, 160, 160), (140, 140, 140)),
                                                   ((165, 160, 150), (150, 140, 120)),
                                                   ((160, 160, 160), (160, 160, 160)), ((1, 1, 1), (0, 0, 0))])
def test_shaded_floor_is_dim_floor_next_to_bright_floor(dataset_dir, terrain_low, shade_low):
    """terrain_mask on a real frame, rows from 70 down: bright floor (>= terrain_low in every channel), and
    pixels >= shade_low with bright floor within shade_reach px (a square), the rows above 70 included."""
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[120])
    config = dataclasses.replace(CONFIG, terrain_low=terrain_low, shade_low=shade_low, shade_reach=3)
    bright, shaded = ((image >= np.array(low)).all(axis=2) for low in (terrain_low, shade_low))
    padded = np.pad(bright, 3)
    near = np.zeros_like(bright)
    for dy in range(7):
        for dx in range(7):
            near |= padded[dy:dy + 160, dx:dx + 320]
    expected = (shaded & near)[70:]
    mask = Perceiver(config).terrain_mask(image, 70)
    assert mask.shape == (90, 320) and np.array_equal(mask > 0, expected)
    assert np.count_nonzero(expected) > np.count_nonzero(bright[70:]) or terrain_low == shade_low


def test_terrain_threshold_separates_floor_from_walls(calibration_dir):
    image = load_rgb(calibration_dir / "example_grid1.jpg")
    terrain = color_thresh(image, CONFIG.terrain_low, CONFIG.terrain_high)
    assert terrain[130:160].mean() > 0.9  # the floor in front of the rover
    assert terrain[:60].mean() < 0.05  # walls and sky


def test_calibrated_grid_square_warps_to_ten_pixel_square():
    corners = apply(calibrated_warp(CONFIG), CONFIG.source_points)
    sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    np.testing.assert_allclose(sides, 10.0, atol=1e-6)
    np.testing.assert_allclose(corners, destination_points(CONFIG), atol=1e-6)


def test_real_grid_warps_to_ten_pixel_cells(calibration_dir):
    """Warped example_grid1: the longitudinal lines are 10 px (1 m) apart and the far transverse line
    lies 10 px beyond the near one (row 154, where the view begins)."""
    image = load_rgb(calibration_dir / "example_grid1.jpg")
    warped = cv2.warpPerspective(image, calibrated_warp(CONFIG), (320, 160)).astype(float).mean(axis=2)
    across = warped[140:150, 145:175].mean(axis=0)
    dark_columns = np.sort(np.argsort(across)[:2]) + 145
    assert abs(np.diff(dark_columns)[0] - 10) <= 1
    along = warped[130:152, 157:163].mean(axis=1)
    assert abs(int(np.argmin(along)) + 130 - 144) <= 1


def test_pose_aware_homography_reduces_to_calibration_at_zero_tilt():
    calibrated = dataclasses.replace(CONFIG, geometry="calibrated")
    perceiver = Perceiver(calibrated)
    to_ground, _, _ = perceiver.homographies(Pose(0.0, 0.0, 0.0, 0.0, 0.0))
    expected = top_down_to_ground(calibrated) @ calibrated_warp(calibrated)
    np.testing.assert_allclose(to_ground, expected / expected[2, 2], atol=1e-12)
    tilted, _, _ = perceiver.homographies(Pose(0.0, 0.0, 0.0, 2.0, 358.0))
    assert np.abs(tilted - to_ground).max() > 1e-3  # and does correct tilted frames


def test_camera_model_agrees_with_calibration_at_zero_tilt():
    """The shipped model-based warp maps the calibration square to within 0.35 m everywhere on it."""
    model_ground = apply(image_to_ground(CONFIG), CONFIG.source_points)
    calibrated_ground = apply(top_down_to_ground(CONFIG) @ calibrated_warp(CONFIG), CONFIG.source_points)
    assert np.abs(model_ground - calibrated_ground).max() < 0.1  # [m]: 1 px of the 10 px/m top-down view


def test_ground_to_image_matches_the_pinhole_facts():
    """sim-facts §1: ground d m ahead of the camera, l m right -> v = 79.5 + f·h/d, u = 159.5 + f·l/d."""
    h = CONFIG.camera_mount_height - CONFIG.origin_below_ground
    d, l = 2.0, 0.5
    u, v = apply(ground_to_image(CONFIG), [(CONFIG.camera_forward + d, -l)])[0]
    assert u == pytest.approx(159.5 + CONFIG.focal_px * l / d)
    assert v == pytest.approx(79.5 + CONFIG.focal_px * h / d)


def test_attitude_sign_conventions():
    """Nose down (small positive pitch) moves ground points up the image; right side up (small positive
    roll) turns the view clockwise, so left ground points move up the image relative to right ones."""
    far = [(10.0, 0.0)]
    level_v = apply(ground_to_image(CONFIG), far)[0, 1]
    assert apply(ground_to_image(CONFIG, pitch_deg=2.0), far)[0, 1] < level_v
    assert apply(ground_to_image(CONFIG, pitch_deg=358.0), far)[0, 1] > level_v
    left, right = apply(ground_to_image(CONFIG, roll_deg=2.0), [(5.0, 2.0), (5.0, -2.0)])
    level_left, level_right = apply(ground_to_image(CONFIG), [(5.0, 2.0), (5.0, -2.0)])
    assert left[1] - right[1] < level_left[1] - level_right[1] - 0.5


angles = st.floats(-4.0, 4.0)


@settings(max_examples=60, deadline=None)
@given(pitch=angles, roll=angles, forward=st.floats(1.0, 15.0), left=st.floats(-6.0, 6.0))
def test_image_ground_round_trip(pitch, roll, forward, left):
    pitch_u, roll_u = pitch % 360.0, roll % 360.0  # telemetry's 0..360
    pixel = apply(ground_to_image(CONFIG, pitch_u, roll_u), [(forward, left)])
    back = apply(image_to_ground(CONFIG, pitch_u, roll_u), pixel)[0]
    np.testing.assert_allclose(back, (forward, left), rtol=1e-7, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(0, 200), y=st.floats(0, 200), yaw=st.floats(0, 360),
       forward=st.floats(-20, 20), left=st.floats(-20, 20))
def test_rover_world_round_trip(x, y, yaw, forward, left):
    pose = Pose(x, y, yaw)
    wx, wy = rover_to_world(np.float64(forward), np.float64(left), pose)
    back = world_to_rover(wx, wy, pose)
    np.testing.assert_allclose(back, (forward, left), atol=1e-9)
    dist, angle = to_polar(np.float64(forward), np.float64(left))
    assert dist == pytest.approx(math.hypot(wx - x, wy - y), abs=1e-9)
    if dist > 1e-6:  # the angle is measured CCW from the heading: world bearing = yaw + angle
        bearing = math.degrees(math.atan2(wy - y, wx - x))
        assert (bearing - yaw - math.degrees(angle) + 180) % 360 - 180 == pytest.approx(0, abs=1e-6)


def test_yaw_90_points_along_world_y():
    wx, wy = rover_to_world(np.float64(3.0), np.float64(1.0), Pose(50.0, 60.0, 90.0))
    assert (wx, wy) == (pytest.approx(49.0), pytest.approx(63.0))


def test_perceive_outputs_on_a_real_frame(dataset_dir):
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    perception = Perceiver(CONFIG).perceive(image, Pose(99.67, 85.59, 56.83, 0.0002, 0.0))
    assert perception.vision_image.shape == (160, 320, 3) and perception.vision_image.dtype == np.uint8
    assert perception.nav_dists.size > 1000 and perception.obs_dists.size > 1000
    assert perception.nav_dists.min() > CONFIG.camera_forward  # the camera cannot see under itself
    assert np.all(np.abs(perception.nav_angles) < math.radians(60))  # within the 109 deg horizontal FOV
    assert perception.mapped and perception.nav_cells.size and perception.obs_cells.size
    labels = perception.labels
    assert np.array_equal(perception.vision_image[..., 2] > 0, labels == NAVIGABLE)
    assert np.array_equal(perception.vision_image[..., 0] > 0, labels == OBSTACLE)
    assert perception.nav_dists.size == np.count_nonzero(labels == NAVIGABLE)
    assert perception.obs_dists.size == perception.obs_angles.size == np.count_nonzero(labels == OBSTACLE)
    assert perception.obs_dists.min() > CONFIG.camera_forward


def test_points_left_out_are_gathered_from_the_labels_once_on_first_read():
    perceiver = Perceiver(CONFIG)
    labels = np.zeros((160, 320), np.uint8)
    labels[100:110, 150:170] = NAVIGABLE
    labels[50:52, 10:13] = OBSTACLE
    given = np.arange(3.0)
    perception = Perception(np.zeros((160, 320, 3), np.uint8), nav_angles=given, labels=labels, grid=perceiver.grid)
    assert "_obs_dists" in perception.__dict__ and perception.__dict__["_obs_dists"] is None  # not gathered yet
    expected = perceiver.grid.dists[labels.ravel() == OBSTACLE]
    assert expected.size == 6 and np.array_equal(perception.obs_dists, expected)
    assert perception.obs_dists is perception.obs_dists  # kept after the first read
    assert perception.nav_dists.size == 200 and perception.nav_angles is given
    with pytest.raises(AttributeError, match="obs_angles"):
        _ = Perception(np.zeros((160, 320, 3), np.uint8)).obs_angles


@pytest.mark.parametrize("x, y, yaw", [(0.5, 0.5, 45.0), (199.5, 0.5, 135.0), (0.5, 199.5, 315.0), (100.0, 100.0, 200.0),
                                      (197.0, 120.0, 180.0), (2.0, 60.0, 0.0)])
def test_mapped_cells_lie_ahead_within_range_and_on_the_map(dataset_dir, x, y, yaw):
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    perception = Perceiver(CONFIG).perceive(image, Pose(x, y, yaw))
    cells = np.concatenate([perception.nav_cells, perception.obs_cells])
    assert cells.size > 100 and cells.min() >= 0 and cells.max() < 200 * 200
    rows, cols = np.divmod(cells, 200)
    dx, dy = cols + 0.5 - x, rows + 0.5 - y
    assert np.hypot(dx, dy).max() <= CONFIG.map_range + 1.5
    bearing = np.degrees(np.arctan2(dy.mean(), dx.mean()))
    assert abs((bearing - yaw + 180) % 360 - 180) < 15  # the view is centred on the heading
    away = Perceiver(CONFIG).perceive(image, Pose(0.5, 0.5, 225.0))  # looking off the map's corner
    assert away.nav_cells.size == away.obs_cells.size == 0


def test_extreme_tilt_is_not_mapped(dataset_dir):
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    perceiver = Perceiver(CONFIG)
    for pitch, roll in ((CONFIG.max_tilt + 1, 0.0), (0.0, 360.0 - CONFIG.max_tilt - 1)):
        perception = perceiver.perceive(image, Pose(100.0, 100.0, 0.0, pitch, roll))
        assert not perception.mapped and perception.nav_cells.size == 0
        assert perception.nav_dists.size > 0  # decision still gets the view


def test_world_map_accumulates_shares_not_overwrites():
    world = WorldMap(10, MappingConfig(world_size=10, obstacle_weight=1.0))
    cell = 3 * 10 + 4  # (x 4, y 3)

    def frame(nav: int, obs: int) -> Perception:
        empty = np.empty(0)
        return Perception(np.zeros((160, 320, 3), np.uint8), empty, empty, empty, empty,
                          nav_cells=np.full(nav, cell), obs_cells=np.full(obs, cell))

    world.add(frame(nav=3, obs=1))  # 0.75 navigable, 0.25 obstacle
    world.add(frame(nav=0, obs=4))  # 1.0 obstacle
    assert world.evidence[3, 4, 2] == pytest.approx(0.75) and world.evidence[3, 4, 0] == pytest.approx(1.25)
    assert world.obstacle_mask()[3, 4] and not world.navigable_mask()[3, 4]
    world.add(frame(nav=2, obs=0))
    assert world.navigable_mask()[3, 4]  # 1.75 >= 1.25
    assert world.known_mask().sum() == 1

    assert np.array_equal(navigable_cells(world.image()), world.navigable_mask())


def test_obstacle_votes_are_weighted_against_navigable_ones():
    world = WorldMap(10, MappingConfig(world_size=10, obstacle_weight=0.3))
    empty = np.empty(0)
    cell = 5 * 10 + 2
    world.add(Perception(np.zeros((160, 320, 3), np.uint8), empty, empty, empty, empty,
                         nav_cells=np.full(1, cell), obs_cells=np.full(3, cell)))  # 0.25 navigable
    assert world.evidence[5, 2, 0] == pytest.approx(0.3 * 0.75)
    assert world.navigable_mask()[5, 2]  # 0.25 >= 0.225: a shadowed floor cell stays floor


def test_a_walled_quarter_keeps_a_mostly_floor_cell_off_the_navigable_map():
    """Cell (x 2, y 5) seen as floor in three quarters and as wall in its north-east one: three
    quarters floor wins the cell's vote, but with wall_part_share the walled quarter vetoes it."""
    empty = np.empty(0, np.int64)
    cell, size = 5 * 10 + 2, 10
    quarters = [(2 * 5 + dy) * 2 * size + 2 * 2 + dx for dy in (0, 1) for dx in (0, 1)]  # (y2, x2) in the cell
    frame = Perception(np.zeros((160, 320, 3), np.uint8), empty, empty, empty, empty,
                       nav_cells=np.full(30, cell), obs_cells=np.full(10, cell),
                       nav_parts=np.repeat(quarters[:3], 10), obs_parts=np.full(10, quarters[3]), origin=(2.5, 2.0))
    plain, vetoing = (WorldMap(size, MappingConfig(world_size=size, wall_part_share=share, wall_part_every=1))
                      for share in (0.0, 0.09))
    for world in (plain, vetoing):
        world.add(frame)
    assert plain.navigable_mask()[5, 2] and plain.part_evidence is None
    assert not vetoing.navigable_mask()[5, 2] and vetoing.navigable_mask().sum() == 0
    assert np.array_equal(navigable_cells(vetoing.image()), vetoing.navigable_mask())
    assert vetoing.part_evidence[11, 5, 0] > 0 and vetoing.part_evidence[11, 5, 1] == 0
    # the same quarter seen as mostly floor from nearer lifts the veto
    vetoing.add(dataclasses.replace(frame, nav_parts=np.array(quarters * 10), obs_parts=empty, origin=(2.5, 4.5)))
    assert vetoing.navigable_mask()[5, 2]
    assert np.array_equal(navigable_cells(vetoing.image()), vetoing.navigable_mask())


def test_the_map_counts_a_frames_lattice_unless_point_arrays_are_assigned_to_it(dataset_dir):
    """A real frame's map cells come from its mapping lattice; gathering them for a reader changes
    nothing, and point arrays assigned after construction are what the map counts."""
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    perception = Perceiver(CONFIG).perceive(image, Pose(99.67, 85.59, 56.83, 0.0002, 0.0))
    counted = perception.floor_shares(200)
    assert counted is not None and counted.flat.size > 50
    gathered = FloorShares.of_points(perception.nav_cells, perception.obs_cells, 200)  # read: gathered, not given
    assert np.array_equal(gathered.flat, counted.flat) and np.allclose(gathered.share, counted.share)
    assert np.array_equal(perception.floor_shares(200).flat, counted.flat)
    cell = int(counted.flat[0])
    perception.nav_cells, perception.obs_cells = np.full(3, cell), np.full(1, cell)
    assigned = perception.floor_shares(200)
    assert assigned.flat.tolist() == [cell] and assigned.share.tolist() == [0.75]


def test_quarter_cells_lie_in_their_cells_on_a_real_frame(dataset_dir):
    """Every mapped point's 0.5 m quarter lies in its 1 m cell, for a rover inland and at the map's edge."""
    config = MappingConfig(wall_part_share=0.09, wall_part_every=1)
    perceiver = Perceiver(CONFIG, config)
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    for pose in (Pose(100.3, 87.8, 31.0), Pose(3.2, 197.1, 300.0)):
        perception = perceiver.perceive(image, pose)
        for cells, parts in ((perception.nav_cells, perception.nav_parts), (perception.obs_cells, perception.obs_parts)):
            assert cells.size == parts.size and cells.size > 0
            y2, x2 = np.divmod(parts, 2 * config.world_size)
            assert np.array_equal((y2 // 2) * config.world_size + x2 // 2, cells)


def test_quarters_vote_on_every_wall_part_every_th_frame_of_a_map(dataset_dir):
    """With wall_part_every 2 a map takes the quarters of its 1st, 3rd, 5th... frame that brings any (a
    frame tilted beyond max_tilt brings none and does not count); a fresh map counts afresh, so the
    same frames give the same map whatever the perceiver saw before."""
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[0])
    mapping = MappingConfig(wall_part_share=0.09, wall_part_every=2)
    perceiver = Perceiver(CONFIG, mapping)
    level, tilted = Pose(100.3, 87.8, 31.0), Pose(100.3, 87.8, 31.0, 10.0, 0.0)
    frames = [perceiver.perceive(image, pose) for pose in (level, tilted, level, level)]
    assert [f.nav_parts.size > 0 for f in frames] == [True, False, True, True]
    world, single = WorldMap(200, mapping), WorldMap(200, mapping)
    quarters_after = []
    for frame in frames:
        world.add(frame)
        quarters_after.append(world.part_evidence.sum())
    assert quarters_after[0] > 0 and quarters_after[1] == quarters_after[0]  # the tilted frame: no quarters
    assert quarters_after[2] == quarters_after[1] and quarters_after[3] > quarters_after[2]  # 2nd skipped, 3rd votes
    single.add(frames[3])
    assert single.part_evidence.sum() > 0  # a fresh map takes its first frame's quarters
    assert np.array_equal(world.navigable_mask(), navigable_cells(world.image()))


def test_near_views_outvote_far_ones():
    """A cell seen as floor from 1.5 m stays floor against twice as many views from 12 m."""
    empty = np.empty(0)
    cell = 20 * 40 + 10  # (x 10, y 20): centre (10.5, 20.5)

    def frame(navigable: bool, origin: tuple[float, float]) -> Perception:
        cells = np.full(4, cell)
        return Perception(np.zeros((160, 320, 3), np.uint8), empty, empty, empty, empty,
                          nav_cells=cells if navigable else cells[:0], obs_cells=cells[:0] if navigable else cells,
                          origin=origin)

    views = [frame(True, (10.5, 19.0)), frame(False, (10.5, 32.5)), frame(False, (10.5, 32.5))]
    weighted, equal = (WorldMap(40, MappingConfig(world_size=40, obstacle_weight=1.0, vote_range=vote_range))
                       for vote_range in (3.0, 0.0))
    for view in views:
        weighted.add(view)
        equal.add(view)
    assert weighted.navigable_mask()[20, 10]
    assert weighted.evidence[20, 10, 2] == pytest.approx(math.exp(-1.5 / 3.0))
    assert equal.obstacle_mask()[20, 10]
    assert equal.certainty()[20, 10] == pytest.approx(3.0)
    assert weighted.certainty()[20, 10] == pytest.approx(math.exp(-0.5) + 2 * math.exp(-4.0))
def test_world_map_image_matches_masks_on_random_evidence():
    rng = np.random.default_rng(7)
    world = WorldMap(50, MappingConfig(world_size=50))
    world.evidence[..., 0] = rng.choice([0.0, 0.001, 0.5, 3.0, 40.0], size=(50, 50))
    world.evidence[..., 2] = rng.choice([0.0, 0.001, 0.5, 3.0, 40.0], size=(50, 50))
    image = world.image()

    assert image.dtype == np.uint8 and image.shape == (50, 50, 3)
    assert np.array_equal(navigable_cells(image), world.navigable_mask())
    assert np.array_equal(image[..., 0] > 0, world.obstacle_mask())
    same_image, navigable = world.image_with_navigable()
    assert np.array_equal(same_image, image) and np.array_equal(navigable > 0, world.navigable_mask())


@pytest.mark.parametrize("wall_part_share", [0.0, 0.09])
def test_map_image_drawn_frame_by_frame_is_the_whole_redraw_and_sees_direct_writes(dataset_dir, wall_part_share):
    """The map image is redrawn only where a frame voted; after a replay of the dataset (and its
    rocks) it equals a redraw of the whole map, and a write through ``evidence`` shows at once."""
    recording = read_recording(dataset_dir)
    mapping = MappingConfig(wall_part_share=wall_part_share)
    perceiver, world = Perceiver(CONFIG, mapping), WorldMap(200, mapping)
    for frame in recording.frames[::3]:
        world.add(perceiver.perceive(load_rgb(frame.image_path), Pose(frame.x, frame.y, frame.yaw,
                                                                      frame.pitch, frame.roll)))
    world.add_rock(100.4, 90.7)
    drawn, navigable = (view.copy() for view in world.image_with_navigable())
    assert drawn[..., 2].any() and drawn[..., 0].any() and drawn[90, 100, 1] > 0
    world.evidence  # any access may write: the next image is a whole redraw
    redrawn, renavigable = world.image_with_navigable()
    assert np.array_equal(drawn, redrawn) and np.array_equal(navigable, renavigable)
    assert np.array_equal(navigable > 0, world.navigable_mask())
    world.evidence[5, 7, 2] = 1.0
    assert world.image()[5, 7, 2] > 0 and world.navigable_mask()[5, 7]
    assert not world.image_with_navigable()[0].flags.writeable  # views of the live image, read-only


def test_ground_cells_counted_frame_by_frame_match_a_whole_count(dataset_dir):
    """WorldMap.ground_cells, kept up to date by add() from the band each frame votes in, equals
    counting the navigable evidence anew, also after writes through ``evidence``."""
    recording = read_recording(dataset_dir)
    perceiver, world = Perceiver(CONFIG), WorldMap(200)
    for frame in recording.frames[::7]:
        world.add(perceiver.perceive(load_rgb(frame.image_path), Pose(frame.x, frame.y, frame.yaw,
                                                                      frame.pitch, frame.roll)))
        assert world.ground_cells() == np.count_nonzero(world.votes[..., 2])
    assert world.ground_cells() > 500
    world.evidence[0, 0, 2] = 1.0
    assert world.ground_cells() == np.count_nonzero(world.votes[..., 2])
    world.add(perceiver.perceive(load_rgb(recording.frames[0].image_path), Pose(0.5, 0.5, 45.0)))
    assert world.ground_cells() == np.count_nonzero(world.votes[..., 2])


def test_both_evidence_sets_get_their_own_law_from_one_update():
    """One add() updates the reported and the drive evidence, each by its own weight and range."""
    mapping = MappingConfig(world_size=40, obstacle_weight=1.1, vote_range=1.5, drive_obstacle_weight=0.3,
                            drive_vote_range=0.0)
    world, empty, cell = WorldMap(40, mapping), np.empty(0), 20 * 40 + 10  # centre (10.5, 20.5)
    world.add(Perception(np.zeros((160, 320, 3), np.uint8), empty, empty, empty, empty,
                         nav_cells=np.full(3, cell), obs_cells=np.full(1, cell), origin=(10.5, 17.5)))
    near = math.exp(-3.0 / 1.5)
    assert world.votes[20, 10, 2] == pytest.approx(0.75 * near) and world.votes[20, 10, 0] == pytest.approx(1.1 * 0.25 * near)
    assert world.drive_evidence[20, 10, 2] == pytest.approx(0.75) and world.drive_evidence[20, 10, 0] == pytest.approx(0.3 * 0.25)
    assert np.count_nonzero(world.votes) == np.count_nonzero(world.drive_evidence) == 2


def test_map_brightness_grows_with_evidence_up_to_map_full_votes():
    world = WorldMap(10, MappingConfig(world_size=10))
    votes = [0.01, MAP_FULL_VOTES[2] / 2, MAP_FULL_VOTES[2], 10 * MAP_FULL_VOTES[2]]
    world.evidence[0, :4, 2] = votes
    assert world.image()[0, :4, 2].tolist() == [1, 128, 255, 255]


def test_rock_sightings_merge_and_count_as_located_only_from_places_apart():
    world = WorldMap(200)
    for i, (x, y) in enumerate([(10.0, 10.0), (10.5, 10.2), (9.8, 9.9), (30.0, 30.0)]):
        world.add_rock(x, y, (5.0 + i, 5.0))
    assert [r.sightings for r in world.rocks] == [3, 1]
    assert (world.rocks[0].x, world.rocks[0].y) == (pytest.approx(10.1), pytest.approx(10.0333, abs=1e-3))
    assert world.rocks[0].baseline == pytest.approx(2.0)
    assert world.rock_positions() == [(world.rocks[0].x, world.rocks[0].y)]  # the single sighting is not located
    same_place = WorldMap(200)
    for _ in range(5):
        same_place.add_rock(20.0, 20.0, (15.0, 20.0))
    assert same_place.rock_positions() == []  # a blob that stays put while the rover does: not yet ranged


def test_located_rocks_need_consistent_sightings_and_a_satellite_is_not_a_second_rock():
    world = WorldMap(200, dataclasses.replace(MAPPING, rock_max_spread=0.5, rock_merge_radius=1.5))
    for i, dx in enumerate([0.0, 0.8, -0.8, 0.8, -0.8, 0.8]):  # one cluster, its sightings scattered
        world.add_rock(50.0 + dx, 50.0, (45.0, 45.0 + i))
    assert world.rocks[0].sightings == 6 and world.rocks[0].spread == pytest.approx(0.718, abs=1e-3)
    assert world.rock_positions() == []
    for i in range(8):
        world.add_rock(80.0, 80.0, (75.0, 75.0 + i))
    for i in range(4):  # the same rock mis-ranged from some viewpoints, 3 m off
        world.add_rock(83.0, 80.0, (75.0, 75.0 + i))
    assert world.rock_positions() == [(80.0, 80.0)]


@pytest.mark.parametrize("pitch, roll", [(0.0, 0.0), (1.4, 0.0), (358.5, 0.0), (0.0, 2.9), (2.5, 357.5), (8.0, 352.0)])
def test_thresholding_only_the_sampled_rows_changes_nothing(dataset_dir, pitch, roll):
    """perceive() thresholds only the image rows the top-down view can sample: same labels as the full image."""
    image = load_rgb(sorted((dataset_dir / "IMG").iterdir())[120])
    perceiver = Perceiver(CONFIG)
    pose = Pose(100.0, 100.0, 30.0, pitch, roll)
    _, td_to_image, first_row = perceiver.homographies(pose)
    assert first_row > 40  # the sky and the far walls are skipped
    full = (1 + 2 * (perceiver.terrain_mask(image) // 255)
            + color_thresh(image, CONFIG.rock_low, CONFIG.rock_high)).astype(np.uint8)
    expected = cv2.warpPerspective(full, td_to_image, (320, 160), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    assert np.array_equal(perceiver.perceive(image, pose).labels, expected)


@pytest.mark.parametrize("pitch, roll", [(0.0, 0.0), (1.4, 0.0), (358.5, 0.0), (0.0, 2.9), (2.5, 357.5), (8.0, 352.0),
                                         (15.0, 0.0), (0.0, 345.0)])
def test_first_row_is_the_topmost_row_the_top_down_view_samples(pitch, roll):
    """The footprint clipped to the image starts within two rows above the highest pixel the warp reads."""
    perceiver = Perceiver(CONFIG)
    _, td_to_image, first_row = perceiver.homographies(Pose(0.0, 0.0, 0.0, pitch, roll))
    rows, cols = np.mgrid[0:160, 0:320]
    u, v, w = td_to_image @ np.stack([cols.ravel(), rows.ravel(), np.ones(rows.size)])
    u, v = u / w, v / w
    in_front = w * w[160] > 0  # the same side of the camera as the far ground (top row, centre)
    sampled = in_front & (u >= 0) & (u <= 319) & (v >= 0) & (v <= 159)
    assert sampled.any()
    assert v[sampled].min() - 2 <= first_row <= v[sampled].min()


def test_nav_histograms_from_the_grid_count_exactly_the_gathered_points(dataset_dir):
    """The decision beams' counts from the per-pixel tables equal binning nav_dists / nav_angles themselves."""
    decision = DecisionConfig()
    perceiver = Perceiver(CONFIG)
    questions = [(ring_bins, (decision.near_range, decision.ring_depth, math.radians(decision.bin_width)),
                  ring_bin_count(math.radians(decision.bin_width))),
                 (ring_bins, (5.0, 2.0, math.radians(3.0)), ring_bin_count(math.radians(3.0))),
                 (lane_slices, (decision.corridor_half_width, LANE_STEP, LANE_RANGE),
                  lane_slice_count(LANE_STEP, LANE_RANGE)),
                 (lane_slices, (0.3, 0.25, 8.0), lane_slice_count(0.25, 8.0))]
    for path in sorted((dataset_dir / "IMG").iterdir())[::25]:
        perception = perceiver.perceive(load_rgb(path), Pose(100.0, 100.0, 30.0, 0.4, 359.3))
        gathered = dataclasses.replace(perception, grid=None)
        assert perception.nav_dists.size > 1000
        for binner, args, length in questions:
            counts = perception.nav_histogram(binner, args, length)
            assert counts.sum() > 0
            assert np.array_equal(counts, gathered.nav_histogram(binner, args, length))
