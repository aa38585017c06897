import tomllib

import pytest

from rover.config import Config, ConfigError, config_from_dict, config_to_toml


def test_shipped_defaults_round_trip_through_toml():
    config = Config()
    assert config_from_dict(tomllib.loads(config_to_toml(config))) == config


@pytest.mark.parametrize("document, key", [
    ({"decision": {"max_sped": 1.0}}, "decision.max_sped"),
    ({"decision": {"max_speed": "fast"}}, "decision.max_speed"),
    ({"decision": {"max_speed": -1.0}}, "decision.max_speed"),
    ({"perception": {"rock_low": [200, 0, 0], "rock_high": [100, 255, 255]}}, "perception.rock"),
    ({"nonsense": {}}, "nonsense"),
])
def test_bad_values_name_the_key(document, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict(document)
