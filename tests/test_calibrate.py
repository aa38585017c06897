"""``rover calibrate`` on the Udacity calibration images."""

from __future__ import annotations

import logging
import tomllib

import numpy as np
import pytest

from rover.calibrate import calibrate_grid, propose_rock_thresholds, read_rgb
from rover.cli import main
from rover.config import config_from_dict
from rover.perception import color_thresh

STANDARD = [(14, 140), (301, 140), (200, 96), (118, 96)]


def test_grid_points_within_2px_of_the_standard(calibration_dir):
    grid = calibrate_grid(read_rgb(calibration_dir / "example_grid1.jpg"))
    assert np.abs(np.array(grid.source_points) - np.array(STANDARD)).max() <= 2.0
    assert grid.camera_height == pytest.approx(0.214, abs=0.01)  # sim-facts §1: 0.2136 from the same lines
    assert grid.focal_px == pytest.approx(114.25, rel=0.1)


def test_cli_prints_a_loadable_toml_snippet(calibration_dir, capsys):
    assert main(["calibrate", str(calibration_dir / "example_grid1.jpg"),
                 "--rock", str(calibration_dir / "example_rock1.jpg")]) == 0
    snippet = capsys.readouterr().out
    config = config_from_dict(tomllib.loads(snippet))
    points = np.array(config.perception.source_points)
    assert np.abs(points - np.array(STANDARD)).max() <= 2.0
    assert "camera" in snippet and "focal length" in snippet


def test_proposed_rock_thresholds_find_rocks_and_nothing_else(calibration_dir):
    for source in ("example_rock1.jpg", "example_rock2.jpg"):
        low, high, pixels = propose_rock_thresholds(read_rgb(calibration_dir / source))
        assert pixels > 100
        for rock in ("example_rock1.jpg", "example_rock2.jpg"):
            assert color_thresh(read_rgb(calibration_dir / rock), low, high).sum() > 100
        for grid in ("example_grid1.jpg", "example_grid2.jpg"):
            assert color_thresh(read_rgb(calibration_dir / grid), low, high).sum() == 0


def test_image_without_a_grid_or_rock_exits_2(calibration_dir, tmp_path, caplog):
    with caplog.at_level(logging.ERROR):
        assert main(["calibrate", str(calibration_dir / "example_rock1.jpg")]) == 2  # no grid lines
        assert main(["calibrate", str(calibration_dir / "example_grid1.jpg"),
                     "--rock", str(calibration_dir / "example_grid2.jpg")]) == 2  # no yellow
        missing = tmp_path / "none.jpg"
        assert main(["calibrate", str(missing)]) == 2
    assert "grid line" in caplog.text and "yellow" in caplog.text and "none.jpg" in caplog.text
