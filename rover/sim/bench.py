"""``rover bench``: a matrix of missions (configs x Unity seeds x generated worlds), in parallel, summarised.

Missions are chaotic: one seed flips from 6/6 to 5/6 on a small change, so a config is judged
over many. The matrix is every ``--config`` against Unity seeds 1..N on the Unity world and
against generated worlds 1..M (rover seed 1, as ``benchmarks/missions.py`` always ran them). Each
mission is :func:`rover.sim.mission.run_mission` in process (no sockets, no video), in a worker
process of a pool or as a Ray task (``--ray``). A mission's report depends on its world, seed
and config only, so the results do not depend on the worker count or on where a mission ran.

``OUT/results.jsonl`` gets one line per finished mission (its report plus the mission's key,
config hash, seed and world seed), appended as missions finish, so an interrupted bench resumes:
a rerun skips the keys already there. ``OUT/summary.md`` and ``OUT/summary.png`` are written from
all the matrix's lines at the end; ``OUT/configs/HASH.toml`` holds each config as run on the Unity
world, ``HASH-generated.toml`` as run on generated worlds.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import multiprocessing
import os
import resource
import statistics
import tempfile
import time
import tomllib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from rover.config import Config, ConfigError, config_from_dict, config_to_toml, load_config

log = logging.getLogger(__name__)

GENERATED_ROVER_SEED = 1  # rover yaw and sample selection on generated worlds (their layout varies instead)
MEASURED_FIELDS = ("wall_time_s", "cpu_time_s", "worker_max_rss_mb")  # vary run to run; all else is reproducible
SHIPPED = "shipped"  # --config name of the shipped defaults


def _data_roots() -> tuple[Path, Path, Path]:
    """(udacity, unity, recordings): ROVER_UDACITY_DATA, ROVER_UNITY_DATA and ROVER_RECORDINGS, else
    ../shared/{udacity,unity,recordings} beside the repository, as the tests find them."""
    repo = Path(__file__).resolve().parents[2]
    udacity = Path(os.environ.get("ROVER_UDACITY_DATA", repo.parent / "shared" / "udacity"))
    unity = Path(os.environ.get("ROVER_UNITY_DATA", udacity.parent / "unity"))
    return udacity, unity, Path(os.environ.get("ROVER_RECORDINGS", udacity.parent / "recordings"))


def data_defaults() -> dict[str, Path]:
    """Where the Unity world files are unless --map/--heights/--spawns say otherwise."""
    udacity, unity, _ = _data_roots()
    return {"map_path": udacity / "calibration_images" / "map_bw.png",
            "heights_path": unity / "terrain_height_zx_513.npy",
            "spawns_path": unity / "sample_spawn_points_xz.csv"}


def recording_folders() -> list[Path]:
    """Every folder of the recordings root (ROVER_RECORDINGS, else ../shared/recordings) that holds a
    robot_log.csv, by name (case aside)."""
    root = _data_roots()[2]
    return sorted((p for p in root.iterdir() if (p / "robot_log.csv").is_file()),
                  key=lambda p: p.name.lower()) if root.is_dir() else []


def real_recordings() -> list[Path]:
    """The real Unity recordings the benchmarks measure against by default: :func:`recording_folders`,
    then the Udacity test_dataset."""
    return recording_folders() + [_data_roots()[0] / "test_dataset"]


def config_hash(config: Config) -> str:
    """Short content hash of a configuration (of its full TOML rendering, so equal configs hash equal)."""
    return hashlib.sha256(config_to_toml(config).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class MissionSpec:
    """One mission of the matrix: plain, picklable data, the same for a pool worker and a Ray task."""

    config_name: str  # the --config argument as given, for the tables
    config_hash: str  # hash of that config, before per-world overrides
    config_toml: str  # the effective config the mission runs
    seed: int
    world_seed: int  # generated world layout; 0 with the Unity world
    unity: bool
    max_time: float
    frame_dt: float
    map_path: str | None = None
    heights_path: str | None = None
    spawns_path: str | None = None

    @property
    def key(self) -> str:
        """Identity for resuming: everything the report depends on (not where the world files lie)."""
        identity = {"config": self.config_toml, "seed": self.seed, "world_seed": self.world_seed,
                    "unity": self.unity, "max_time": self.max_time, "frame_dt": self.frame_dt}
        return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def build_matrix(configs: list[tuple[str, Config]], unity_seeds: int, worlds: int, max_time: float,
                 frame_dt: float = 0.04, unity_paths: dict | None = None,
                 generated_return_by: float | None = None) -> list[MissionSpec]:
    """Missions in world-major order (a worker's world cache then serves consecutive missions).

    ``generated_return_by`` sets decision.return_by on generated worlds, which have no time
    target (``benchmarks/missions.py`` uses 780 s); None keeps each config's own.
    """
    if unity_seeds < 0 or worlds < 0:
        raise ConfigError("--unity-seeds and --worlds must not be negative")
    if unity_seeds == 0 and worlds == 0:
        raise ConfigError("nothing to run: --unity-seeds and --worlds are both 0")
    if max_time <= 0:
        raise ConfigError(f"--max-time must be positive, got {max_time}")
    if unity_seeds and not unity_paths:
        raise ConfigError("Unity seeds need the Unity world files (--map, --heights, --spawns)")
    paths = {k: str(Path(v).resolve()) for k, v in (unity_paths or {}).items()}
    for flag, path in zip(("--map", "--heights", "--spawns"), paths.values()):
        if unity_seeds and not Path(path).is_file():
            raise ConfigError(f"{flag}: {path} not found (set ROVER_UDACITY_DATA / ROVER_UNITY_DATA or pass {flag})")
    specs = []
    worlds_plan = [(True, seed, 0) for seed in range(1, unity_seeds + 1)]
    worlds_plan += [(False, GENERATED_ROVER_SEED, world_seed) for world_seed in range(1, worlds + 1)]
    for unity, seed, world_seed in worlds_plan:
        for name, config in configs:
            effective = config
            if not unity and generated_return_by:
                decision = replace(config.decision, return_by=generated_return_by,
                                   give_up_by=max(config.decision.give_up_by, generated_return_by))
                effective = replace(config, decision=decision)
            specs.append(MissionSpec(config_name=name, config_hash=config_hash(config),
                                     config_toml=config_to_toml(effective), seed=seed, world_seed=world_seed,
                                     unity=unity, max_time=max_time, frame_dt=frame_dt,
                                     **(paths if unity else {})))
    return specs


def run_spec(spec: MissionSpec) -> dict:
    """Run one mission; its report without the options, plus the spec's identity and its cost here."""
    from rover.sim.mission import MissionOptions, run_mission

    cpu_start = time.process_time()
    config = config_from_dict(tomllib.loads(spec.config_toml))
    with tempfile.TemporaryDirectory(prefix="rover-bench-") as scratch:
        report = run_mission(MissionOptions(
            seed=spec.seed, world_seed=spec.world_seed, map_path=spec.map_path, heights_path=spec.heights_path,
            spawns_path=spec.spawns_path, config=config, out_dir=scratch, video=False, max_time=spec.max_time,
            frame_dt=spec.frame_dt, in_process=True, progress=False))
    report.pop("options")
    report.update(key=spec.key, config=spec.config_name, config_hash=spec.config_hash, world_seed=spec.world_seed,
                  max_time=spec.max_time, cpu_time_s=round(time.process_time() - cpu_start, 3),
                  worker_max_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1))
    return report


