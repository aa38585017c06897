"""``rover tune SPACE.toml``: search config keys with Optuna, each trial a ``rover bench`` matrix.

SPACE.toml names config keys and their ranges, as tables or dotted keys::

    decision.max_speed = {low = 2.0, high = 5.0}          # a float field: uniform in [low, high]
    decision.min_new_cells = {low = 5, high = 20}         # an int field: integers in [low, high]
    mapping.vote_range = {low = 0.5, high = 8.0, log = true}
    decision.turn_slowdown = {low = 0.2, high = 0.7, step = 0.05}
    perception.geometry = {choices = ["model", "calibrated"]}

Each trial overlays its values on the base config (``--config``, else the shipped one) and runs
the bench matrix (``--unity-seeds``, ``--worlds``, ``--max-time``) into ``OUT/trials/HASH/``;
the study (TPE sampler, maximising :func:`mission_score`'s mean) lives in ``--storage``, by
default the SQLite file ``OUT/study.db``, so a stopped tune resumes where it stopped and several
machines can share one study through an RDB URL. A trial's mission reports are kept both in its
directory and in the study (user attribute ``reports``). At the end the best trial's table is
printed and its whole config written to ``OUT/best.toml``, checked through ``load_config``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import statistics
import sys
import time
import tomllib
import typing
import warnings
from pathlib import Path

from rover.config import Config, ConfigError, config_from_dict, config_to_toml, load_config
from rover.sim.bench import (add_unity_file_arguments, build_matrix, config_hash, run_bench, summary_markdown,
                             unity_file_paths, worker_pool)

log = logging.getLogger(__name__)

# Mission score weights. Home and samples rank strictly first: one sample (400) is worth more than
# the whole range of time, mapped and fidelity together (350), and coming home with all of them
# (5000) more than every sample. Then time, mapped and fidelity are weighted 200 : 100 : 50 over
# their whole ranges (at a 900 s budget, 4.5 s sooner is worth about one mapped percent).
HOME_POINTS = 5000.0  # all samples collected and stopped at home
SAMPLE_POINTS = 400.0  # per sample collected
TIME_POINTS = 200.0  # times the share of the time budget left unused (only when all home)
MAPPED_POINTS = 1.0  # per mapped percent (0..100)
FIDELITY_POINTS = 0.5  # per fidelity percent (0..100)


def mission_score(report: dict) -> float:
    """One mission's score; a trial's score is the mean over its missions (see the weights above).

    5000 if every sample was collected and the rover came home, plus 400 per sample collected,
    plus 200 x the share of ``max_time`` left when it was home (0 otherwise), plus the mapped
    percent, plus half the fidelity percent.
    """
    home = bool(report["all_home"])
    left = max(0.0, 1.0 - report["sim_time_s"] / report["max_time"]) if home else 0.0
    return (HOME_POINTS * home + SAMPLE_POINTS * report["samples_collected"] + TIME_POINTS * left
            + MAPPED_POINTS * report["mapped_pct"] + FIDELITY_POINTS * report["fidelity_pct"])


@dataclasses.dataclass(frozen=True)
class Dimension:
    """One searched key: ``section.name`` with a numeric range or a list of choices."""

    key: str
    kind: str  # "float", "int" or "choice"
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple = ()

    def suggest(self, trial):
        if self.kind == "choice":
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.kind == "int":
            return trial.suggest_int(self.key, int(self.low), int(self.high), step=int(self.step or 1), log=self.log)
        return trial.suggest_float(self.key, self.low, self.high, step=self.step, log=self.log)


def _field_type(key: str):
    section, _, name = key.partition(".")
    sections = typing.get_type_hints(Config)
    if section not in sections:
        raise ConfigError(f"{key}: unknown section [{section}] (known: {', '.join(sections)})")
    hints = typing.get_type_hints(sections[section])
    if name not in hints:
        raise ConfigError(f"{key}: unknown key (known in [{section}]: {', '.join(sorted(hints))})")
    return hints[name]


def parse_space(data: dict) -> list[Dimension]:
    """The searched keys from a parsed SPACE.toml; every problem is a ConfigError naming the key."""
    dimensions = []
    for section, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: expected a table of keys, got {table!r}")
        for name, spec in table.items():
            key = f"{section}.{name}"
            hint = _field_type(key)
            if not isinstance(spec, dict):
                raise ConfigError(f"{key}: expected {{low = .., high = ..}} or {{choices = [..]}}, got {spec!r}")
            unknown = sorted(set(spec) - {"low", "high", "log", "step", "choices"})
            if unknown:
                raise ConfigError(f"{key}: unknown option {unknown[0]!r} (low, high, log, step, choices)")
            if "choices" in spec:
                choices = spec["choices"]
                if not isinstance(choices, list) or not choices or set(spec) != {"choices"}:
                    raise ConfigError(f"{key}: choices must be a non-empty list, alone")
                dimensions.append(Dimension(key, "choice", choices=tuple(choices)))
                continue
            if hint not in (int, float):
                raise ConfigError(f"{key}: a range needs a number field; give choices = [...] instead")
            if not {"low", "high"} <= set(spec):
                raise ConfigError(f"{key}: needs low and high")
            low, high, step = spec["low"], spec["high"], spec.get("step")
            for label, value in (("low", low), ("high", high), ("step", step)):
                if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                    raise ConfigError(f"{key}: {label} must be a number, got {value!r}")
                if hint is int and value is not None and not isinstance(value, int):
                    raise ConfigError(f"{key}: an integer field needs integer {label}, got {value!r}")
            if not low < high:
                raise ConfigError(f"{key}: low ({low}) must be below high ({high})")
            if not isinstance(spec.get("log", False), bool) or (spec.get("log") and (low <= 0 or step)):
                raise ConfigError(f"{key}: log = true needs low > 0 and no step")
            if step is not None and step <= 0:
                raise ConfigError(f"{key}: step must be positive")
            dimensions.append(Dimension(key, "int" if hint is int else "float", float(low) if hint is float else low,
                                        float(high) if hint is float else high, bool(spec.get("log", False)), step))
    if not dimensions:
        raise ConfigError("the space names no keys")
    return dimensions


def load_space(path: str | Path) -> list[Dimension]:
    path = Path(path)
    try:
        return parse_space(tomllib.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError:
        raise ConfigError(f"{path}: space file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def overlay(base: Config, values: dict) -> Config:
    """``base`` with ``{"section.name": value}`` applied, checked by the config's own rules."""
    data: dict = {}
    for key, value in values.items():
        section, _, name = key.partition(".")
        data.setdefault(section, {})[name] = value
    merged = {section.name: dataclasses.asdict(getattr(base, section.name)) for section in dataclasses.fields(base)}
    for section, table in data.items():
        merged[section].update(table)
    return config_from_dict(merged)


