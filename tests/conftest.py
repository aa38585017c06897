"""Shared fixtures. The data is found through ROVER_UDACITY_DATA (default ../shared/udacity),
ROVER_UNITY_DATA (default ../shared/unity) and ROVER_RECORDINGS (default ../shared/recordings).

Tests that need it skip with a clear reason when it is missing; with ROVER_REQUIRE_DATA=1
(as .ci/run sets) a missing data set fails them instead, so CI cannot pass on skips.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
UDACITY = Path(os.environ.get("ROVER_UDACITY_DATA", REPO.parent / "shared" / "udacity"))
UNITY = Path(os.environ.get("ROVER_UNITY_DATA", UDACITY.parent / "unity"))
RECORDINGS = Path(os.environ.get("ROVER_RECORDINGS", UDACITY.parent / "recordings"))


def _need(path: Path, what: str) -> Path:
    if not path.exists():
        message = f"{what} not found at {path} (set ROVER_UDACITY_DATA / ROVER_UNITY_DATA / ROVER_RECORDINGS)"
        if os.environ.get("ROVER_REQUIRE_DATA") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def udacity_dir() -> Path:
    return _need(UDACITY, "Udacity data")


@pytest.fixture(scope="session")
def dataset_dir(udacity_dir) -> Path:
    return _need(udacity_dir / "test_dataset", "Udacity test_dataset")


@pytest.fixture(scope="session")
def calibration_dir(udacity_dir) -> Path:
    return _need(udacity_dir / "calibration_images", "Udacity calibration_images")


@pytest.fixture(scope="session")
def ground_truth_path(calibration_dir) -> Path:
    return _need(calibration_dir / "map_bw.png", "ground-truth map_bw.png")


@pytest.fixture(scope="session")
def unity_dir() -> Path:
    return _need(UNITY, "Unity world data")


@pytest.fixture(scope="session")
def recordings_dir() -> Path:
    """The real Unity recordings: one folder each, with robot_log.csv and IMG/."""
    return _need(RECORDINGS, "real Unity recordings")