def run_here(specs: list[MissionSpec]) -> Iterator[dict | Exception]:
    """Missions one after another in this process (``workers=0``): no pool start-up, and worlds stay
    cached between calls, which suits many small matrices such as a tune's trials."""
    for spec in specs:
        try:
            yield run_spec(spec)
        except Exception as exc:  # as a pool reports a worker's exception: logged, the rest go on
            yield exc


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of fresh (spawned) worker processes; keep one open across calls to keep their worlds cached."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def run_pool(specs: list[MissionSpec], workers: int, pool: ProcessPoolExecutor | None = None
             ) -> Iterator[dict | Exception]:
    """Missions in ``pool``, else in a pool of their own; reports in the order they finish."""
    own = pool is None
    pool = worker_pool(max(1, min(workers, len(specs)))) if own else pool
    futures = [pool.submit(run_spec, spec) for spec in specs]
    try:
        for future in as_completed(futures):
            yield future.exception() or future.result()
    finally:
        for future in futures:
            future.cancel()
        if own:
            pool.shutdown()


def run_ray(specs: list[MissionSpec], address: str, local_cpus: int | None = None) -> Iterator[dict | Exception]:
    """Missions as Ray tasks (one CPU each) on the cluster at ``address`` (``local``: a Ray started
    here with ``local_cpus`` CPUs), or on the Ray this process already started; reports in the
    order they finish. Every node needs rover installed and the Unity world files at the same path."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'rover[ray]'") from None
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=local_cpus, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    task = ray.remote(num_cpus=1)(run_spec)
    pending = [task.remote(spec) for spec in specs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield ray.get(done[0])
            except Exception as exc:  # a mission that raised (ray wraps it): reported, the rest go on
                yield exc
    finally:
        for ref in pending:
            ray.cancel(ref)


def load_results(path: Path) -> dict[str, dict]:
    """Finished missions by key. A line cut short by an interrupt is dropped, and the file rewritten
    without it so the next append starts on a fresh line."""
    if not path.exists():
        return {}
    done, good, bad = {}, [], 0
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            report = json.loads(line)
            done[report["key"]] = report
            good.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            bad += 1
    if bad:
        log.warning("%s: %d unreadable line(s) dropped; those missions run again", path, bad)
        path.write_text("".join(f"{line}\n" for line in good), encoding="utf-8")
    return done


def run_bench(specs: list[MissionSpec], out_dir: str | Path, workers: int = 1, ray_address: str | None = None,
              progress: bool = True, plot: bool = True, pool: ProcessPoolExecutor | None = None) -> list[dict]:
    """Run the matrix's missions not yet in ``OUT/results.jsonl``, then write the summary.

    ``workers``: processes in the pool (``pool``, an open :func:`worker_pool`, else one of its
    own); 0 runs the missions in this process. ``ray_address`` instead sends them to Ray (see
    :func:`run_ray`). ``plot=False`` skips summary.png.

    Returns the reports of the whole matrix in matrix order. Raises RuntimeError when a mission
    failed (after the others ran and were written, so a rerun retries just the failed ones).
    """
    out = Path(out_dir)
    (out / "configs").mkdir(parents=True, exist_ok=True)
    for spec in specs:  # the effective configs, for `rover drive --config` and for the record
        name = f"{spec.config_hash}{'' if spec.unity else '-generated'}.toml"
        (out / "configs" / name).write_text(f"# {spec.config_name}\n{spec.config_toml}", encoding="utf-8")
    results_path = out / "results.jsonl"
    done = load_results(results_path)
    todo = [spec for spec in specs if spec.key not in done]
    if len(todo) < len(specs):
        log.info("%d of %d missions already in %s; running the other %d", len(specs) - len(todo), len(specs),
                 results_path, len(todo))
    failures = []
    if todo:
        if ray_address:
            runner = run_ray(todo, ray_address, local_cpus=workers or None)
        else:
            runner = run_pool(todo, workers, pool) if workers else run_here(todo)
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="mission", disable=not progress)
        with results_path.open("a", encoding="utf-8") as results, bar:
            for outcome in runner:
                bar.update(1)
                if isinstance(outcome, Exception):
                    log.error("a mission failed: %s", outcome)
                    failures.append(outcome)
                    continue
                results.write(json.dumps(outcome) + "\n")
                results.flush()
                done[outcome["key"]] = outcome
                bar.set_postfix_str(f"{outcome['world']} seed {outcome['seed']}: {outcome['mapped_pct']:.0f}% "
                                    f"{outcome['samples_collected']}/{outcome['samples_total']}")
    reports = [done[spec.key] for spec in specs if spec.key in done]
    if reports:
        (out / "summary.md").write_text(summary_markdown(reports), encoding="utf-8")
        if plot:
            summary_plot(reports, out / "summary.png")
    if failures:
        raise RuntimeError(f"{len(failures)} mission(s) failed (first: {failures[0]}); rerun to retry them")
    return reports


# -- summary ---------------------------------------------------------------------------------------------
# (report field, label, the worse end). Booleans count as 0/1: their mean is a rate.
SUMMARY_METRICS = (("mapped_pct", "mapped %", min), ("fidelity_pct", "fidelity %", min),
                   ("samples_collected", "collected", min), ("returned_home", "home rate", min),
                   ("sim_time_s", "time s", max), ("max_stuck_s", "max stuck s", max))
# Student's t, two-sided 95%, for 1..30 degrees of freedom; beyond, a Cornish-Fisher expansion.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)
_Z975 = 1.959964


def t975(dof: int) -> float:
    if dof <= len(_T975):
        return _T975[dof - 1]
    z = _Z975
    return z + (z ** 3 + z) / (4 * dof) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * dof ** 2)


def interval95(values: list[float], binary: bool) -> tuple[float, float] | None:
    """95% interval of the mean: Wilson's for a rate, Student's t otherwise; None below 2 missions."""
    n = len(values)
    if n < 2:
        return None
    mean = statistics.fmean(values)
    if binary:
        z = _Z975
        centre = (mean + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(mean * (1 - mean) / n + z * z / (4 * n * n))
        return max(0.0, centre - half), min(1.0, centre + half)
    half = t975(n - 1) * statistics.stdev(values) / math.sqrt(n)
    return mean - half, mean + half


def summary_rows(reports: list[dict]) -> list[tuple[str, str, str, str, str]]:
    """(metric, mean, worst, spread, 95% interval) for one group of missions."""
    rows = []
    for field, label, worse in SUMMARY_METRICS:
        values = [float(r[field]) for r in reports]
        binary = isinstance(reports[0][field], bool)
        interval = interval95(values, binary)
        spread = "–" if binary or len(values) < 2 else \
            f"sd {statistics.stdev(values):.2f}, {min(values):.1f}–{max(values):.1f}"
        rows.append((label, f"{statistics.fmean(values):.2f}", f"{worse(values):.1f}", spread,
                     f"{interval[0]:.2f}–{interval[1]:.2f}" if interval else "–"))
    return rows


def _world_label(report: dict) -> str:
    return "unity" if report["world"] == "unity" else f"generated {report['world_seed']}"


def summary_markdown(reports: list[dict]) -> str:
    """Per config and per kind of world (Unity, generated): the statistics, then every mission."""
    lines = ["# rover bench summary", ""]
    for chash in dict.fromkeys(r["config_hash"] for r in reports):
        group = [r for r in reports if r["config_hash"] == chash]
        lines += [f"## config {group[0]['config']} ({chash})", ""]
        for kind, members in (("Unity world", [r for r in group if r["world"] == "unity"]),
                              ("generated worlds", [r for r in group if r["world"] != "unity"])):
            if not members:
                continue
            budget = ", ".join(f"{t:g}" for t in sorted({r["max_time"] for r in members}))
            lines += [f"### {kind}: {len(members)} missions, max {budget} s simulated each", "",
                      "| metric | mean | worst | spread | 95% interval of the mean |", "|---|---|---|---|---|"]
            lines += [f"| {' | '.join(row)} |" for row in summary_rows(members)]
            lines.append("")
        lines += ["| world | seed | mapped % | fidelity % | collected | home | time s | 6/6 at s | max stuck s |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in group:
            at = "–" if r.get("all_collected_s") is None else f"{r['all_collected_s']:.0f}"
            lines.append(f"| {_world_label(r)} | {r['seed']} | {r['mapped_pct']:.1f} | {r['fidelity_pct']:.1f} | "
                         f"{r['samples_collected']}/{r['samples_total']} | {'yes' if r['returned_home'] else 'no'} | "
                         f"{r['sim_time_s']:.0f} | {at} | {r['max_stuck_s']:.1f} |")
        lines.append("")
    cpu = [r["cpu_time_s"] for r in reports if "cpu_time_s" in r]
    rss = [r["worker_max_rss_mb"] for r in reports if "worker_max_rss_mb" in r]
    if cpu:
        lines.append(f"Cost per mission: {statistics.fmean(cpu):.1f} CPU-s mean ({min(cpu):.1f}–{max(cpu):.1f}); "
                     f"worker peak memory {max(rss):.0f} MB.")
    return "\n".join(lines) + "\n"


def summary_plot(reports: list[dict], path: Path) -> None:
    """Mapped against fidelity per mission, coloured by config (circles Unity, triangles generated);
    beside it the share of each config's missions with every sample collected by each moment."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, (scatter, ecdf) = plt.subplots(1, 2, figsize=(11, 4.5))
    configs = list(dict.fromkeys((r["config_hash"], r["config"]) for r in reports))
    for index, (chash, name) in enumerate(configs):
        colour = f"C{index % 10}"
        group = [r for r in reports if r["config_hash"] == chash]
        for unity, marker in ((True, "o"), (False, "^")):
            members = [r for r in group if (r["world"] == "unity") == unity]
            if members:
                scatter.scatter([r["mapped_pct"] for r in members], [r["fidelity_pct"] for r in members],
                                c=colour, marker=marker, alpha=0.8,
                                label=f"{name} ({'Unity' if unity else 'generated'})")
        times = sorted(r["all_collected_s"] for r in group if r.get("all_collected_s") is not None)
        horizon = max(r["max_time"] for r in group)
        steps = [0.0] + times + [horizon]
        shares = [0.0] + [(i + 1) / len(group) for i in range(len(times))] + [len(times) / len(group)]
        ecdf.step(steps, shares, where="post", color=colour, label=f"{name} ({len(times)}/{len(group)})")
    scatter.set(xlabel="mapped %", ylabel="fidelity %", title="per mission")
    scatter.grid(alpha=0.3)
    scatter.legend(fontsize=7)
    ecdf.set(xlabel="simulated time s", ylabel="share of missions", ylim=(0, 1.02), title="all samples collected by")
    ecdf.grid(alpha=0.3)
    ecdf.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


