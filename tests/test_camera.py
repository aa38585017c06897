"""The rendered camera against the real simulator's frames (sim-facts §1, §9)."""

from __future__ import annotations

import csv
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rover.sim.camera import _TO_OPENCV, CameraModel, CameraPose, Renderer, _running_min, body_rotation, camera_pose
from rover.config import PerceptionConfig
from rover.sim.dynamics import BodyState, SimParams, settle
from rover.perception import color_thresh
from rover.sim.world import World, flat_world, unity_world

PARAMS = SimParams()
PERCEPTION = PerceptionConfig()
# example_grid1.jpg, fitted in sim-facts §1: longitudinal lines u = a*v + b, transverse line rows.
GRID_LONGITUDINAL = ((-2.364, 345.7), (2.317, -22.8))
GRID_ROWS = (140.15, 96.03)


def camera_height(params: SimParams = PARAMS) -> float:
    """[m] RecordCam above a flat floor for a level rover."""
    return params.camera_up - params.origin_below_ground


def grid_world(first_line: float, lateral_shift: float, height: float, camera_x: float = 2.0,
               camera_z: float = 5.0) -> World:
    """A flat 10 m floor with a black 1 m grid placed relative to a camera at (camera_x, camera_z), facing +x."""
    resolution, size = 0.005, 10.0
    n = int(size / resolution)
    centres = (np.arange(n) + 0.5) * resolution
    ahead = centres - camera_x - first_line  # distance past the first transverse line
    right = camera_z - centres - lateral_shift  # lateral offset (right +) from the grid's longitudinal line
    nearest = np.round(ahead)
    # The renderer samples depth once per image row, so a line must span a row's depth step to be seen.
    row_step = (first_line + np.clip(nearest, 0, None)) ** 2 / (CameraModel().focal * height)  # [m]
    transverse = np.abs(ahead - nearest) < np.maximum(0.006, 0.6 * row_step)
    longitudinal = np.abs(right - np.round(right)) < 0.01
    albedo = np.full((n, n, 3), 215, np.uint8)
    albedo[:, transverse] = 0
    albedo[longitudinal, :] = 0
    return World(name="grid", heights=np.zeros((n, n), np.float32), blocked=np.zeros((n, n), bool),
                 albedo=albedo, ground_truth=np.zeros((200, 200), np.uint8), spawn_points=np.zeros((0, 2)),
                 start=(camera_x, camera_z), resolution=resolution, size=size)


def fit_grid_placement(height: float) -> tuple[float, float]:
    """Least-squares forward distance of the first transverse line and lateral offset of the left line [m].

    Where the grid lay under the rover is not known, so these two offsets are fitted; the line
    spacing, slopes and convergence are the camera model's prediction (level camera, horizon at
    the image centre).
    """
    fh = CameraModel().focal * height
    offsets = np.linspace(-1.0, 1.0, 4001)
    row_error = [sum((79.5 + fh / (d + k) - row) ** 2 for k, row in enumerate(GRID_ROWS)) if d > 0 else np.inf
                 for d in offsets]
    v = np.arange(96, 137)
    lateral_error = [sum((((159.5 + (c + j) * (v - 79.5) / height) - (a * v + b)) ** 2).sum()
                         for j, (a, b) in enumerate(GRID_LONGITUDINAL)) for c in offsets]
    return offsets[int(np.argmin(row_error))], offsets[int(np.argmin(lateral_error))]


def grid_deviations(params: SimParams) -> list[float]:
    """|rendered - photographed| [px] for a level rover under ``params``: both transverse rows, and both
    longitudinal lines on every 4th row of 104..136."""
    height = camera_height(params)
    first_line, left_line = fit_grid_placement(height)
    world = grid_world(first_line, left_line % 1.0, height)
    body = BodyState(x=2.0 - params.camera_ahead, z=5.0, yaw=0.0, elevation=-params.origin_below_ground)
    model = replace(CameraModel(), nominal_height=height)
    grey = Renderer(world, model).render(camera_pose(body, params)).mean(axis=2)
    column_profile = grey[:, 150:170].mean(axis=1)
    deviations = []
    for expected in GRID_ROWS:
        rows = np.arange(int(expected) - 4, int(expected) + 5)
        darkness = np.clip(200 - column_profile[rows], 0, None)
        assert darkness.sum() > 0, f"no transverse line near row {expected}"
        deviations.append(abs((rows * darkness).sum() / darkness.sum() - expected))
    for v in range(96, 137, 4):
        if any(abs(v - row) < 4 for row in GRID_ROWS):
            continue
        dark = np.flatnonzero(grey[v] < 100)
        for a, b in GRID_LONGITUDINAL:
            expected = a * v + b
            near = dark[np.abs(dark - expected) < 6]
            assert near.size, f"no grid line near u={expected:.1f} on row {v}"
            deviations.append(abs(near.mean() - expected))
    return deviations


