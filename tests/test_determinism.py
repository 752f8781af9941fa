"""Same seed, same trajectory: across resets, across processes, and through the worker route."""

from __future__ import annotations

import subprocess
import sys
import warnings

import pytest
from conftest import rollout_digest

SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import mixedautonomy_env as ma
from conftest import rollout_digest
env = ma.parallel_env({sid!r}, horizon=60)
print(rollout_digest(env, seed=11))
env.close()
"""


@pytest.mark.parametrize("sid", ["figure_eight_1", "merge_2", "grid_0", "bottleneck_1"])
def test_same_seed_same_trajectory_across_processes(sid, make_env):
    tests = str(__import__("pathlib").Path(__file__).parent)
    runs = [subprocess.run([sys.executable, "-c", SCRIPT.format(tests=tests, sid=sid)], capture_output=True,
                           text=True, check=True).stdout.strip() for _ in range(2)]
    here = rollout_digest(make_env(sid, horizon=60), seed=11)
    assert runs[0] == runs[1] == here


def test_other_seed_other_trajectory(make_env):
    env = make_env("bottleneck_1", horizon=40)
    assert rollout_digest(env, seed=1) != rollout_digest(env, seed=2)
    assert rollout_digest(env, seed=1) == rollout_digest(env, seed=1)


def test_reset_without_seed_continues_the_rng(make_env):
    env = make_env("merge_1", horizon=30)
    env.reset(seed=5)
    a = rollout_digest_unseeded(env)
    env.reset(seed=5)
    b = rollout_digest_unseeded(env)
    c = rollout_digest_unseeded(env)
    assert a == b, "the episode after reset(seed=5) is reproducible"
    assert b != c, "reset() without a seed draws a new episode"


def rollout_digest_unseeded(env) -> str:
    import hashlib

    h = hashlib.sha256()
    env.reset()
    while env.agents:
        obs, *_ = env.step({})
        h.update(env.state().tobytes())
    return h.hexdigest()


def test_second_env_in_process_uses_a_worker_with_identical_results(make_env):
    first = make_env("grid_0", horizon=50)
    first.reset(seed=0)
    with pytest.warns(RuntimeWarning, match="worker process"):
        second = make_env("grid_0", horizon=50)
        second.reset(seed=0)
    assert first.simulation.in_process and not second.simulation.in_process
    assert rollout_digest(first, seed=4) == rollout_digest(second, seed=4)
    first.close()  # libsumo is free again: the next env runs in-process
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        third = make_env("grid_0", horizon=50)
        third.reset(seed=0)
    assert third.simulation.in_process
    assert rollout_digest(third, seed=4) == rollout_digest(second, seed=4)


def test_human_acceleration_noise_moves_humans_only(make_env):
    # Flow's figure-eight humans carry acceleration noise (the family default); CAVs never do
    quiet = {"human": {"accel_noise": 0.0}}
    noisy_run = rollout_digest(make_env("figure_eight_1", horizon=60), 4)
    assert rollout_digest(make_env("figure_eight_1", horizon=60, **quiet), 4) != noisy_run
    cavs_only = rollout_digest(make_env("figure_eight_2", horizon=60), 4)  # 14 CAVs, no humans
    assert rollout_digest(make_env("figure_eight_2", horizon=60, **quiet), 4) == cavs_only