# -- command line ----------------------------------------------------------------------------------------
def load_named_configs(names: list[str] | None) -> list[tuple[str, Config]]:
    """Each --config file (or ``shipped``, the defaults), loaded and checked before any mission runs."""
    configs = []
    for name in names or [SHIPPED]:
        configs.append((name, load_config(None if name == SHIPPED else name)))
    hashes = [config_hash(c) for _, c in configs]
    if len(set(hashes)) < len(hashes):
        raise ConfigError("two --config files give the same configuration; name each once")
    return configs


def add_unity_file_arguments(parser: argparse.ArgumentParser) -> None:
    """--map, --heights, --spawns with the defaults of :func:`data_defaults` (``rover bench`` and ``rover tune``)."""
    defaults = data_defaults()
    parser.add_argument("--map", dest="map_path", metavar="PNG", default=str(defaults["map_path"]),
                        help="Unity world: ground-truth map_bw.png (default: %(default)s)")
    parser.add_argument("--heights", dest="heights_path", metavar="NPY", default=str(defaults["heights_path"]),
                        help="Unity world: terrain heights [z][x] (default: %(default)s)")
    parser.add_argument("--spawns", dest="spawns_path", metavar="CSV", default=str(defaults["spawns_path"]),
                        help="Unity world: sample spawn points (default: %(default)s)")


