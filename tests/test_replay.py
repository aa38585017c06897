"""``rover replay`` on the real Udacity recording and on a deliberately broken one."""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil

import cv2
import pytest

from rover.cli import main
from rover.config import Config
from rover.recording import read_recording
from rover.replay import replay
from rover.supporting_functions import load_ground_truth
from rover.supporting_functions import map_metrics

HEADER = "Path;SteerAngle;Throttle;Brake;Speed;X_Position;Y_Position;Pitch;Yaw;Roll"


def test_replay_of_the_udacity_dataset_beats_the_reference(dataset_dir, ground_truth_path, tmp_path, capsys):
    """Reference (threshold 160, fixed starter warp): 19.0% mapped at 90.9% fidelity."""
    out = tmp_path / "out"
    assert main(["replay", str(dataset_dir), "--ground-truth", str(ground_truth_path), "--out", str(out),
                 "--no-video"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == metrics["frames_used"] == 283 and metrics["frames_skipped"] == 0
    assert 270 <= metrics["frames_mapped"] < 283  # a few frames roll more than max_tilt (3 deg)
    assert metrics["fidelity_pct"] >= 97.0
    assert metrics["mapped_pct"] >= 19.0
    assert metrics["rocks_located"] == 1  # the one sample the recording passes, near spawn point (102.95, 96.36)
    rock, = metrics["rocks"]
    assert abs(rock["x"] - 102.95) < 1.5 and abs(rock["y"] - 96.36) < 1.5 and rock["sightings"] >= 3
    assert metrics["rocks_near_spawn"] is None and rock["spawn_distance"] is None  # no --spawns
    picture = cv2.imread(str(out / "worldmap.png"))
    assert picture.shape == (200, 200, 3)
    assert not list(out.glob("mosaic.*"))
    assert "mapped" in capsys.readouterr().out


def make_broken_recording(dataset_dir, root):
    """CR-only line endings, a corrupt field, a missing image, an unreadable JPEG, a short row."""
    (root / "IMG").mkdir(parents=True)
    sources = sorted((dataset_dir / "IMG").iterdir())[:4]
    for source in sources:
        shutil.copy(source, root / "IMG" / source.name)
    (root / "IMG" / "robocam_broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    good = "{name};0;0;0;0;99.67;85.59;0.1;56.8;0.05"
    rows = [
        good.format(name="IMG/" + sources[0].name),  # csv line 2
        "IMG/{};0;0;0;0;___.01;85.59;0;56.8;0".format(sources[1].name),  # 3: corrupt field
        good.format(name=r"C:\somewhere\IMG\robocam_missing.jpg"),  # 4: image not there
        good.format(name="IMG/robocam_broken.jpg"),  # 5: unreadable JPEG
        "IMG/{};0;0;0".format(sources[2].name),  # 6: too few fields
        good.format(name="/abs/path/IMG/" + sources[3].name),  # 7: absolute path, resolved by name
    ]
    (root / "robot_log.csv").write_bytes(("\r".join([HEADER, *rows]) + "\r").encode())
    return root


def test_broken_rows_are_skipped_and_counted(dataset_dir, tmp_path):
    data = make_broken_recording(dataset_dir, tmp_path / "broken")
    out = tmp_path / "out"
    assert main(["replay", str(data), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 6
    assert metrics["frames_used"] == 2
    assert metrics["frames_skipped"] == 4
    assert metrics["fidelity_pct"] is None and metrics["mapped_pct"] is None
    reasons = {entry["row"]: entry["reason"] for entry in metrics["skipped"]}
    assert sorted(reasons) == [3, 4, 5, 6]
    assert "X_Position" in reasons[3]
    assert "robocam_missing.jpg" in reasons[4]
    assert "unreadable" in reasons[5]
    (written,) = out.glob("mosaic.*")
    assert written.name in ("mosaic.mp4", "mosaic.webm")
    video = cv2.VideoCapture(str(written))
    frames = 0
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames += 1
        assert frame.shape == (480, 960, 3)
    assert frames == 1  # rows 2 and 7 lie 0.2 s apart in recording time: one frame a second of it


def test_folder_without_csv_exits_2_naming_it(tmp_path, caplog):
    (tmp_path / "IMG").mkdir()
    with caplog.at_level(logging.ERROR):
        assert main(["replay", str(tmp_path), "--out", str(tmp_path / "out"), "--no-video"]) == 2
    assert "robot_log.csv" in caplog.text


def test_unreadable_ground_truth_exits_2(dataset_dir, tmp_path, caplog):
    bad = tmp_path / "map.png"
    bad.write_bytes(b"nope")
    with caplog.at_level(logging.ERROR):
        assert main(["replay", str(dataset_dir), "--ground-truth", str(bad), "--out", str(tmp_path / "o"),
                     "--no-video"]) == 2
    assert "map.png" in caplog.text


@pytest.mark.parametrize("toml, key", [("[perception]\nterrain_low = [300, 0, 0]\n", "perception.terrain_low"),
                                       ("[mapping]\nrock_merge_radius = -1.0\n", "mapping.rock_merge_radius")])
def test_bad_config_exits_2_naming_the_key(dataset_dir, tmp_path, caplog, toml, key):
    config = tmp_path / "bad.toml"
    config.write_text(toml)
    with caplog.at_level(logging.ERROR):
        assert main(["replay", str(dataset_dir), "--config", str(config), "--out", str(tmp_path / "o"),
                     "--no-video"]) == 2
    assert key in caplog.text


def test_pose_aware_warp_is_what_lifts_fidelity(dataset_dir, ground_truth_path):
    """The same replay with the fixed warp paints tilted frames into wrong cells (sim-facts §9)."""
    recording = read_recording(dataset_dir)
    truth = load_ground_truth(ground_truth_path, 200)
    shipped = Config()
    fixed = dataclasses.replace(shipped, perception=dataclasses.replace(shipped.perception, pose_aware=False))
    aware = map_metrics(replay(recording, shipped, progress=False).worldmap.image(), truth)
    unaware = map_metrics(replay(recording, fixed, progress=False).worldmap.image(), truth)
    assert aware.fidelity_pct > unaware.fidelity_pct + 5  # 97.4% against 90.0%
    assert unaware.fidelity_pct <= 90.5
