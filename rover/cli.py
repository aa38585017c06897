"""The ``rover`` command line: a thin layer that parses arguments and calls library code.

Each subcommand lives in its own module, exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so that
``rover config show`` does not pay for (or warn about) the server's imports.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from rover.config import ConfigError

SUBCOMMANDS = {
    "drive": ("rover.drive_rover", "serve the simulator: drive the rover autonomously"),
    "replay": ("rover.replay", "run perception over a recorded dataset and score the map"),
    "calibrate": ("rover.calibrate", "find the perspective source points in a grid image"),
    "sim": ("rover.sim.cli", "run the headless simulator against a running controller"),
    "mission": ("rover.sim.mission", "a whole autonomous run on the headless simulator, with a report"),
    "bench": ("rover.sim.bench", "a matrix of missions (configs x seeds x worlds) in parallel, summarised"),
    "tune": ("rover.sim.tune", "search config keys with Optuna over a bench matrix; writes the best config"),
    "config": ("rover.config_cli", "show the effective configuration"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("command", nargs="?")
    known, _ = parser.parse_known_args([a for a in argv if not a.startswith("-")][:1])
    full = build_parser(known.command)
    args = full.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")
    module = importlib.import_module(args.module)
    try:
        return module.run(args)
    except ConfigError as exc:
        logging.getLogger("rover").error("%s", exc)
        return 2
    except KeyboardInterrupt:
        return 130


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser; only ``command``'s module is imported to add its arguments."""
    parser = argparse.ArgumentParser(prog="rover", description="Autonomous rover for the Udacity rover simulator")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        sub.set_defaults(module=module_name)
        if name == command:
            importlib.import_module(module_name).add_arguments(sub)
    return parser


if __name__ == "__main__":
    sys.exit(main())
