"""The Gymnasium environment: registered, passes Gymnasium's checker, reproducible, rewards the map it builds."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from rover.sim.env import ENV_ID, TELEMETRY_FIELDS, SearchAndSampleReturnEnv  # noqa: E402


@pytest.fixture(scope="module")
def env():
    made = gym.make(ENV_ID, world_seed=2, max_time=20.0, render_mode="rgb_array")
    yield made
    made.close()


def test_make_gives_the_headless_simulator_and_passes_the_checker(env):
    assert isinstance(env.unwrapped, SearchAndSampleReturnEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert not [str(w.message) for w in caught]


def test_random_policy_rollout(env):
    env.action_space.seed(0)
    obs, info = env.reset(seed=1)
    total, steps = 0.0, 0
    for steps in range(1, 201):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(reward)
        total += reward
        if terminated or truncated:
            break
    assert steps == 200 and info["time"] == pytest.approx(8.0)
    assert obs["telemetry"][TELEMETRY_FIELDS.index("time")] == pytest.approx(8.0)
    assert info["samples_total"] == 6 and info["dropped_commands"] == 0
    assert info["refused_pickups"] > 50  # half the random actions ask for a pickup away from any sample
    frame = env.render()
    assert frame.shape == (160, 480, 3) and frame.dtype == np.uint8 and frame.std() > 10


def test_reset_with_a_seed_replays_the_episode(env):
    actions = np.random.default_rng(7).uniform(-1, 1, (60, 4)).astype(np.float32)
    actions[:, 3] = -1.0

    def episode():
        obs, _ = env.reset(seed=11)
        trace = [obs["telemetry"].copy()]
        for action in actions:
            obs, reward, *_ = env.step(action)
            trace.append(np.append(obs["telemetry"], reward))
        return trace, obs["image"].copy()

    first, image = episode()
    second, image_again = episode()
    assert all(np.array_equal(a, b) for a, b in zip(first, second)) and np.array_equal(image, image_again)
    other, _ = env.reset(seed=12)
    assert not np.array_equal(other["telemetry"], first[0])  # another yaw


def test_driving_on_maps_cells_and_the_episode_truncates_at_max_time(env):
    env.reset(seed=4)
    rewards, info, truncated = [], {}, False
    step = 0
    while not truncated:
        _, reward, terminated, truncated, info = env.step(np.array([0.8, -1.0, np.sin(step / 30), -1.0], np.float32))
        rewards.append(reward)
        step += 1
        assert not terminated
    assert step == 500 and info["time"] == pytest.approx(20.0)
    assert info["mapped_pct"] > 3 and info["fidelity_pct"] > 70
    assert sum(rewards) > 0 and max(rewards) > 0.5  # a frame of new ground is worth several cells


def test_an_unguarded_pickup_away_from_a_sample_freezes_the_rover_for_good():
    env = SearchAndSampleReturnEnv(world_seed=2, guard_pickup=False)
    env.reset(seed=1)
    _, _, terminated, truncated, info = env.step(np.array([0.0, -1.0, 0.0, 1.0], np.float32))
    assert terminated and not truncated and info["refused_pickups"] == 0