def test_a_level_rover_renders_every_calibration_grid_line_within_two_pixels():
    assert CameraModel().nominal_height == pytest.approx(camera_height())  # near samples on the pixel rows
    assert max(grid_deviations(PARAMS)) <= 2.0
    # The prefab geometry alone (origin 0.0247 m under the floor, camera 0.214 m up) misses: the
    # photo's lines meet 0.8 px above the image centre, which a level pinhole at that height cannot.
    assert max(grid_deviations(replace(PARAMS, origin_below_ground=0.0247))) > 2.0


@pytest.mark.parametrize("rows", [1, 2, 3, 64, 160])
def test_running_min_by_doubling_equals_numpys_accumulate(rows):
    values = np.random.default_rng(rows).integers(0, 209, (rows, 37)).astype(np.uint8)
    assert np.array_equal(_running_min(values.copy()), np.minimum.accumulate(values, axis=0))


def test_marching_only_what_the_output_can_show_equals_warping_the_whole_level_view():
    """The window crop, and the nearest samples skipped over flat floor, change nothing."""
    flat = flat_world()
    heights = flat.heights.copy()
    heights[1030:1090, 1050:1110] = (np.hypot(*np.mgrid[-30:30, -30:30]) < 25) * 1.2  # a boulder at x 105-111
    heights[1000:1100, 1300:1400] = np.linspace(0.0, 3.0, 100)[None, :]  # a 17 deg ramp up from x = 130
    speckled = np.random.default_rng(0).integers(40, 250, flat.albedo.shape, dtype=np.uint8)  # no two columns alike
    world = replace(flat, heights=heights, albedo=speckled)
    renderer = Renderer(world)
    m = renderer.model
    for x, z, pitch, roll in ((100.0, 100.0, 0.0, 0.0), (100.0, 100.0, 2.5, -1.0), (100.0, 100.0, -6.0, 4.0),
                              (100.0, 100.0, 15.0, 15.0),
                              (191.0, 100.0, -3.0, -2.0),  # facing the border wall: terrain up to the top row
                              (104.4, 105.0, 0.0, 0.0),  # 0.5 m from the boulder: nothing skipped
                              (129.9, 105.0, 0.0, 0.0)):  # the ramp starts right ahead: it rises into view
        pose = CameraPose(x=x, z=z, height=camera_height(), yaw=10.0, pitch=pitch, roll=roll)
        whole, _, _ = renderer._march(pose, (0, renderer.level_height, 0, renderer.level_width))
        rotation = _TO_OPENCV @ body_rotation(pitch, roll) @ _TO_OPENCV.T
        homography = renderer.level_intrinsics @ rotation @ renderer.inverse_intrinsics
        expected = cv2.cvtColor(cv2.warpPerspective(whole, homography, (m.width, m.height),
                                                    flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                                    borderMode=cv2.BORDER_REPLICATE), cv2.COLOR_RGBA2RGB)
        assert np.abs(renderer.render(pose).astype(int) - expected).max() <= 1  # interpolation rounding only


def test_positive_pitch_is_nose_down_and_positive_roll_raises_the_right_side():
    world = flat_world()
    renderer = Renderer(world)
    level = CameraPose(x=100.0, z=100.0, height=camera_height(), yaw=0.0)

    def horizon_rows(pose):
        image = renderer.render(pose).mean(axis=2)
        floor = image > 170
        return floor[:, 20].argmax(), floor[:, 300].argmax()

    left, right = horizon_rows(level)
    down_left, down_right = horizon_rows(replace(level, pitch=5.0))
    assert down_left < left - 5 and down_right < right - 5  # looking down: the horizon moves up
    roll_left, roll_right = horizon_rows(replace(level, roll=5.0))
    assert roll_right > roll_left + 5  # right side up: the horizon drops on the right of the image


