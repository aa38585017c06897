"""``rover config show``: print the effective configuration as TOML."""

from __future__ import annotations

import argparse
import sys

from rover.config import config_to_toml, load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["show"], help="what to do with the configuration")
    parser.add_argument("--config", metavar="FILE", help="TOML file overlaid on the shipped defaults")


def run(args: argparse.Namespace) -> int:
    sys.stdout.write(config_to_toml(load_config(args.config)))
    return 0
