"""The simulator's drive laws against real Unity recordings (rover.sim.compare_dynamics)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rover.recording import read_recording
from rover.sim.compare_dynamics import (CLASSES, dynamics_figures, fit_laws, frame_aligned, frame_time,
                                        interval_samples, load_log, main, rocks_standing, rollout, rollout_errors,
                                        sample_rocks, window_errors, window_lines, windows)
from rover.sim.dynamics import SimParams, reported_speed
from rover.sim.world import unity_world

PARAMS = SimParams()
EVERY = 2  # roll out every 2nd window: the suite stays fast, the figures stay representative
RECORDINGS = ("Chesterfun", "ancabilloni", "hmirzaei", "mnbf9rca", "rimoune")


@pytest.fixture(scope="module")
def world(ground_truth_path, unity_dir):
    """The Unity world the recordings were driven in: the rollouts feel its wall feet's slopes."""
    return unity_world(ground_truth_path, unity_dir / "terrain_height_zx_513.npy",
                       unity_dir / "sample_spawn_points_xz.csv")


@pytest.fixture(scope="module")
def figures(recordings_dir, dataset_dir, world):
    paths = [recordings_dir / name for name in RECORDINGS] + [dataset_dir]
    return {path.name: dynamics_figures(path, PARAMS, every=EVERY, world=world) for path in paths}


def test_frame_time_reads_the_millisecond_timestamp_of_the_image_name():
    assert frame_time("robocam_2018_01_21_18_03_30_807.jpg") - frame_time("robocam_2018_01_21_18_03_30_740.jpg") \
        == pytest.approx(0.067, abs=1e-6)
    with pytest.raises(ValueError):
        frame_time("camera_2018_01_21_18_03_30_807.jpg")


def test_every_row_is_rolled_out_or_counted_with_its_reason(recordings_dir):
    directory = recordings_dir / "ancabilloni"
    log = frame_aligned(load_log(directory))
    found, _, _ = windows(log, PARAMS)
    assert found.skipped["corrupt_row"] == 1  # the header line where the second take was appended
    assert found.skipped["take_boundary"] > 0 and found.skipped["duplicate_timestamp"] > 0
    assert len(found.starts) + sum(found.skipped.values()) == read_recording(directory).rows - 1  # last row: no speed
    assert set(found.classes) <= set(CLASSES)


def test_laws_fitted_from_a_recording_match_the_measured_facts(recordings_dir, world):
    fitted = fit_laws(interval_samples(frame_aligned(load_log(recordings_dir / "hmirzaei")), PARAMS, world), PARAMS)
    assert fitted["drive"]["accel_per_throttle"] == pytest.approx(0.887, abs=0.06)  # sim-facts §10
    assert fitted["drive"]["drag_per_speed"] == pytest.approx(0.068, abs=0.015)
    assert fitted["coasting"]["drag_per_speed"] == pytest.approx(0.058, abs=0.01)
    assert fitted["turn_in_place_rate"]["deg_per_s"] == pytest.approx(45.0, abs=0.5)


def test_drive_laws_follow_unity_within_the_targets_on_every_recording(figures):
    for name, result in figures.items():
        rollout = result["rollout_1s"]
        for kind in ("accelerating", "steering", "turn_in_place"):
            if rollout[kind]["n"] == 0:
                continue
            assert rollout[kind]["speed_err_median"] <= 0.03, (name, kind, rollout[kind])
        for kind in ("accelerating", "coasting", "steering"):
            if rollout[kind]["n"] >= 20:
                assert rollout[kind]["speed_err_p90"] <= 0.14, (name, kind, rollout[kind])
        if rollout["turn_in_place"]["n"] >= 20:  # the target (rimoune 0.175 while the turn let it coast)
            assert rollout["turn_in_place"]["speed_err_p90"] <= 0.10, (name, rollout["turn_in_place"])
        assert rollout["accelerating"]["yaw_err_median_deg"] <= 0.5, name
        if rollout["coasting"]["n"] >= 20:
            assert rollout["coasting"]["speed_err_median"] <= 0.03, name


def test_brake_one_decelerates_within_ten_percent_of_unity(figures):
    measured = {name: r["brake_decel_at_1"] for name, r in figures.items() if r["brake_decel_at_1"]["n"]}
    assert len(measured) >= 2
    for name, brake in measured.items():
        assert brake["sim"] == pytest.approx(brake["real"], rel=0.10), name


def test_braking_and_steering_yaw_stay_at_their_measured_best(figures):
    """Not at the issue's targets (see the README): guards against getting worse."""
    for name, result in figures.items():
        braking = result["rollout_1s"]["braking"]
        if braking["n"] >= 5:  # 0.037-0.086 and 0.11-0.18 with the lagged, locking brakes (0.06-0.10, 0.39 before)
            assert braking["speed_err_median"] <= 0.10, name
            assert braking["speed_err_p90"] <= 0.25, name
        steering = result["rollout_1s"]["steering"]  # 0.08-0.42 with the yaw rate's lag (0.61-0.72 without)
        assert math.isnan(steering["yaw_err_median_deg"]) or steering["yaw_err_median_deg"] <= 0.5, name


