"""rover tune: a real 4-trial Optuna study over 2 short missions, stopped and resumed, and its space checks."""

from __future__ import annotations

import pytest

from rover import cli
from rover.config import ConfigError, load_config
from rover.sim.tune import load_space, mission_score, overlay, parse_space

optuna = pytest.importorskip("optuna")

SPACE = """\
decision.max_speed = {low = 2.0, high = 5.0}
decision.min_new_cells = {low = 5, high = 20}
[mapping]
vote_range = {low = 0.5, high = 8.0, log = true}
"""


def test_a_four_trial_tune_stops_resumes_and_writes_a_config_that_loads(tmp_path, capsys):
    space = tmp_path / "space.toml"
    space.write_text(SPACE, encoding="utf-8")
    argv = ["tune", str(space), "--worlds", "2", "--max-time", "4", "--workers", "0", "--out", str(tmp_path / "t")]
    assert cli.main([*argv, "--trials", "2"]) == 0
    assert cli.main([*argv, "--trials", "4", "--workers", "2"]) == 0  # the same study, two more, in a pool
    study = optuna.load_study(study_name="rover", storage=f"sqlite:///{tmp_path / 't' / 'study.db'}")
    trials = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    assert len(trials) == 4
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 4  # the resumed run drew new points
    for trial in trials:
        reports = trial.user_attrs["reports"]
        assert [(r["world"], r["seed"]) for r in reports] == [("generated:1", 1), ("generated:2", 1)]
        assert trial.value == pytest.approx(sum(mission_score(r) for r in reports) / 2)
        assert (tmp_path / "t" / "trials" / reports[0]["config_hash"] / "results.jsonl").is_file()
    best = load_config(tmp_path / "t" / "best.toml")
    assert best == overlay(load_config(), study.best_trial.params)
    assert 2.0 <= best.decision.max_speed <= 5.0 and 5 <= best.decision.min_new_cells <= 20
    printed = capsys.readouterr().out
    assert f"# trial {study.best_trial.number}: score {study.best_value:.1f} over 2 missions" in printed
    assert "| generated 2 | 1 |" in printed and "| decision.min_new_cells |" in printed


def test_score_ranks_home_then_samples_then_time_map_and_fidelity():
    def report(home=False, collected=5, time=900.0, mapped=90.0, fidelity=90.0):
        return {"all_home": home, "samples_collected": collected, "samples_total": 6, "sim_time_s": time,
                "max_time": 900.0, "mapped_pct": mapped, "fidelity_pct": fidelity}

    best_not_home = report(collected=6, mapped=100.0, fidelity=100.0)
    assert mission_score(report(home=True, collected=6, time=899.0, mapped=0.0, fidelity=0.0)) > \
        mission_score(best_not_home)
    assert mission_score(report(collected=6, mapped=0.0, fidelity=0.0)) > \
        mission_score(report(collected=5, mapped=100.0, fidelity=100.0))
    home = report(home=True, collected=6, time=600.0)
    assert mission_score({**home, "sim_time_s": 500.0}) > mission_score(home)
    assert mission_score({**home, "mapped_pct": 95.0}) > mission_score(home)
    assert mission_score({**home, "fidelity_pct": 95.0}) > mission_score(home)
    assert mission_score(report(time=100.0)) == mission_score(report())  # time counts only once home


@pytest.mark.parametrize("text, message", [
    ("decision.max_sped = {low = 1.0, high = 2.0}", "decision.max_sped: unknown key"),
    ("decison.max_speed = {low = 1.0, high = 2.0}", "unknown section [decison]"),
    ("decision.max_speed = {low = 3.0, high = 2.0}", "low (3.0) must be below high (2.0)"),
    ("decision.max_speed = 3.0", "expected {low = .., high = ..}"),
    ("decision.min_new_cells = {low = 1.5, high = 9}", "needs integer low"),
    ("decision.max_speed = {low = 0.0, high = 2.0, log = true}", "log = true needs low > 0"),
    ("decision.max_speed = {low = 1.0, high = 2.0, stride = 1}", "unknown option 'stride'"),
    ("perception.geometry = {low = 1, high = 2}", "give choices"),
    ("", "names no keys"),
])
def test_bad_spaces_name_the_key(text, message, tmp_path):
    path = tmp_path / "space.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                       .replace("{", r"\{").replace("}", r"\}").replace(".", r"\.")):
        load_space(path)


def test_choices_and_an_impossible_sample():
    (dimension,) = parse_space({"perception": {"geometry": {"choices": ["model", "calibrated"]}}})
    assert dimension.kind == "choice" and dimension.choices == ("model", "calibrated")
    with pytest.raises(ConfigError, match="creep_speed exceeds"):
        overlay(load_config(), {"decision.max_speed": 0.3})