def storage_for(url: str | None, out: Path):
    """An Optuna storage with heartbeats, so a trial whose process died is run again by the next tune."""
    import optuna

    from sqlalchemy.exc import OperationalError

    url = url or f"sqlite:///{(out / 'study.db').resolve()}"
    for attempt in range(5):  # machines starting at once on a new database race to create its tables
        try:
            return optuna.storages.RDBStorage(
                url, heartbeat_interval=30, grace_period=90,
                heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=2))
        except OperationalError:
            if attempt == 4:
                raise
            time.sleep(1.0 + attempt)


def trial_table(trial) -> str:
    """The trial's score, values and missions (the bench summary of its reports), as printed for the best."""
    reports = trial.user_attrs["reports"]
    lines = [f"# trial {trial.number}: score {trial.value:.1f} over {len(reports)} missions", "",
             "| key | value |", "|---|---|"]
    lines += [f"| {key} | {value:.6g} |" if isinstance(value, float) else f"| {key} | {value} |"
              for key, value in sorted(trial.params.items())]
    return "\n".join(lines) + "\n\n" + summary_markdown(reports).split("\n", 2)[2]


def tune(space: list[Dimension], base: Config, out: str | Path, trials: int, unity_seeds: int = 0, worlds: int = 2,
         max_time: float = 900.0, workers: int = 1, storage: str | None = None, study_name: str = "rover",
         unity_paths: dict | None = None, sampler_seed: int | None = 0, ray_address: str | None = None,
         progress: bool = True):
    """Run the study until it holds ``trials`` finished trials (from any machine); returns the study."""
    try:
        import optuna
    except ImportError:
        raise ConfigError("rover tune needs Optuna: pip install 'rover[tune]'") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    build_matrix([("base", base)], unity_seeds, worlds, max_time, unity_paths=unity_paths)  # checks the matrix
    setup = json.loads(json.dumps({"space": [dataclasses.asdict(d) for d in space], "unity_seeds": unity_seeds,
                                   "worlds": worlds, "max_time": max_time, "base_config": config_hash(base)}))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # heartbeats: stable in use
    study = optuna.create_study(study_name=study_name, storage=storage_for(storage, out), direction="maximize",
                                load_if_exists=True)
    # Seeded by the trials already there: a fresh study is reproducible, a resumed one draws new points.
    offset = len(study.get_trials(deepcopy=False))
    study.sampler = optuna.samplers.TPESampler(seed=None if sampler_seed is None else sampler_seed + offset)
    known = study.user_attrs.get("setup")
    if known is None:
        study.set_user_attr("setup", setup)
    elif known != setup:
        raise ConfigError(f"study {study_name!r} was started with another space, seeds, budget or base config; "
                          "name a new --study or --out")
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    requeued = set(study.user_attrs.get("requeued", []))  # trials stopped by Ctrl-C run again, once
    for stopped in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,)):
        if stopped.user_attrs.get("interrupted") and stopped.number not in requeued:
            study.enqueue_trial(stopped.params, user_attrs={"resumes": stopped.number})
            requeued.add(stopped.number)
            study.set_user_attr("requeued", sorted(requeued))

    def objective(trial) -> float:
        values = {d.key: d.suggest(trial) for d in space}
        try:
            config = overlay(base, values)
        except ConfigError as exc:  # e.g. creep_speed above the sampled max_speed: not a config at all
            trial.set_user_attr("invalid", str(exc))
            raise optuna.TrialPruned(str(exc)) from None
        chash = config_hash(config)
        trial_dir = out / "trials" / chash  # by config, so a retried or repeated trial resumes its missions
        trial.set_user_attr("dir", str(trial_dir))
        specs = build_matrix([(f"trial {trial.number}", config)], unity_seeds, worlds, max_time,
                             unity_paths=unity_paths)
        try:
            reports = run_bench(specs, trial_dir, workers=workers, ray_address=ray_address, progress=progress,
                                plot=False, pool=pool)
        except KeyboardInterrupt:
            trial.set_user_attr("interrupted", True)
            raise
        trial.set_user_attr("reports", reports)
        score = statistics.fmean(mission_score(r) for r in reports)
        log.info("trial %d: score %.1f (%s)", trial.number, score,
                 ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in values.items()))
        return score

    remaining = trials - len(study.get_trials(deepcopy=False, states=finished))
    if remaining > 0:
        # One pool for the whole tune: its workers keep their worlds cached from trial to trial.
        pool = worker_pool(workers) if workers and not ray_address else None
        try:
            study.optimize(objective, n_trials=remaining, catch=(RuntimeError,),
                           callbacks=[optuna.study.MaxTrialsCallback(trials, states=finished)])
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
    return study


