"""The camera half of benchmarks/sim_vs_real.py on real frames of the recordings (issue 10)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rover.config import PerceptionConfig
from rover.perception import Perceiver, color_thresh
from rover.protocol import decode_jpeg
from rover.recording import read_recording
from rover.sim.camera import camera_pose
from rover.sim.compare_camera import (CameraComparison, FramePair, best_shift, even_subsample, logged_body,
                                      score_pair, shift_iou_sums, summarise)
from rover.sim.world import WorldParams, cast_shadow, unity_world

PERCEPTION = PerceptionConfig()
FRAMES_PER_RECORDING = 16  # the benchmark uses >= 300; this keeps the test to a few seconds


@pytest.fixture(scope="module")
def comparison(unity_dir, ground_truth_path) -> CameraComparison:
    world = unity_world(ground_truth_path, unity_dir / "terrain_height_zx_513.npy",
                        unity_dir / "sample_spawn_points_xz.csv")
    return CameraComparison(world)


@pytest.fixture(scope="module")
def recordings(recordings_dir, dataset_dir) -> list[Path]:
    found = sorted(p for p in recordings_dir.iterdir() if (p / "robot_log.csv").is_file())
    assert found, f"no recording folders (robot_log.csv + IMG/) in {recordings_dir}"
    return found + [dataset_dir]


@pytest.fixture(scope="module")
def scored(comparison, recordings) -> dict:
    """Per recording: (per-frame scores, pooled shift sums) over an even subsample."""
    return {path.name: comparison.score_recording(path, FRAMES_PER_RECORDING)[1:] for path in recordings}


def test_even_subsample_takes_all_frames_or_spreads_them_over_the_recording():
    assert even_subsample(5, 300).tolist() == [0, 1, 2, 3, 4]
    picked = even_subsample(6633, 300)
    assert len(picked) == 300 and picked[0] == 0 and picked[-1] == 6632
    assert np.ptp(np.diff(picked)) <= 1  # evenly spaced


def test_a_real_frame_against_itself_and_shifted(dataset_dir, comparison):
    frame = read_recording(dataset_dir).frames[100]
    real = decode_jpeg(frame.image_path.read_bytes())
    pose = camera_pose(logged_body(frame, comparison.world, comparison.params), comparison.params)
    open_floor = comparison.open_floor.mask(pose)
    score, real_nav, _, keep = score_pair(FramePair(real=real, sim=real, open_floor=open_floor), PERCEPTION)
    assert score.nav_iou == 1.0 and score.agreement == 1.0 and score.open_real == score.open_sim
    assert 0 < score.open_total and open_floor[:70].sum() == 0  # open floor lies below the horizon (row ~79.5)
    # A render 2 px right of and 1 px below the real frame: best_shift says how to move it back.
    moved = np.roll(np.roll(real, 2, axis=1), 1, axis=0)
    score, real_nav, sim_nav, keep = score_pair(FramePair(real=real, sim=moved, open_floor=open_floor), PERCEPTION)
    assert score.nav_iou < 1.0
    assert best_shift(shift_iou_sums(real_nav, sim_nav, keep)) == [-2, -1]


def test_navigable_is_the_controllers_floor_mask_shaded_floor_included(dataset_dir, comparison):
    """Issue 10 thresholds both frames with the shipped thresholds: the controller's floor mask, whose
    shaded-floor rule (shade_low within shade_reach px of bright floor) the plain 160 threshold misses."""
    perceiver = Perceiver(PERCEPTION)
    frames = read_recording(dataset_dir).frames
    shaded_pixels = 0
    for frame in frames[::40]:
        real = decode_jpeg(frame.image_path.read_bytes())
        pose = camera_pose(logged_body(frame, comparison.world, comparison.params), comparison.params)
        pair = FramePair(real=real, sim=comparison.pair(frame).sim, open_floor=comparison.open_floor.mask(pose))
        _, real_nav, sim_nav, _ = score_pair(pair, PERCEPTION)
        assert np.array_equal(real_nav, perceiver.terrain_mask(pair.real) > 0)
        assert np.array_equal(sim_nav, perceiver.terrain_mask(pair.sim) > 0)
        plain = color_thresh(real, PERCEPTION.terrain_low, PERCEPTION.terrain_high) > 0
        assert not (plain & ~real_nav).any()
        shaded_pixels += np.count_nonzero(real_nav & ~plain)
    assert shaded_pixels > 500  # the real frames' shaded floor counts


def test_rock_pixels_are_left_out(dataset_dir, comparison):
    """A frame of the Udacity dataset with the sample in view: painting the rock as floor changes nothing."""
    frames = read_recording(dataset_dir).frames
    for frame in frames:
        real = decode_jpeg(frame.image_path.read_bytes())
        rock = np.all((real >= PERCEPTION.rock_low) & (real <= PERCEPTION.rock_high), axis=2)
        if rock.sum() >= 20:
            break
    else:
        pytest.fail("no frame of the test_dataset shows the sample")
    floor = real.copy()
    floor[rock] = (230, 210, 195)
    none = np.zeros(rock.shape, bool)
    with_rock, _, _, keep = score_pair(FramePair(real=real, sim=floor, open_floor=none), PERCEPTION)
    assert not keep[rock].any()
    assert with_rock.nav_iou == 1.0 and with_rock.agreement == 1.0


def test_calibrated_renderer_against_the_real_frames(scored):
    """The levels the calibrated renderer reaches (README, "How close the simulator is to Unity").

    Issue 10's targets (median IoU >= 0.97, p10 >= 0.80 on every recording) are met on hmirzaei at the
    benchmark's 300 frames, the median also on mnbf9rca, rimoune and test_dataset; the rest stay below for reasons
    measured in the README (shadowed floor at the threshold, pose error near walls, a pickup in a dark
    dead end). Pooled over every recording, the open floor reads within
    2 points of the real frames' navigable share (the old renderer's wall-foot shadow and dark
    patches left it 7 points low).
    """
    all_scores, all_sums = [], 0
    for name, (scores, sums) in scored.items():
        all_scores += scores
        all_sums = all_sums + sums
    pooled = summarise(all_scores, all_sums)
    assert abs(pooled["open_floor_nav_share_sim"] - pooled["open_floor_nav_share_real"]) <= 2.0
    assert pooled["nav_iou_median"] >= 0.90
    assert pooled["agreement_pct"] >= 93.0
    dataset = summarise(*scored["test_dataset"])
    assert dataset["nav_iou_median"] >= 0.97
    assert abs(dataset["open_floor_nav_share_sim"] - dataset["open_floor_nav_share_real"]) <= 2.0
    assert dataset["best_shift_px"][1] == 0  # no vertical offset: horizon and floor edges agree


def test_floor_the_real_frames_show_in_shadow_renders_in_shadow(comparison, recordings_dir, dataset_dir):
    """Real floor whose ground point lies in the asset sun's cast shadow reads darker than sunlit floor (blue
    about 0.83-0.85 of it on every recording), and the rendered frames at the same poses read it the same."""
    world, params = comparison.world, WorldParams()
    shade = cast_shadow(world.heights, world.resolution, params.sun_direction, params.shadow_bias).astype(np.uint8)
    kernel = np.ones((7, 7), np.uint8)
    core, sunny = cv2.erode(shade, kernel) > 0, cv2.dilate(shade, kernel) == 0  # 0.3 m clear of the edges
    blue = {"real": ([], []), "sim": ([], [])}
    for path in (dataset_dir, recordings_dir / "hmirzaei"):
        recording = read_recording(path)
        for index in even_subsample(len(recording.frames), 20):
            frame = recording.frames[index]
            pair = comparison.pair(frame)
            pose = camera_pose(logged_body(frame, world, comparison.params), comparison.params)
            pixels, ahead, gx, gz, clearance = comparison.open_floor.ground(pose)
            keep = (clearance > 1.5) & (ahead < 6.0)
            pixels, cells = pixels[keep], world.cell(gx[keep], gz[keep])
            for name, image in (("real", pair.real), ("sim", pair.sim)):
                values = image.reshape(-1, 3)[pixels, 2]
                blue[name][0].append(values[core[cells]])
                blue[name][1].append(values[sunny[cells]])
    ratio = {}
    for name, (shaded, sunlit) in blue.items():
        shaded, sunlit = np.concatenate(shaded), np.concatenate(sunlit)
        assert len(shaded) > 2000 and len(sunlit) > 20000
        ratio[name] = np.median(shaded) / np.median(sunlit)
    assert ratio["real"] < 0.9, ratio
    assert abs(ratio["sim"] - ratio["real"]) < 0.04, ratio
