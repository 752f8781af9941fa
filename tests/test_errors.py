"""Bad actions get clear errors; out-of-range accelerations are clipped to the bounds."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def merge(make_env):
    env = make_env("merge_1", horizon=40)
    env.reset(seed=0)
    return env


@pytest.fixture
def grid(make_env):
    env = make_env("grid_0", horizon=40)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("action, error, match", [
    (np.zeros(2, np.float32), ValueError, r"cav_0 must have shape \(1,\), got \(2,\)"),
    (np.zeros((1, 1), np.float32), ValueError, "must have shape"),
    (np.array(["1"]), TypeError, "real number array, got dtype <U1"),
    (np.array([True]), TypeError, "real number array, got dtype bool"),
    (np.array([1 + 2j]), TypeError, "real number array"),
    ("fast", TypeError, "float array of shape"),
    (None, TypeError, "float array of shape"),
    (np.array([np.nan], np.float32), ValueError, "cav_0 is nan; accelerations must be finite"),
    (np.array([np.inf]), ValueError, "cav_0 is inf"),
    (float("-inf"), ValueError, "cav_0 is -inf"),
])
def test_bad_cav_actions(merge, action, error, match):
    with pytest.raises(error, match=match):
        merge.step({"cav_0": action})


@pytest.mark.parametrize("action, error, match", [
    (3, ValueError, r"tl_3 must be 0 \(follow the programme\), 1 \(extend green\) or 2 \(end green\), got 3"),
    (-1, ValueError, "must be 0"),
    (0.5, TypeError, "must be an integer 0"),
    (True, TypeError, "must be an integer 0"),
    (np.array([0.0]), TypeError, r"must be an integer 0 \(follow the programme\).*got array float64"),
])
def test_bad_light_actions(grid, action, error, match):
    with pytest.raises(error, match=match):
        grid.step({"tl_3": action})


def test_switch_light_actions_are_keep_or_switch(make_env):
    env = make_env("grid_0", horizon=5, control={"light_action": "switch"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"tl_3 must be 0 \(keep\) or 1 \(switch\), got 2"):
        env.step({"tl_3": 2})


def test_unknown_agent_names_the_agents(merge, grid):
    with pytest.raises(ValueError, match=r"unknown agent 'cav_13'.*cav_0\.\.cav_12"):
        merge.step({"cav_13": np.zeros(1, np.float32)})
    with pytest.raises(ValueError, match=r"unknown agent 'tl_0'; .* cav_0\.\.cav_12"):
        merge.step({"tl_0": 0})
    with pytest.raises(ValueError, match=r"unknown agent 'cav_0'.*tl_0\.\.tl_8"):
        grid.step({"cav_0": np.zeros(1, np.float32)})
    with pytest.raises(TypeError, match="actions must be a dict"):
        grid.step([0] * 9)


def test_accepted_action_forms(merge, grid):
    merge.step({"cav_0": np.array([0.5], np.float32), "cav_1": 0.5, "cav_2": np.float64(-1.0), "cav_3": [0.2],
                "cav_4": np.array(1)})
    grid.step({"tl_0": 1, "tl_1": np.int64(0), "tl_2": np.array([1]), "tl_3": np.array(0)})
    assert merge.episode_step == 1 and grid.episode_step == 1  # each form was taken: the steps ran


def test_a_failed_step_changes_nothing(merge):
    before = merge.snapshot.time
    with pytest.raises(ValueError):
        merge.step({"cav_0": np.zeros(1, np.float32), "cav_1": np.array([np.nan])})
    assert merge.snapshot.time == before and merge.episode_step == 0


def test_out_of_range_accelerations_are_clipped(make_env):
    """An acceleration beyond the bounds drives exactly like the bound itself."""
    runs = []
    for a in (1.5, 40.0, -1.5, -40.0):
        env = make_env("merge_1", horizon=60)
        env.reset(seed=3)
        while env.agents:
            env.step({agent: np.array([a], np.float32) for agent in env.agents})
        runs.append(env.state())
        env.close()
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[2], runs[3])
    assert not np.array_equal(runs[0], runs[2])


def test_state_and_render_before_reset_are_errors(make_env):
    env = make_env("merge_0")
    with pytest.raises(RuntimeError, match="reset"):
        env.state()
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
