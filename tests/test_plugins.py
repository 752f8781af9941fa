"""Reward kinds and observation functions defined here, in the test, registered without editing the
package, and run on real SUMO."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mixedautonomy_env as ma
from mixedautonomy_env import observations, rewards
from mixedautonomy_env.observations import SPEED_SCALE, ObservationInputs
from mixedautonomy_env.rewards import RewardInputs

SHORT = {"horizon": 40, "faults": []}
PLAIN = {"crash_weight": 0.0, "twin_gap_weight": 0.0}  # no recovery terms: the kind's terms alone


def mean_speed_reward(x: RewardInputs) -> dict[str, float]:
    """The network mean speed over 30 m/s, and how many vehicles the snapshot holds."""
    return {"speed": float(x.speeds.mean()) / 30.0 if len(x.speeds) else 0.0,
            "vehicles": 0.0 * len(x.snapshot.ids)}


def speed_only(x: ObservationInputs) -> np.ndarray:
    """One feature per CAV slot: its own speed, scaled as the default layout scales it."""
    out = np.zeros((len(x.slot_rows), 1))
    used = x.slot_rows >= 0
    out[used, 0] = x.snapshot.cav_speed[x.slot_rows[used]] / SPEED_SCALE
    return out


@pytest.fixture
def plugins():
    ma.register_reward("test_mean_speed")(mean_speed_reward)
    ma.register_observation("test_speed_only", "cav", ["speed"])(speed_only)
    ma.register_observation("test_bad_shape", "cav", ["a", "b"])(lambda x: np.zeros((1, 1)))
    yield
    rewards.unregister_reward("test_mean_speed")
    observations.unregister_observation("test_speed_only", "cav")
    observations.unregister_observation("test_bad_shape", "cav")


def test_a_registered_reward_kind_is_the_reward(plugins):
    env = ma.parallel_env("merge_1", reward={"kind": "test_mean_speed", **PLAIN}, **SHORT)
    env.reset(seed=3)
    for _ in range(10):
        _, rew, _, _, infos = env.step({})
        speeds = env.snapshot.speed
        expected = float(speeds.mean()) / 30.0
        assert set(infos["cav_0"]["reward_terms"]) == {"speed", "vehicles"}
        assert rew["cav_0"] == pytest.approx(expected) and expected > 0
    env.close()
    with_terms = ma.parallel_env("merge_1", reward={"kind": "test_mean_speed", "crash_weight": 1.0}, **SHORT)
    with_terms.reset(seed=3)
    _, _, _, _, infos = with_terms.step({})
    assert "crash_penalty" in infos["cav_0"]["reward_terms"]  # the recovery terms are added to any kind
    with_terms.close()


def test_a_registered_observation_is_what_the_cavs_see(plugins):
    mine = ma.parallel_env("merge_1", observation={"cav": "test_speed_only"}, **SHORT)
    default = ma.parallel_env("merge_1", **SHORT)
    assert mine.observation_space("cav_0").shape == (1,)
    assert mine.observation_space("cav_0") == mine.observation_space("cav_5")
    mine.reset(seed=3), default.reset(seed=3)
    speed = observations.CAV_FEATURES.index("speed")
    seen = 0
    for _ in range(20):
        obs, *_ = mine.step({})
        ref, *_ = default.step({})
        for agent in mine.possible_agents:
            np.testing.assert_allclose(obs[agent], ref[agent][speed:speed + 1], atol=1e-7)
            seen += bool(ref[agent][speed] > 0)
    assert seen > 0, "some CAV was moving, so the comparison compared something"
    mine.close(), default.close()


def test_an_env_with_a_registered_observation_passes_pettingzoos_api_test(plugins):
    env = ma.parallel_env("merge_1", observation={"cav": "test_speed_only"}, **SHORT)
    parallel_api_test(env, num_cycles=30)
    env.close()


def test_plugin_mistakes_are_clear_errors(plugins):
    with pytest.raises(ma.ConfigError, match=r"reward.kind 'test_mean_sped' is not registered \(did you mean "
                                             r"'test_mean_speed'\?\)"):
        ma.parallel_env("merge_1", reward={"kind": "test_mean_sped"})
    with pytest.raises(ma.ConfigError, match=r"observation.light 'nope' is not registered.*register_observation"):
        ma.parallel_env("grid_0", observation={"light": "nope"})
    with pytest.raises(ValueError, match="already registered"):
        ma.register_reward("merge")(mean_speed_reward)
    with pytest.raises(ValueError, match="already registered"):
        ma.register_observation("default", "cav", ["x"])(speed_only)
    with pytest.raises(ValueError, match="agent must be one of"):
        ma.register_observation("x", "truck", ["x"])
    env = ma.parallel_env("merge_1", observation={"cav": "test_bad_shape"}, **SHORT)
    with pytest.raises(ValueError, match=r"'test_bad_shape' \(cav\) returned shape \(1, 1\), expected \(13, 2\)"):
        env.reset(seed=0)
    env.close()


def test_pz_train_refuses_an_observation_its_models_do_not_take(plugins):
    from agents.torchrl_env import make_env

    with pytest.raises(ma.ConfigError, match="'test_speed_only' has 1 features; .* default layout \\(9\\)"):
        make_env("merge_1", {"observation": {"cav": "test_speed_only"}, **SHORT})
