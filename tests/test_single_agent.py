"""The single-agent Gymnasium adapter (:class:`mixedautonomy_env.SingleAgentEnv`), on the real SUMO."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mixedautonomy_env as ma

DOC = (Path(__file__).resolve().parent.parent / "docs" / "single_agent.md").read_text()
ACCELS = [np.array([a], np.float32) for a in (0.5, -1.0, 1.5, 0.0, -0.5, 1.0)]  # m/s^2, a fixed CAV sequence
LIGHTS = [1, 2, 0, 1, 0, 2]  # a fixed light sequence


@pytest.fixture
def make_single():
    """Single-agent envs closed at the end of the test (libsumo is then free for the next one)."""
    made = []

    def _make(scenario, agent=None, **overrides):
        env = ma.SingleAgentEnv(scenario, agent=agent, **overrides)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def rollout(env, seed, actions):
    """(obs, rewards, infos) of the chosen agent: reset(seed) then one step per action."""
    obs, info = env.reset(seed=seed)
    out_obs, out_rew, out_info = [obs], [], [info]
    for action in actions:
        obs, rew, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated
        out_obs.append(obs)
        out_rew.append(rew)
        out_info.append(info)
    return out_obs, out_rew, out_info


def same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a[0], b[0], strict=True)) and a[1:] == b[1:]


@pytest.mark.parametrize(("sid", "agent", "render_mode"), [("figure_eight_1", "cav_2", None),
                                                          ("merge_1", None, None),
                                                          ("grid_0", None, "rgb_array")])
def test_gymnasium_check_env(sid, agent, render_mode, make_single):
    env = make_single(sid, agent, render_mode=render_mode, horizon=8)
    expected = agent or ("tl_0" if sid == "grid_0" else "cav_0")  # the documented default
    assert env.agent == expected
    assert env.observation_space == env.parallel_env.observation_space(expected)
    assert env.action_space == env.parallel_env.action_space(expected)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")  # the m/s^2 box, as the env's
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")  # no gymnasium spec
        check_env(env, skip_render_check=render_mode is None)
    if render_mode:
        frame = env.render()
        assert frame.ndim == 3 and frame.dtype == np.uint8


def test_same_seed_same_trajectory_other_seed_differs(make_single):
    env = make_single("figure_eight_1", "cav_1", horizon=20)
    first = rollout(env, 5, ACCELS)
    assert same(first, rollout(env, 5, ACCELS))
    assert not same(first, rollout(env, 6, ACCELS))
    # an unseeded reset continues the env's generator: deterministic after a seeded one
    rollout(env, 5, ACCELS[:1])
    after = rollout(env, None, ACCELS)
    rollout(env, 5, ACCELS[:1])
    assert same(after, rollout(env, None, ACCELS))
    env.close()  # libsumo is free again: the next env runs in this process
    grid = make_single("grid_0", "tl_4", horizon=20)
    lights = rollout(grid, 2, LIGHTS)
    assert same(lights, rollout(grid, 2, LIGHTS))


def parallel_rollout(sid, seed, actions, agent, **overrides):
    """What the parallel env gives ``agent`` and the centralized states, with the given action dicts."""
    env = ma.parallel_env(sid, **overrides)
    try:
        obs, infos = env.reset(seed=seed)
        out = ([obs[agent]], [], [infos[agent]])
        states = [env.state()]
        for action in actions:
            obs, rew, _, _, infos = env.step(action)
            out[0].append(obs[agent])
            out[1].append(rew[agent])
            out[2].append(infos[agent])
            states.append(env.state())
    finally:
        env.close()
    return out, states


def single_rollout(sid, seed, actions, agent, **overrides):
    env = ma.SingleAgentEnv(sid, agent=agent, **overrides)
    try:
        obs, info = env.reset(seed=seed)
        out, states = ([obs], [], [info]), [env.parallel_env.state()]
        for action in actions:
            obs, rew, _, _, info = env.step(action)
            out[0].append(obs)
            out[1].append(rew)
            out[2].append(info)
            states.append(env.parallel_env.state())
    finally:
        env.close()
    return out, states


@pytest.mark.parametrize(("sid", "agent", "nominal", "actions"),
                         [("merge_1", "cav_0", np.zeros(1, np.float32), ACCELS),
                          ("grid_0", "tl_3", 0, LIGHTS)])
def test_other_agents_are_nominal(sid, agent, nominal, actions):
    kw = {"horizon": 30}
    # the chosen agent's nominal action: the whole episode is the parallel env's with empty action dicts
    single, single_states = single_rollout(sid, 4, [nominal] * 12, agent, **kw)
    par, par_states = parallel_rollout(sid, 4, [{}] * 12, agent, **kw)
    assert same(single, par)
    assert all(np.array_equal(a, b) for a, b in zip(single_states, par_states, strict=True))
    # another action: exactly the parallel env with that agent's action alone
    steps = actions * 2
    single, single_states = single_rollout(sid, 4, steps, agent, **kw)
    par, par_states = parallel_rollout(sid, 4, [{agent: a} for a in steps], agent, **kw)
    assert same(single, par)
    assert all(np.array_equal(a, b) for a, b in zip(single_states, par_states, strict=True))
    nominal_states = parallel_rollout(sid, 4, [{}] * len(steps), agent, **kw)[1]
    assert not all(np.array_equal(a, b) for a, b in zip(single_states, nominal_states)), "the action is applied"


def test_empty_slot_is_masked_and_the_episode_runs_to_the_horizon(make_single):
    env = make_single("merge_1", "cav_0", horizon=60)  # slot 0 fills, empties (its CAV leaves) and refills
    obs, info = env.reset(seed=0)
    present, steps, truncated = [info["present"]], 0, False
    assert not info["present"] and not obs.any(), "empty at reset: the env's all-zero observation"
    while not truncated:
        obs, rew, terminated, truncated, info = env.step(ACCELS[steps % len(ACCELS)])
        steps += 1
        assert not terminated and isinstance(rew, float)
        assert bool(obs[-1]) == info["present"] and (info["present"] or not obs.any())
        present.append(info["present"])
    assert steps == 60 and "episode" in info
    changes = sum(a != b for a, b in zip(present, present[1:]))
    assert changes >= 3, f"the slot fills, empties and refills within the episode: {present}"
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(ACCELS[0])


def test_info_carries_the_fault_window(make_single):
    env = make_single("figure_eight_1", horizon=600, faults=[{"kind": "stall", "start": 40.0, "duration": 15.0}],
                      episode={"start": "at_window"}, control={"actions": "on_faults"})
    _, info = env.reset(seed=3)
    assert info["fault_active"] and info["faults"], "handed over as the recovery window opens"
    _, _, _, _, info = env.step(ACCELS[0])
    assert info["fault_active"] and info["under_control"]
    assert set(info) >= {"present", "fault_active", "under_control", "faults", "reward_terms"}


def test_bad_agent_names_the_valid_agents(make_single):
    with pytest.raises(ValueError, match=re.escape("agent 'cav_7' is not an agent of scenario 'figure_eight_1'; "
                                                   "its agents are cav_0..cav_6 (default 'cav_0')")):
        ma.SingleAgentEnv("figure_eight_1", agent="cav_7")
    with pytest.raises(ValueError, match=re.escape("its agents are tl_0..tl_8 (default 'tl_0')")):
        ma.SingleAgentEnv("grid_0", agent="cav_0")
    with pytest.raises(ValueError, match=re.escape("its agents are cav_0..cav_19, tl_0..tl_0")):
        ma.SingleAgentEnv("bottleneck_1", agent="tl_1")
    inner = ma.parallel_env("grid_0", horizon=5)
    with pytest.raises(ValueError, match="overrides apply only"):
        ma.SingleAgentEnv(inner, horizon=3)
    env = make_single(inner, "tl_8")  # a given parallel env is used as it is, and closed with the adapter
    env.reset(seed=0)
    env.close()
    assert inner.simulation is None
    env.close()  # twice is fine


@pytest.mark.parametrize("index", range(len(re.findall(r"```python\n", DOC))))
def test_doc_examples_run(index, capsys):
    block = re.findall(r"```python\n(.*?)```", DOC, flags=re.S)[index]
    exec(compile(block, f"docs/single_agent.md python block {index}", "exec"), {})
    assert "cav_0: return" in capsys.readouterr().out