def test_a_sample_ahead_looks_like_example_rock1(calibration_dir):
    """example_rock1.jpg: a sample about 0.8 m ahead of the camera, 270 rock pixels in cols 152-169, rows 92-109."""
    real = cv2.cvtColor(cv2.imread(str(calibration_dir / "example_rock1.jpg")), cv2.COLOR_BGR2RGB)
    real_rock = color_thresh(real, PERCEPTION.rock_low, PERCEPTION.rock_high)
    renderer = Renderer(flat_world())
    pose = CameraPose(x=100.0, z=100.0, height=camera_height(), yaw=0.0)
    sample = np.array([[100.8 + 0.075, 100.0, 0.15]])
    image = renderer.render(pose, sample)
    rock = color_thresh(image, PERCEPTION.rock_low, PERCEPTION.rock_high)
    assert 0.5 < rock.sum() / real_rock.sum() < 2.0
    (ys, xs), (real_ys, real_xs) = rock.nonzero(), real_rock.nonzero()
    assert abs(ys.max() - real_ys.max()) <= 4 and abs(xs.mean() - real_xs.mean()) <= 4
    assert not color_thresh(image, PERCEPTION.terrain_low, PERCEPTION.terrain_high)[rock > 0].any()
    hidden = renderer.render(replace(pose, yaw=180.0), sample)
    assert color_thresh(hidden, PERCEPTION.rock_low, PERCEPTION.rock_high).sum() == 0


@pytest.fixture(scope="module")
def unity(unity_dir, ground_truth_path):
    return unity_world(ground_truth_path, unity_dir / "terrain_height_zx_513.npy",
                       unity_dir / "sample_spawn_points_xz.csv")


def test_thresholds_classify_rendered_frames_like_the_recorded_ones(unity, dataset_dir):
    """Shipped thresholds on frames rendered at the dataset's poses agree with the real frames."""
    renderer = Renderer(unity)
    with open(dataset_dir / "robot_log.csv", newline="") as handle:
        rows = list(csv.reader(handle, delimiter=";"))[1::10]
    agreement, rendered_rock, real_rock = [], 0, 0
    for row in rows:
        x, z, pitch, yaw, roll = (float(row[i]) for i in (5, 6, 7, 8, 9))
        body = replace(settle(BodyState(x=x, z=z, yaw=yaw), PARAMS, unity),
                       terrain_pitch=(pitch + 180) % 360 - 180, roll=(roll + 180) % 360 - 180)
        rendered = renderer.render(camera_pose(body, PARAMS))
        rendered = cv2.imdecode(cv2.imencode(".jpg", rendered, [cv2.IMWRITE_JPEG_QUALITY, 75])[1], cv2.IMREAD_COLOR)
        real = cv2.cvtColor(cv2.imread(str(dataset_dir / "IMG" / row[0].split("/")[-1])), cv2.COLOR_BGR2RGB)
        sim_floor = color_thresh(rendered, PERCEPTION.terrain_low, PERCEPTION.terrain_high)[85:]
        real_floor = color_thresh(real, PERCEPTION.terrain_low, PERCEPTION.terrain_high)[85:]
        agreement.append((sim_floor == real_floor).mean())
        rendered_rock += color_thresh(rendered, PERCEPTION.rock_low, PERCEPTION.rock_high).sum()
        real_rock += color_thresh(real, PERCEPTION.rock_low, PERCEPTION.rock_high).sum()
    assert np.mean(agreement) > 0.85  # floor vs wall/boulder below the horizon, pixel by pixel
    assert np.median(agreement) > 0.95
    # No samples are rendered here: walls, floor and boulders must not look like one. The real
    # frames' few rock pixels are the one real sample the recording passes.
    assert rendered_rock <= 20 < real_rock < 200


def test_rendered_frames_are_not_trivially_thresholded(unity):
    """Lighting varies: floor pixels spread over tens of levels and shadowed floor falls below the threshold."""
    sim_image = Renderer(unity).render(camera_pose(settle(BodyState(x=99.67, z=85.589, yaw=56.8), PARAMS, unity),
                                                   PARAMS))
    floor = sim_image[120:].reshape(-1, 3).astype(int).mean(axis=1)
    assert np.percentile(floor, 95) - np.percentile(floor, 5) > 20
    walls = sim_image[40:75].reshape(-1, 3)
    assert 0.02 < (walls.max(axis=1) > 60).mean() < 0.98
