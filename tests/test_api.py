"""PettingZoo's and TorchRL's own conformance checks, on every scenario, on the real SUMO."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import FAMILY_EXAMPLES
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import mixedautonomy_env as ma
from mixedautonomy_env.wrappers import NumericInfoWrapper


# PettingZoo's checks at their default cycle counts, on full episodes (random actions, default faults):
# the seed test compares every step's infos, the episode summary of the last one included.
@pytest.mark.parametrize("sid", ma.list_scenarios())
def test_parallel_api(sid, make_env):
    env = make_env(sid)
    parallel_api_test(env)
    assert env.possible_agents == [a for a in env.possible_agents if a.startswith("cav")] + [
        a for a in env.possible_agents if a.startswith("tl")]


@pytest.mark.parametrize("sid", ma.list_scenarios())
def test_parallel_seed(sid):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the second env runs in a worker process
        parallel_seed_test(lambda: ma.parallel_env(sid))


@pytest.mark.parametrize("sid", ma.list_scenarios())
def test_aec_api(sid):
    env = ma.env(sid)
    try:
        api_test(env)
    finally:
        env.close()


@pytest.mark.parametrize("sid", ma.list_scenarios())
def test_agents_spaces_and_episode_shape(sid, make_env):
    env = make_env(sid, horizon=12)
    cfg = env.config
    n_lights = {"grid": cfg.network.rows * cfg.network.cols if cfg.family == "grid" else 0,
                "bottleneck": 1}.get(cfg.family, 0)  # the bottleneck's one light is its ramp meter
    assert env.possible_agents == [f"cav_{i}" for i in range(cfg.control.cav_slots)] + [
        f"tl_{i}" for i in range(n_lights)]
    obs, infos = env.reset(seed=3)
    assert env.agents == env.possible_agents
    for agent in env.agents:
        assert env.observation_space(agent).contains(obs[agent]), agent
        expected = bool(obs[agent][-1]) if agent.startswith("cav") else True  # lights always exist
        assert infos[agent]["present"] == expected
    steps = 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step({})
        steps += 1
        assert not any(term.values())
        assert len(set(rew.values())) == 1, "every agent gets the shared team reward"
    assert steps == cfg.horizon and all(trunc.values())
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})


@pytest.mark.parametrize("sid", FAMILY_EXAMPLES)
def test_torchrl_check_env_specs(sid):
    torchrl_envs = pytest.importorskip("torchrl.envs")
    inner = ma.parallel_env(sid, horizon=6)
    env = torchrl_envs.PettingZooWrapper(env=NumericInfoWrapper(inner), return_state=True)
    try:
        torchrl_envs.check_env_specs(env)
        td = env.rollout(8, break_when_any_done=False)
        done = td["next", "done"].reshape(-1).tolist()
        assert done[5] and not any(done[:5]), "root done only at the horizon"
        assert td["next", "state"].shape[-1] == inner.state_space.shape[0]
    finally:
        env.close()


def test_observations_are_normalised_and_present_flags_agree(make_env):
    env = make_env("merge_2", horizon=120)
    env.reset(seed=1)
    seen_empty = seen_full = False
    while env.agents:
        obs, _, _, _, infos = env.step({})
        for agent, o in obs.items():
            assert o.dtype == np.float32 and np.all((o >= 0) & (o <= 1))
            assert bool(o[-1]) == infos[agent]["present"]
            if infos[agent]["present"]:
                seen_full = True
            else:
                seen_empty = True
                assert not o.any(), "an empty slot observes zeros"
    assert seen_full and seen_empty