def unity_file_paths(args: argparse.Namespace) -> dict | None:
    """The Unity world files from the arguments when Unity seeds are asked for, else None."""
    if not args.unity_seeds:
        return None
    return {"map_path": args.map_path, "heights_path": args.heights_path, "spawns_path": args.spawns_path}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_unity_file_arguments(parser)
    parser.add_argument("--unity-seeds", type=int, default=5, metavar="N", help="Unity world, seeds 1..N (0: none)")
    parser.add_argument("--worlds", type=int, default=5, metavar="N",
                        help=f"generated worlds 1..N, rover seed {GENERATED_ROVER_SEED} (0: none)")
    parser.add_argument("--config", nargs="+", metavar="FILE",
                        help=f"controller TOML(s) overlaid on the shipped configuration; '{SHIPPED}' for the "
                             "shipped one (default)")
    parser.add_argument("--max-time", type=float, default=900.0, metavar="S", help="simulated seconds per mission")
    parser.add_argument("--frame-dt", type=float, default=0.04, metavar="S", help="simulated seconds per exchange")
    parser.add_argument("--generated-return-by", type=float, default=0.0, metavar="S",
                        help="decision.return_by on generated worlds, which have no time target "
                             "(benchmarks/missions.py: 780; 0: as configured)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="worker processes (default: the core count, %(default)s; 0: in this process)")
    parser.add_argument("--ray", metavar="ADDRESS",
                        help="run the missions as Ray tasks on the cluster at ADDRESS ('auto', 'HOST:6379', "
                             "'ray://HOST:10001', or 'local' for a Ray started here with --workers CPUs); "
                             "needs rover[ray]")
    parser.add_argument("--out", default="bench_out", metavar="DIR",
                        help="results.jsonl, summary.md, summary.png go here (default: %(default)s)")


def specs_from_args(args: argparse.Namespace) -> list[MissionSpec]:
    if args.workers < 0:
        raise ConfigError(f"--workers must not be negative, got {args.workers}")
    if not 0 < args.frame_dt <= 1.0:
        raise ConfigError(f"--frame-dt must be within (0, 1] s, got {args.frame_dt}")
    if args.generated_return_by < 0:
        raise ConfigError(f"--generated-return-by must not be negative, got {args.generated_return_by}")
    return build_matrix(load_named_configs(args.config), args.unity_seeds, args.worlds, args.max_time,
                        args.frame_dt, unity_file_paths(args), args.generated_return_by or None)


def run(args: argparse.Namespace) -> int:
    specs = specs_from_args(args)
    try:
        run_bench(specs, args.out, workers=args.workers, ray_address=args.ray)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    log.info("%d missions; summary in %s", len(specs), Path(args.out) / "summary.md")
    return 0
