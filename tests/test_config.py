import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rover.config import Config, ConfigError, config_from_dict, config_to_toml, load_config


def test_shipped_defaults_round_trip_through_toml():
    config = Config()
    assert config_from_dict(tomllib.loads(config_to_toml(config))) == config


@pytest.mark.parametrize("document, key", [
    ({"decision": {"max_sped": 1.0}}, "decision.max_sped"),
    ({"decision": {"max_speed": "fast"}}, "decision.max_speed"),
    ({"decision": {"max_speed": -1.0}}, "decision.max_speed"),
    ({"perception": {"rock_low": [200, 0, 0], "rock_high": [100, 255, 255]}}, "perception.rock_low"),
    ({"perception": {"terrain_high": [255, 255, 256]}}, "perception.terrain_high"),
    ({"nonsense": {}}, "nonsense"),
    ({"mapping": {"wall_part_share": 1.0}}, "mapping.wall_part_share"),
    ({"mapping": {"wall_part_share": -0.1}}, "mapping.wall_part_share"),
    ({"mapping": {"wall_part_every": 0}}, "mapping.wall_part_every"),
    ({"perception": {"shade_low": [170, 140, 140]}}, "perception.shade_low"),  # above terrain_low's 160
    ({"perception": {"shade_low": [140, 140]}}, "perception.shade_low"),
    ({"perception": {"shade_reach": -1}}, "perception.shade_reach"),
    ({"perception": {"shade_reach": 2.5}}, "perception.shade_reach"),
])
def test_bad_values_name_the_key(document, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict(document)


def _rover(*args: str) -> subprocess.CompletedProcess:
    """Run the real command line, as a user would."""
    return subprocess.run([sys.executable, "-m", "rover.cli", *args], capture_output=True, text=True, timeout=60)


def test_config_show_prints_the_defaults_as_loadable_toml():
    result = _rover("config", "show")
    assert result.returncode == 0, result.stderr
    assert config_from_dict(tomllib.loads(result.stdout)) == Config()


def test_config_show_with_an_overlay_loads_back_equal(tmp_path):
    overlay = tmp_path / "fast.toml"
    overlay.write_text('[decision]\nmax_speed = 3.5\n\n[perception]\nrock_low = [90, 90, 10]\n\n[server]\nhost = "0.0.0.0"\n')
    result = _rover("config", "show", "--config", str(overlay))
    assert result.returncode == 0, result.stderr
    shown = tmp_path / "shown.toml"
    shown.write_text(result.stdout)
    effective = load_config(overlay)
    assert effective != Config() and effective.decision.max_speed == 3.5
    assert load_config(shown) == effective


@pytest.mark.parametrize("text, key", [
    ("[decision]\nmax_sped = 1.0\n", "decision.max_sped"),                      # unknown key
    ("[nonsense]\nvalue = 1\n", "nonsense"),                                  # unknown section
    ('[decision]\nmax_speed = "fast"\n', "decision.max_speed"),               # wrong type
    ("[server]\nport = 4567.5\n", "server.port"),                              # float for an int
    ("[perception]\nrock_low = [1, 2]\n", "perception.rock_low"),              # wrong length
    ('[perception]\nrock_low = [1, "a", 3]\n', "perception.rock_low[1]"),     # wrong element type
    ("decision = 3\n", "decision"),                                           # a value instead of a table
    ("[decision]\nmax_speed = -1.0\n", "decision.max_speed"),                 # negative speed
    ("[decision]\nmax_speed = nan\n", "decision.max_speed"),                  # not finite
    ("[perception]\nrock_low = [200, 0, 0]\nrock_high = [100, 255, 255]\n", "perception.rock_low"),  # low > high
    ("[server]\nport = 70000\n", "server.port"),                               # impossible value
    ("[decision\nmax_speed = 1.0\n", "not valid TOML"),                        # invalid TOML
])
def test_config_errors_exit_2_naming_key_and_file(tmp_path, text, key):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = _rover("config", "show", "--config", str(path))
    assert result.returncode == 2
    assert result.stdout == ""
    assert key in result.stderr and str(path) in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_missing_config_file_exits_2_naming_it(tmp_path):
    path = tmp_path / "absent.toml"
    result = _rover("config", "show", "--config", str(path))
    assert result.returncode == 2 and result.stdout == ""
    assert f"{path}: config file not found" in result.stderr and "Traceback" not in result.stderr


def test_unreadable_config_file_exits_2(tmp_path):
    result = _rover("config", "show", "--config", str(tmp_path))
    assert result.returncode == 2 and str(tmp_path) in result.stderr and "Traceback" not in result.stderr
    (tmp_path / "latin1.toml").write_bytes(b'[server]\nhost = "caf\xe9"\n')
    result = _rover("config", "show", "--config", str(tmp_path / "latin1.toml"))
    assert result.returncode == 2 and "latin1.toml" in result.stderr and "Traceback" not in result.stderr


@given(host=st.text(), interval=st.floats(min_value=1e-9, max_value=1e12))
def test_config_to_toml_round_trips_any_string_and_number(host, interval):
    config = dataclasses.replace(Config(), server=dataclasses.replace(Config().server, host=host,
                                                                      status_interval=interval))
    assert config_from_dict(tomllib.loads(config_to_toml(config))) == config


def test_the_coverage_config_changes_only_the_reported_maps_law():
    """benchmarks/coverage.toml (README: the far end of the mapped-against-fidelity curve) loads, and
    leaves driving alone: only mapping's reported-map keys differ from the shipped configuration."""
    shipped = load_config(None)
    coverage = load_config(Path(__file__).resolve().parent.parent / "benchmarks" / "coverage.toml")
    assert dataclasses.replace(coverage, mapping=shipped.mapping) == shipped
    changed = {f.name for f in dataclasses.fields(shipped.mapping)
               if getattr(shipped.mapping, f.name) != getattr(coverage.mapping, f.name)}
    assert changed == {"obstacle_weight", "vote_range", "wall_part_share"}
