"""ActionHold and run_episode(hold=...): a policy acting once per k env steps, on real SUMO."""

from __future__ import annotations

import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.protocol import evaluation_overrides, run_episode
from mixedautonomy_env.wrappers import ActionHold

SCENARIO, SEED, K = "figure_eight_1", 90_000, 7


@pytest.fixture(scope="module")
def env():
    env = ma.parallel_env(SCENARIO, **evaluation_overrides(SCENARIO))
    yield env
    env.close()


def held_by_hand(env, policy, seed: int, k: int) -> tuple[dict, int]:
    """The raw env stepped one step at a time: the policy asked at a window's first step and every k
    steps after, its actions repeated in between. Returns the episode summary and the decisions."""
    obs, infos = env.reset(seed=seed)
    age, held, decisions = 0, {}, 0
    while env.agents:
        if not next(iter(infos.values()))["fault_active"]:
            age, actions = 0, {}
        else:
            if age % k == 0:
                held, decisions = policy(obs), decisions + 1
            age, actions = age + 1, held
        obs, _, _, _, infos = env.step(actions)
    return dict(env.last_episode), decisions


def test_holding_is_acting_every_k_steps_from_each_window_start(env):
    expert = expert_for(env)
    calls = []

    def counted(obs):
        calls.append(1)
        return expert(obs)

    held = run_episode(env, counted, SEED, hold=K)
    by_hand, decisions = held_by_hand(env, expert, SEED, K)
    assert held == by_hand and len(calls) == decisions > 0
    every_step = run_episode(env, expert, SEED)
    assert held["mean_speed_kmh"] != run_episode(env, None, SEED)["mean_speed_kmh"]  # the policy acted
    assert held != every_step  # holding changed what it did
    assert run_episode(env, None, SEED, hold=K) == run_episode(env, None, SEED)  # no policy: nothing changes


def test_held_rewards_and_events_add_up_to_the_episode(env):
    wrapped = ActionHold(env, K)
    obs, infos = wrapped.reset(seed=SEED)
    total, steps, crashes = 0.0, 0, 0
    while env.agents:
        obs, rewards, _, _, infos = wrapped.step({})
        total += next(iter(rewards.values()))
        crashes += sum(e.kind == "crash" for e in next(iter(infos.values()))["faults"])
        steps += 1
    summary = env.last_episode
    assert total == pytest.approx(summary["episode_return"], rel=1e-9)
    assert crashes == summary["crashes"]
    assert steps < env.config.horizon  # steps were held


@pytest.mark.parametrize("every", [0, -1, 1.5, True])
def test_a_bad_hold_is_a_clear_error(env, every):
    with pytest.raises(ValueError, match="integer >= 1"):
        ActionHold(env, every)
