"""Shared helpers for the test suite. Every test runs the real SUMO (libsumo)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import mixedautonomy_env as ma

FAMILY_EXAMPLES = ("figure_eight_1", "merge_1", "grid_0", "bottleneck_0")


@pytest.fixture
def make_env():
    """Create envs that are closed at the end of the test (so libsumo is free for the next one)."""
    made = []

    def _make(scenario: str, **overrides):
        env = ma.parallel_env(scenario, **overrides)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def rollout_digest(env, seed: int, steps: int | None = None) -> str:
    """SHA-256 over observations, rewards and states of one episode with seeded random actions."""
    h = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    n = 0
    while env.agents and (steps is None or n < steps):
        obs, rew, _, _, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        for agent in sorted(obs):
            h.update(np.ascontiguousarray(obs[agent]).tobytes())
            h.update(np.float64(rew[agent]).tobytes())
        h.update(env.state().tobytes())
        n += 1
    return h.hexdigest()