def test_rollouts_feel_gravity_where_the_rover_runs_onto_a_wall_foot(recordings_dir, world):
    """rimoune, csv rows 247-251: braking lightly (0.1) at 3.8 m/s it runs onto a wall foot, the Unity heights
    pitching it up to 1.9 deg nose up; the real rover slows more than the drive laws on flat floor say."""
    log = frame_aligned(load_log(recordings_dir / "rimoune"))
    found, steps, flags = windows(log, PARAMS)
    starts = [(start, end) for start, end in zip(found.starts, found.ends) if 247 <= log.row[start] <= 251]
    assert len(starts) == 5

    def errors(params):
        return np.array([reported_speed(rollout(log, start, end, steps, flags[start], params, world), params)
                         - log.speed[end] for start, end in starts])

    with_gravity, without = errors(PARAMS), errors(replace(PARAMS, gravity=0.0))
    assert np.all(np.abs(with_gravity) <= 0.12)  # 0.05-0.11 m/s
    assert np.all(np.abs(with_gravity) < 0.7 * np.abs(without))  # 0.08-0.20 m/s without the pull


def test_each_window_is_listed_by_csv_row_worst_first_with_the_errors_the_table_pools(recordings_dir, world):
    log = frame_aligned(load_log(recordings_dir / "ancabilloni"))
    errors, _ = window_errors(log, PARAMS, world)
    pooled, _ = rollout_errors(log, PARAMS, world)
    braking = [w for w in errors if w.kind == "braking"]
    assert np.array_equal(pooled["braking"][0], [w.speed_err for w in braking])
    assert all(log.row[w.start] == w.row and log.brake[w.start:w.end].max() > 0 for w in braking)
    lines = window_lines(log, errors, "braking")
    assert len(lines) == len(braking) == 50
    listed = [float(line.split("error ")[1].split()[0]) for line in lines]
    assert listed == sorted(listed, key=lambda e: -abs(e))
    worst = max(braking, key=lambda w: abs(w.speed_err))
    commands = "brake " + " ".join(f"{brake:.2f}" for brake in log.brake[worst.start:worst.end])
    assert lines[0].startswith(f"ancabilloni row {worst.row}: ") and commands in lines[0]


def test_the_command_line_lists_one_class_of_windows(recordings_dir, capsys):
    assert main([str(recordings_dir / "Chesterfun"), "--windows", "turn_in_place"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 13 and all(line.startswith("Chesterfun row ") for line in lines)
    with pytest.raises(SystemExit):
        main([str(recordings_dir / "Chesterfun"), "--windows", "parking"])


def test_turning_in_place_on_a_wall_foot_swings_the_centre_of_mass_with_the_ground(recordings_dir, world):
    """rimoune, csv rows 387-391: turning in place on the wall foot it rolled back down from, the origin moves 1 cm
    while Speed (the centre of mass's) runs from +0.1 to -0.2 m/s as the ground under the turning wheels tilts
    the body; the held origin with the pitch-driven centre of mass follows it (0.17-0.20 m/s off when the rover
    coasted through its turn). Rows 393-396 stay 0.16-0.20 off: their swing is larger than the ground's tilt here."""
    log = frame_aligned(load_log(recordings_dir / "rimoune"))
    found, steps, flags = windows(log, PARAMS)
    starts = [(start, end) for start, end, kind in zip(found.starts, found.ends, found.classes)
              if 387 <= log.row[start] <= 391 and kind == "turn_in_place"]
    assert len(starts) == 5
    errors = [reported_speed(rollout(log, start, end, steps, flags[start], PARAMS, world), PARAMS) - log.speed[end]
              for start, end in starts]
    assert np.all(np.abs(errors) <= 0.06), errors


def test_a_pickup_shows_where_a_sample_rock_stood_and_the_wheel_that_meets_it_tilts_the_rover(recordings_dir, world):
    """ancabilloni ends picking up the sample at spawn point 7 (the pose frozen 9 s); before that, at csv rows
    475-477, its front right wheel runs onto the rock: logged pitch -0.67 / -2.08 deg, roll +0.95 / +2.21. The
    rollout from row 463 tilts the same way at row 476 (pitch -0.97, roll +1.30; on the floor alone 0.11, 0.31)."""
    found_rocks = {}
    for name in ("ancabilloni", "Chesterfun", "hmirzaei"):
        found_rocks[name] = sample_rocks(frame_aligned(load_log(recordings_dir / name)), PARAMS, world)
    assert [rock[:2] for _, rock in found_rocks["ancabilloni"]] == [(144.631, 94.533)]  # spawn point 7
    assert [rock[:2] for _, rock in found_rocks["Chesterfun"]] == [(103.774, 192.692)]  # spawn point 10
    assert found_rocks["hmirzaei"] == []
    log = frame_aligned(load_log(recordings_dir / "ancabilloni"))
    found, steps, flags = windows(log, PARAMS)
    start = int(np.flatnonzero(log.row == 463)[0])
    rocks = rocks_standing(found_rocks["ancabilloni"], start)
    assert len(rocks) == 1 and rocks_standing(found_rocks["ancabilloni"], found_rocks["ancabilloni"][0][0]) == ()
    end = int(np.flatnonzero(log.row == 476)[0])
    on_rock = rollout(log, start, end, steps, flags[start], PARAMS, world, rocks)
    level = rollout(log, start, end, steps, flags[start], PARAMS, world)
    assert level.pitch - on_rock.pitch > 0.8 and on_rock.roll - level.roll > 0.8  # 1.1 and 1.0 deg
