"""rover bench: a real 4-mission matrix through worker processes, its resume, its summary and its errors."""

from __future__ import annotations

import json
import math
import statistics

import cv2
import pytest

from rover import cli
from rover.config import ConfigError, load_config
from rover.sim import bench
from rover.sim.bench import MEASURED_FIELDS, build_matrix, interval95, load_results, run_bench
from rover.sim.dynamics import BodyState, Control
from rover.sim.mission import MissionTracker

MAX_TIME = 8.0  # [s] simulated: short missions, the matrix is about the plumbing


def comparable(reports):
    return sorted(({k: v for k, v in r.items() if k not in MEASURED_FIELDS} for r in reports),
                  key=lambda r: r["key"])


@pytest.fixture(scope="module")
def matrix(tmp_path_factory, ground_truth_path, unity_dir):
    """1 Unity seed and 1 generated world, each with the shipped config and a slower one: 4 missions."""
    slow = tmp_path_factory.mktemp("configs") / "slow.toml"
    slow.write_text("[decision]\nmax_speed = 2.5\n", encoding="utf-8")
    configs = [("shipped", load_config()), (str(slow), load_config(slow))]
    paths = {"map_path": ground_truth_path, "heights_path": unity_dir / "terrain_height_zx_513.npy",
             "spawns_path": unity_dir / "sample_spawn_points_xz.csv"}
    return build_matrix(configs, unity_seeds=1, worlds=1, max_time=MAX_TIME, unity_paths=paths)


