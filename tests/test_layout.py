"""The controller and the headless simulator are two products: the controller never imports rover.sim."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import rover

CONTROLLER_DIR = Path(rover.__file__).parent
DISPATCHER = "cli.py"  # names every subcommand's module as a string, imports only the one that runs


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_controller_module_imports_the_simulator():
    offenders = {}
    for path in sorted(CONTROLLER_DIR.glob("*.py")):
        if path.name == DISPATCHER:
            continue
        sim = sorted(name for name in _imported_modules(path) if name == "rover.sim" or name.startswith("rover.sim."))
        if sim:
            offenders[path.name] = sim
    assert not offenders, f"controller modules import the simulator: {offenders}"


def test_importing_the_whole_controller_loads_no_simulator_module():
    modules = sorted(p.stem for p in CONTROLLER_DIR.glob("*.py") if p.name not in ("__init__.py", DISPATCHER))
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module('rover.' + name)\n"
        "print(sorted(m for m in sys.modules if m == 'rover.sim' or m.startswith('rover.sim.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert "drive_rover" in modules and "decision" in modules


def test_decision_and_state_import_in_either_order():
    for first, second in (("rover.state", "rover.decision"), ("rover.decision", "rover.state")):
        code = f"import {first}, {second}; print({second}.__name__)"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert out.strip() == second
    assert "rover.decision" not in _imported_modules(CONTROLLER_DIR / "state.py")
