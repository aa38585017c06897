"""Perception on real recordings: the map's fidelity, ``rover replay --spawns`` and where the located rocks lie.

Every real sample lies at one of the 33 spawn points (sim-facts §3), so a located rock more than
1 m from all of them is mis-ranged or false. Uses the shared recordings (ROVER_RECORDINGS).
"""

from __future__ import annotations

import dataclasses
import json
import logging

import cv2
import numpy as np
import pytest

from rover.cli import main
from rover.config import Config, ConfigError, MappingConfig, PerceptionConfig
from rover.perception import Perceiver, Pose
from rover.recording import read_recording
from rover.replay import OFF_SPAWN_COLOUR, ON_SPAWN_COLOUR, SPAWN_RADIUS, read_frame, replay
from rover.supporting_functions import load_ground_truth, load_spawn_points, navigable_cells

SHORT = "Chesterfun"  # 417 frames driving up to the sample at spawn point 10 (103.77, 192.69)


@pytest.fixture(scope="module")
def spawns_csv(unity_dir):
    path = unity_dir / "sample_spawn_points_xz.csv"
    if not path.exists():
        pytest.fail(f"{path} is missing from the Unity data")
    return path


def _replay(recording, out, *extra) -> dict:
    assert main(["replay", str(recording), "--out", str(out), "--no-video", *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


def _mark_pixels(picture_bgr: np.ndarray, rgb) -> int:
    return int(np.count_nonzero(np.all(picture_bgr == np.array(rgb[::-1], np.uint8), axis=2)))


def test_replay_scores_each_located_rock_by_its_nearest_spawn_point(recordings_dir, spawns_csv, tmp_path, capsys):
    metrics = _replay(recordings_dir / SHORT, tmp_path, "--spawns", str(spawns_csv))
    assert metrics["rocks_located"] == metrics["rocks_near_spawn"] == 1
    rock, = metrics["rocks"]
    assert rock["spawn_distance"] <= SPAWN_RADIUS and rock["sightings"] >= 3
    assert abs(rock["x"] - 103.77) < 1.0 and abs(rock["y"] - 192.69) < 1.0
    assert "1 within 1 m of a spawn point" in capsys.readouterr().out
    picture = cv2.imread(str(tmp_path / "worldmap.png"))
    assert _mark_pixels(picture, ON_SPAWN_COLOUR) > 0 and _mark_pixels(picture, OFF_SPAWN_COLOUR) == 0


def test_worldmap_marks_a_rock_that_lies_off_every_spawn_point(recordings_dir, spawns_csv, tmp_path):
    shifted = tmp_path / "shifted.csv"  # every spawn point 5 m east: the real rock now lies off all of them
    lines = spawns_csv.read_text().splitlines()
    shifted.write_text("\n".join([lines[0]] + [f"{i},{float(x) + 5.0},{z}" for i, x, z in
                                               (line.split(",") for line in lines[1:] if line)]) + "\n")
    metrics = _replay(recordings_dir / SHORT, tmp_path, "--spawns", str(shifted))
    assert metrics["rocks_near_spawn"] == 0 and metrics["rocks"][0]["spawn_distance"] > 4.0
    picture = cv2.imread(str(tmp_path / "worldmap.png"))
    assert _mark_pixels(picture, OFF_SPAWN_COLOUR) > 0


@pytest.mark.parametrize("text, message", [("index,x,z\n1,97.4\n", "line 2"), ("index,x,z\n1,a,b\n", "line 2"),
                                           ("index,x,z\n", "no spawn points"), ("index,x,z\n1,nan,3\n", "non-finite")])
def test_bad_spawn_files_are_errors_naming_the_line(tmp_path, text, message):
    path = tmp_path / "spawns.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_spawn_points(path)


def test_a_bad_spawn_file_exits_2(recordings_dir, tmp_path, caplog):
    bad = tmp_path / "spawns.csv"
    bad.write_text("index,x,z\n1,x,y\n")
    with caplog.at_level(logging.ERROR):
        assert main(["replay", str(recordings_dir / SHORT), "--spawns", str(bad), "--out", str(tmp_path / "o"),
                     "--no-video"]) == 2
    assert "spawns.csv: line 2" in caplog.text


def test_the_tilted_recording_locates_no_ghost(recordings_dir, spawns_csv, tmp_path):
    """mnbf9rca rolls up to 46 deg and pitches 38 deg, with mis-ranged sightings around its sample at
    (115.73, 151.23); before the located set asked for agreeing sightings from places apart it
    located 7 rocks there, 2 of them near a spawn point."""
    metrics = _replay(recordings_dir / "mnbf9rca", tmp_path, "--spawns", str(spawns_csv))
    assert metrics["rocks_located"] >= 1
    assert all(rock["spawn_distance"] <= SPAWN_RADIUS for rock in metrics["rocks"])


@pytest.mark.parametrize("name, before", [("ancabilloni", 26.24), ("mnbf9rca", 46.36), ("Chesterfun", 2.61)])
def test_real_recordings_map_at_97_percent_fidelity(recordings_dir, ground_truth_path, tmp_path, name, before):
    """``before``: mapped % with the settings chosen on the Udacity dataset alone (92.4-97.4% fidelity);
    the target keeps 90% of it (without the shaded floor and the quarter veto ancabilloni kept 89.7%)."""
    metrics = _replay(recordings_dir / name, tmp_path, "--ground-truth", str(ground_truth_path))
    assert metrics["fidelity_pct"] >= 97.0
    assert metrics["mapped_pct"] >= 0.90 * before


def test_shaded_floor_by_the_walls_is_floor_and_the_walls_stay_walls(recordings_dir, ground_truth_path):
    """On Chesterfun's corridor the sand darkens towards the walls' feet: of the mapped points that land
    on map_bw's floor, the 160 threshold alone calls 54% floor, with the shaded floor (perception.shade_low
    next to floor >= 160) 63%; points on cells 2 m or more from any floor stay obstacle."""
    truth = load_ground_truth(ground_truth_path, 200) > 0
    floor = truth.ravel()
    far_wall = ~cv2.dilate(truth.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool).ravel()
    recording = read_recording(recordings_dir / SHORT)
    frames = [(read_frame(frame.image_path), Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll))
              for frame in recording.frames[:200:5]]

    def shares(perception_config):
        perceiver = Perceiver(perception_config, MappingConfig(wall_part_share=0.0))
        counts = np.zeros((2, 2))  # [floor, far wall] x [navigable, obstacle] points
        for image, pose in frames:
            perception = perceiver.perceive(image, pose)
            for column, cells in enumerate((perception.nav_cells, perception.obs_cells)):
                counts[:, column] += floor[cells].sum(), far_wall[cells].sum()
        return counts[:, 0] / counts.sum(axis=1)

    shipped = PerceptionConfig()
    floor_seen, wall_as_floor = shares(shipped)
    plain_floor_seen, _ = shares(dataclasses.replace(shipped, shade_reach=0))
    assert floor_seen >= 0.6 and floor_seen >= plain_floor_seen + 0.08
    assert wall_as_floor < 0.005


def test_the_udacity_rock_lies_on_its_spawn_point(dataset_dir, spawns_csv, tmp_path):
    """The test_dataset sees its sample (spawn point 103.0, 96.3) from frame 121 on; three sightings
    ranged 2.1-2.4 m off joined it at rock_merge_radius 1.5 and drew it 1.2 m off the spawn point."""
    metrics = _replay(dataset_dir, tmp_path, "--spawns", str(spawns_csv))
    assert metrics["rocks_located"] == metrics["rocks_near_spawn"] == 1
    assert metrics["rocks"][0]["spawn_distance"] < 0.5


def test_a_walled_quarter_vetoes_edge_cells_of_a_real_recording(recordings_dir, ground_truth_path):
    """mapping.wall_part_share on the real mnbf9rca recording, the cell law alike: the veto only takes
    cells off the navigable map, and most of those it takes are not floor in map_bw (edge cells
    partly wall), so fidelity rises (94.5 -> 96.1% with the shaded floor at the shipped obstacle_weight;
    the shipped wall_part_share of 0.3 takes it to 97.9%)."""
    truth = load_ground_truth(ground_truth_path, 200) > 0
    recording = read_recording(recordings_dir / "mnbf9rca")
    plain, vetoing = (replay(recording, dataclasses.replace(Config(), mapping=MappingConfig(wall_part_share=share)),
                             progress=False).worldmap for share in (0.0, 0.09))
    before, after = plain.navigable_mask(), vetoing.navigable_mask()
    assert not np.any(after & ~before)
    removed = before & ~after
    assert removed.sum() > 10 and np.count_nonzero(removed & ~truth) > np.count_nonzero(removed & truth)
    assert np.array_equal(navigable_cells(vetoing.image()), after)