def write_best(study, base: Config, path: Path) -> Config:
    """The best trial's whole config as TOML; loaded back through load_config to prove it loads."""
    best = study.best_trial
    config = overlay(base, best.params)
    tuned = ", ".join(sorted(best.params))
    path.write_text(f"# rover tune: study {study.study_name!r}, trial {best.number}, score {best.value:.1f}\n"
                    f"# tuned: {tuned}\n{config_to_toml(config)}", encoding="utf-8")
    if load_config(path) != config:
        raise RuntimeError(f"{path} does not load back to the best trial's config")
    return config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("space", metavar="SPACE.toml", help="config keys and their ranges (see rover/sim/tune.py)")
    parser.add_argument("--trials", type=int, default=50, help="finished trials the study should hold (default 50)")
    parser.add_argument("--unity-seeds", type=int, default=0, metavar="N", help="Unity world seeds 1..N per trial")
    parser.add_argument("--worlds", type=int, default=4, metavar="N", help="generated worlds 1..N per trial")
    parser.add_argument("--max-time", type=float, default=900.0, metavar="S", help="simulated seconds per mission")
    parser.add_argument("--config", metavar="FILE", help="base config the trials overlay (default: shipped)")
    add_unity_file_arguments(parser)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="worker processes for a trial's missions (0: in this process)")
    parser.add_argument("--ray", metavar="ADDRESS", help="run each trial's missions as Ray tasks (as rover bench --ray)")
    parser.add_argument("--storage", metavar="URL",
                        help="Optuna storage (default sqlite:///OUT/study.db); an RDB URL such as "
                             "postgresql://user:pass@host/db lets many machines share the study")
    parser.add_argument("--study", default="rover", help="study name in the storage (default: rover)")
    parser.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    parser.add_argument("--out", default="tune_out", metavar="DIR", help="trials/, study.db, best.toml go here")


def run(args: argparse.Namespace) -> int:
    if args.trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {args.trials}")
    if args.workers < 0:
        raise ConfigError(f"--workers must not be negative, got {args.workers}")
    space = load_space(args.space)
    base = load_config(args.config)
    study = tune(space, base, args.out, args.trials, args.unity_seeds, args.worlds, args.max_time, args.workers,
                 args.storage, args.study, unity_file_paths(args), args.seed, args.ray)
    try:
        best = study.best_trial
    except ValueError:
        log.error("no trial finished with a score (see the log above)")
        return 1
    best_path = Path(args.out) / "best.toml"
    write_best(study, base, best_path)
    sys.stdout.write(trial_table(best))
    log.info("best config (trial %d) written to %s", best.number, best_path)
    return 0
