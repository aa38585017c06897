"""Closed-loop missions: `rover drive` in its own process against the simulator, and the in-process loop."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import cv2
import pytest

from rover.config import ConfigError, load_config
from rover.sim.dynamics import BodyState, Control
from rover.sim.mission import MissionOptions, MissionTracker, run_mission
from rover.video import FPS, FRAME_INTERVAL

REPORT_KEYS = {"world", "seed", "sim_time_s", "wall_time_s", "frames", "mapped_pct", "fidelity_pct",
               "samples_total", "samples_located", "samples_collected", "returned_home",
               "final_distance_to_start_m", "stuck_events", "max_stuck_s", "dropped_commands"}


def test_short_closed_loop_mission_over_the_socket_writes_the_report(tmp_path):
    report = run_mission(MissionOptions(seed=2, world_seed=1, max_time=12.0, out_dir=str(tmp_path),
                                        progress=False, wall_limit=50.0))
    assert REPORT_KEYS <= set(report)
    assert json.loads((tmp_path / "report.json").read_text())["frames"] == report["frames"]
    assert report["world"] == "generated:1" and report["sim_time_s"] >= 12.0
    assert report["samples_total"] == 6 and report["dropped_commands"] == 0
    assert report["mapped_pct"] > 0 and report["fidelity_pct"] > 50
    assert cv2.imread(str(tmp_path / "map.png")) is not None
    assert report["video"] in ("run.mp4", "run.webm")
    video = cv2.VideoCapture(str(tmp_path / report["video"]))
    assert video.isOpened() and video.get(cv2.CAP_PROP_FPS) == FPS
    codec = {"run.mp4": b"avc1", "run.webm": b"VP80"}[report["video"]]  # H.264 or VP8: both play in Chromium
    assert int(video.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little") == codec
    # Real-time-proportional: one frame per FRAME_INTERVAL simulated seconds, from t = 0.
    assert video.get(cv2.CAP_PROP_FRAME_COUNT) == math.floor(report["sim_time_s"] / FRAME_INTERVAL) + 1
    ok, frame = video.read()
    assert ok and frame.shape == (480, 640, 3)
    quarters = [frame[:160, :320], frame[:160, 320:], frame[160:, :320], frame[160:, 320:]]
    assert all(quarter.std() > 10 for quarter in quarters)  # camera, vision, map, text: none left black


@pytest.mark.parametrize("in_process, max_time", [(True, 15.0), (False, 8.0)])
def test_same_seeds_give_the_same_report(tmp_path, in_process, max_time):
    def once(name):
        report = run_mission(MissionOptions(seed=4, world_seed=3, max_time=max_time, out_dir=str(tmp_path / name),
                                            video=False, in_process=in_process, progress=False))
        report.pop("wall_time_s")
        report["options"].pop("out_dir")
        return report

    first = once("a")
    assert first == once("b")
    assert first["final_distance_to_start_m"] > 0.5  # it drove somewhere


def test_in_process_runs_give_the_wire_report(tmp_path):
    def once(in_process):
        report = run_mission(MissionOptions(seed=5, world_seed=2, max_time=8.0, out_dir=str(tmp_path / str(in_process)),
                                            video=False, in_process=in_process, progress=False))
        report.pop("wall_time_s")
        report.pop("options")
        return report

    assert once(True) == once(False)


def test_german_culture_telemetry_is_understood_by_the_controller(tmp_path):
    report = run_mission(MissionOptions(seed=1, world_seed=0, max_time=4.0, out_dir=str(tmp_path), video=False,
                                        in_process=True, progress=False, culture="de"))
    assert report["controller_bad_telemetry"] == 0 and report["dropped_commands"] == 0


def test_unity_world_needs_all_three_files(tmp_path, ground_truth_path):
    with pytest.raises(ConfigError, match="--heights"):
        run_mission(MissionOptions(map_path=str(ground_truth_path), out_dir=str(tmp_path), progress=False))


def frame(t, x, throttle, yaw=0.0, steer=0.0, brake=0.0):
    return {"time": t, "body": BodyState(x=x, z=0.0, yaw=yaw),
            "requested": Control(throttle=throttle, steer=steer, brake=brake)}


def test_stuck_spans_count_time_with_throttle_and_no_progress():
    tracker = MissionTracker(start=(0.0, 0.0))
    t = 0.0
    for _ in range(100):  # 4 s pushing against something
        t += 0.04
        tracker.update(frame(t, 10.0, 0.5))
    for i in range(50):  # driving away: progress resets the span
        t += 0.04
        tracker.update(frame(t, 10.0 + 0.06 * i, 0.5))
    for _ in range(100):  # parked with no throttle: not stuck
        t += 0.04
        tracker.update(frame(t, 13.0, 0.0))
    assert tracker.max_stuck_s == pytest.approx(3.96 + 2 * 0.04)  # until the drive-away passes 0.1 m
    assert tracker.stuck_events == 1


def test_a_wedged_rover_cycling_through_back_ups_and_turns_in_place_is_one_long_stuck_span():
    """Generated world 2 once held the rover 300 s this way; throttle-only counting saw 2.5 s spans."""
    tracker = MissionTracker(start=(0.0, 0.0))
    t = 0.0
    for _ in range(5):
        for _ in range(40):  # backing up, not moving
            t += 0.04
            tracker.update(frame(t, 10.0, -0.6, yaw=77.0))
        for i in range(40):  # turning in place, a degree and a half of headway
            t += 0.04
            tracker.update(frame(t, 10.0, 0.0, yaw=77.0 + 0.04 * i, steer=15.0))
    assert tracker.max_stuck_s == pytest.approx(t - 0.04)  # from the first frame to the last
    for i in range(40):  # a turn in place that makes headway is not stuck
        t += 0.04
        tracker.update(frame(t, 10.0, 0.0, yaw=80.0 + 1.8 * i, steer=15.0))
    for _ in range(100):  # braked for a pickup: holding still on purpose
        t += 0.04
        tracker.update(frame(t, 10.0, 0.0, yaw=150.0, brake=1.0))
    assert tracker.stuck_anchor is None and tracker.stuck_events == 1


def test_a_config_object_reaches_the_drive_process_and_the_report(tmp_path):
    config = load_config()
    config = replace(config, decision=replace(config.decision, max_speed=config.decision.max_speed - 0.5))
    report = run_mission(MissionOptions(seed=1, world_seed=0, max_time=3.0, out_dir=str(tmp_path), video=False,
                                        progress=False, config=config))
    assert report["options"]["config"]["decision"]["max_speed"] == config.decision.max_speed
    assert load_config(tmp_path / "config.toml") == config


def test_rover_mission_refuses_bad_options_by_name(tmp_path):
    for flags, name in ((["--frame-dt", "0"], "--frame-dt"), (["--max-time", "-1"], "--max-time")):
        result = subprocess.run([sys.executable, "-m", "rover.cli", "mission", "--out", str(tmp_path), *flags],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and name in result.stderr


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children", encoding="ascii") as handle:
        return [int(child) for child in handle.read().split()]


def test_sigterm_to_rover_mission_stops_its_rover_drive_child(tmp_path):
    mission = subprocess.Popen([sys.executable, "-m", "rover.cli", "mission", "--world-seed", "1", "--no-video",
                                "--max-time", "900", "--out", str(tmp_path)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        drive_log = tmp_path / "drive.log"
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and "listening" not in (drive_log.read_text() if drive_log.exists() else ""):
            time.sleep(0.1)
        children = _children(mission.pid)
        assert children, "rover mission started no rover drive"
        mission.send_signal(signal.SIGTERM)
        assert mission.wait(timeout=30) != 0
        for child in children:
            assert not os.path.exists(f"/proc/{child}") or open(f"/proc/{child}/stat").read().split()[2] == "Z", \
                f"rover drive child {child} outlived its mission"
    finally:
        if mission.poll() is None:
            mission.kill()
        for child in children:
            if os.path.exists(f"/proc/{child}"):
                os.kill(child, signal.SIGKILL)