@pytest.fixture(scope="module")
def two_worker_run(matrix, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench2")
    return out, run_bench(matrix, out, workers=2, progress=False)


def test_matrix_holds_every_config_on_every_world(matrix):
    assert len(matrix) == 4 and len({spec.key for spec in matrix}) == 4
    assert sorted((s.unity, s.seed, s.world_seed) for s in matrix) == [(False, 1, 1)] * 2 + [(True, 1, 0)] * 2
    assert len({s.config_hash for s in matrix}) == 2


def test_results_do_not_depend_on_the_worker_count(matrix, two_worker_run, tmp_path):
    out, reports = two_worker_run
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(lines) == 4 and {r["key"] for r in lines} == {s.key for s in matrix}
    assert [r["key"] for r in reports] == [s.key for s in matrix]  # matrix order, whatever finished first
    for report in reports:
        assert report["config_hash"] in {s.config_hash for s in matrix}
        assert report["sim_time_s"] >= MAX_TIME and report["frames"] > 100
        assert report["cpu_time_s"] > 0 and report["worker_max_rss_mb"] > 50
    slow = [r for r in reports if r["config"].endswith("slow.toml")]
    assert {r["world"] for r in slow} == {"unity", "generated:1"}
    assert comparable(run_bench(matrix, tmp_path, workers=1, progress=False)) == comparable(reports)


def test_a_rerun_skips_finished_missions_and_redoes_a_cut_line(matrix, two_worker_run, tmp_path):
    out, reports = two_worker_run
    results = tmp_path / "results.jsonl"
    lines = (out / "results.jsonl").read_text().splitlines()
    results.write_text("\n".join(lines[:3]) + "\n" + lines[3][:40], encoding="utf-8")  # interrupted mid-write
    assert len(load_results(results)) == 3
    again = run_bench(matrix, tmp_path, workers=0, progress=False)  # in this process: the pool's reports too
    kept = {json.loads(line)["key"]: json.loads(line) for line in lines[:3]}
    assert [r for r in again if r["key"] in kept] == [kept[r["key"]] for r in again if r["key"] in kept]
    assert comparable(again) == comparable(reports)
    assert len(results.read_text().splitlines()) == 4
    before = results.read_text()
    run_bench(matrix, tmp_path, workers=2, progress=False)  # all done: nothing runs, nothing is appended
    assert results.read_text() == before


def test_summary_tables_and_plot(matrix, two_worker_run):
    out, reports = two_worker_run
    text = (out / "summary.md").read_text()
    for spec in matrix:
        assert f"({spec.config_hash})" in text
    assert text.count("### Unity world: 1 missions") == 2 and text.count("### generated worlds: 1 missions") == 2
    for label in ("mapped %", "fidelity %", "collected", "home rate", "time s", "max stuck s"):
        assert f"| {label} |" in text
    first = reports[0]
    assert f"| unity | 1 | {first['mapped_pct']:.1f} | {first['fidelity_pct']:.1f} |" in text
    image = cv2.imread(str(out / "summary.png"))
    assert image is not None and image.shape[0] > 300 and image.std() > 10
    assert load_config(out / "configs" / f"{matrix[1].config_hash}.toml").decision.max_speed == 2.5


def test_interval_of_the_mean():
    values = [90.0, 92.0, 93.0, 95.0, 91.0]
    low, high = interval95(values, binary=False)
    half = 2.776 * statistics.stdev(values) / math.sqrt(5)
    assert low == pytest.approx(92.2 - half) and high == pytest.approx(92.2 + half)
    assert interval95([1.0], binary=False) is None
    low, high = interval95([1.0] * 10, binary=True)  # Wilson: 10/10 home is not a certainty
    assert high == pytest.approx(1.0) and low == pytest.approx(0.7225, abs=1e-3)
    assert bench.t975(200) == pytest.approx(1.972, abs=1e-3)


@pytest.mark.parametrize("argv, message", [
    (["--unity-seeds", "0", "--worlds", "0"], "nothing to run"),
    (["--unity-seeds", "1", "--map", "/nonexistent/map_bw.png"], "--map: /nonexistent/map_bw.png not found"),
    (["--unity-seeds", "0", "--worlds", "1", "--workers", "-1"], "--workers must not be negative"),
    (["--unity-seeds", "0", "--worlds", "1", "--config", "/nonexistent.toml"], "config file not found"),
])
def test_bad_arguments_name_the_problem(argv, message, tmp_path, caplog):
    assert cli.main(["bench", "--out", str(tmp_path), *argv]) == 2
    assert message in caplog.text
    assert not (tmp_path / "results.jsonl").exists()


def test_two_identical_configs_are_refused(tmp_path):
    same = tmp_path / "same.toml"
    same.write_text("", encoding="utf-8")
    with pytest.raises(ConfigError, match="same configuration"):
        bench.load_named_configs(["shipped", str(same)])


def test_ray_tasks_give_the_process_pool_results(matrix, two_worker_run, tmp_path):
    """A real local Ray (2 CPUs), not a mock: the same 4 missions as Ray tasks."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.cluster_resources()["CPU"] == 2
        reports = run_bench(matrix, tmp_path, ray_address="auto", progress=False)
    finally:
        ray.shutdown()
    assert comparable(reports) == comparable(two_worker_run[1])
    assert {r["config_hash"] for r in reports} == {s.config_hash for s in matrix}


def test_the_tracker_notes_when_the_last_sample_was_collected():
    tracker = MissionTracker(start=(0.0, 0.0))
    for t, collected in ((1.0, 5), (2.0, 6), (3.0, 6)):
        tracker.update({"time": t, "body": BodyState(x=0.0, z=0.0, yaw=0.0), "requested": Control(),
                        "samples_collected": collected, "samples_total": 6})
    assert tracker.all_collected_s == 2.0


def test_real_recordings_are_the_logged_folders_by_name_then_the_udacity_dataset(tmp_path, monkeypatch):
    for name in ("zeta", "Alpha", "beta"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "robot_log.csv").write_text("Path;SteerAngle\n", encoding="utf-8")
    (tmp_path / "no_log").mkdir()
    (tmp_path / "README.md").write_text("not a recording\n", encoding="utf-8")
    monkeypatch.setenv("ROVER_RECORDINGS", str(tmp_path))
    monkeypatch.setenv("ROVER_UDACITY_DATA", str(tmp_path / "udacity"))
    assert bench.real_recordings() == [tmp_path / "Alpha", tmp_path / "beta", tmp_path / "zeta",
                                       tmp_path / "udacity" / "test_dataset"]
    monkeypatch.setenv("ROVER_RECORDINGS", str(tmp_path / "absent"))
    assert bench.real_recordings() == [tmp_path / "udacity" / "test_dataset"]
