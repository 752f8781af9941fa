"""Rewards against hand computation: the pure functions and the env's own step rewards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixedautonomy_env.config import Reward
from mixedautonomy_env.rewards import OutflowWindow, desired_velocity, headway_penalty, relative_gap, team_reward


def recovery_terms(env, infos) -> dict:
    """The crash_penalty and twin_gap terms of the env's last step, by hand (the families set both)."""
    cfg, agent = env.config.reward, env.possible_agents[0]
    crashes = sum(e.kind == "crash" for e in infos[agent]["faults"])
    gap = relative_gap(env.mean_speed, float(env.twin.speed[env.episode_step - 1]))
    return {"crash_penalty": pytest.approx(-cfg.crash_weight * crashes),
            "twin_gap": pytest.approx(-cfg.twin_gap_weight * gap)}


def test_desired_velocity_by_hand():
    # speeds 10 and 20 m/s, target 20: (20*sqrt(2) - 10) / (20*sqrt(2))
    best = 20 * math.sqrt(2)
    assert desired_velocity(np.array([10.0, 20.0]), 20.0) == pytest.approx((best - 10) / best)
    assert desired_velocity(np.array([20.0, 20.0, 20.0]), 20.0) == pytest.approx(1.0)
    assert desired_velocity(np.array([0.0, 0.0]), 20.0) == pytest.approx(0.0)
    assert desired_velocity(np.zeros(0), 20.0) == 0.0
    # far too fast counts as far from the target, never below 0
    assert desired_velocity(np.array([100.0]), 20.0) == 0.0


def test_headway_penalty_by_hand():
    speeds = np.array([10.0, 0.0, 5.0, 20.0])
    gaps = np.array([5.0, 3.0, np.inf, 30.0])  # time headways 0.5 s, (stopped), (no leader), 1.5 s
    assert headway_penalty(speeds, gaps, 1.0) == pytest.approx(0.5)
    assert headway_penalty(speeds, gaps, 2.0) == pytest.approx(1.5 + 0.5)


def test_outflow_window_by_hand():
    w = OutflowWindow(window=5.0, step_length=0.5)  # 10 steps
    assert w.steps == 10
    values = [w.add(n) for n in [1, 0, 2] + [0] * 7]
    assert values[-1] == pytest.approx(3600 * 3 / 5)
    assert w.add(0) == pytest.approx(3600 * 2 / 5), "the first arrival left the window"


def test_team_reward_terms_add_up():
    speeds = np.array([10.0, 20.0])
    r, terms = team_reward(Reward(kind="merge", target_velocity=20.0, headway_weight=0.1, headway_threshold=1.0),
                           speeds, False, 0.0, 1, np.array([10.0]), np.array([5.0]))
    assert terms["headway_penalty"] == pytest.approx(-0.05)
    assert r == pytest.approx(sum(terms.values()))
    r, terms = team_reward(Reward(kind="outflow", outflow_per_lane=500.0), speeds, False, 1800.0, 4, speeds, speeds)
    assert r == pytest.approx(1800.0 / 2000.0) and terms == {"outflow": r}
    r, _ = team_reward(Reward(kind="desired_velocity"), speeds, True, 0.0, 1, speeds, speeds)
    assert r == 0.0, "a step with a crash earns 0"
    r, _ = team_reward(Reward(kind="desired_velocity", zero_on_crash=False), speeds, True, 0.0, 1, speeds, speeds)
    assert r > 0


@pytest.mark.parametrize("sid", ["figure_eight_1", "grid_0"])
def test_env_desired_velocity_reward_matches_its_snapshot(sid, make_env):
    env = make_env(sid, horizon=40)
    env.reset(seed=2)
    target = env.config.reward.target_velocity
    while env.agents:
        _, rew, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        speeds = env.snapshot.speed
        assert len(speeds) == len(env.snapshot.ids) > 0
        expected = 0.0 if env.snapshot.collisions else desired_velocity(speeds, target)
        agent = env.possible_agents[0]
        terms = infos[agent]["reward_terms"]
        assert terms == {"desired_velocity": pytest.approx(expected), **recovery_terms(env, infos)}
        assert rew[agent] == pytest.approx(sum(terms.values()))


def test_env_merge_reward_matches_its_snapshot(make_env):
    env = make_env("merge_2", horizon=80, reward={"headway_threshold": 3.0})  # 3 s: penalty active
    env.reset(seed=2)
    cfg = env.config.reward
    penalties = []
    while env.agents:
        _, rew, _, _, infos = env.step({a: np.array([1.5], np.float32) for a in env.agents})
        snap, rows = env.snapshot, env.slot_rows
        used = rows[rows >= 0]
        penalty = headway_penalty(snap.cav_speed[used], snap.cav_leader_gap[used], cfg.headway_threshold)
        expected = desired_velocity(snap.speed, cfg.target_velocity) - cfg.headway_weight * penalty
        extra = {k: v.expected for k, v in recovery_terms(env, infos).items()}
        assert rew["cav_0"] == pytest.approx(expected + sum(extra.values()))
        penalties.append(penalty)
    assert max(penalties) > 0


def test_env_bottleneck_reward_counts_arrivals(make_env):
    env = make_env("bottleneck_0", horizon=300, warmup_steps=0)  # the window then covers only episode steps
    env.reset(seed=0)
    arrivals = []
    while env.agents:
        _, rew, _, _, infos = env.step({})
        arrivals.append(len(env.snapshot.arrived))
        window = arrivals[-10:]  # 5 s at 0.5 s per step
        assert infos["cav_0"]["reward_terms"]["outflow"] == pytest.approx(3600 * sum(window) / 5.0 / (500 * 4))
        extra = {k: v.expected for k, v in recovery_terms(env, infos).items()}
        assert rew["cav_0"] == pytest.approx(3600 * sum(window) / 5.0 / (500 * 4) + sum(extra.values()))
    assert sum(arrivals) > 0
