"""Training episodes that start shortly before the first fault and end soon after recovery."""

from __future__ import annotations

import numpy as np

GATED = {"control": {"actions": "on_faults"}}
STALL = [{"kind": "stall", "start": 40.0, "duration": 15.0}]


def speeds(env, seed, steps=None):
    """Per-step speed arrays from reset (``steps`` at most) with no actions."""
    env.reset(seed=seed)
    out = []
    while env.agents and (steps is None or len(out) < steps):
        env.step({})
        out.append(env.snapshot.speed.copy())
    return out


def test_start_before_fault_hands_over_lead_time_early_on_the_same_trajectory(make_env):
    full = make_env("figure_eight_1", faults=STALL, **GATED)
    whole = speeds(full, 3)
    full.close()
    env = make_env("figure_eight_1", faults=STALL, episode={"start": "before_fault", "lead_time": 5.0}, **GATED)
    obs, infos = env.reset(seed=3)
    dt = env.config.step_length
    start = env.episode_step
    assert start == round((40.0 - 5.0) / dt) and not infos["cav_0"]["fault_active"]
    assert set(obs) == set(env.possible_agents)
    rest = []
    while env.agents:
        env.step({})
        rest.append(env.snapshot.speed.copy())
    assert len(rest) == env.config.horizon - start  # then on to the horizon
    assert all(np.array_equal(a, b) for a, b in zip(rest, whole[-len(rest):])), "same trajectory as a full episode"


def test_end_after_recovery_truncates_margin_after_the_window_closes(make_env):
    env = make_env("figure_eight_1", faults=STALL, episode={"start": "at_window", "end": "after_recovery",
                                                            "margin": 4.0}, **GATED)
    _, infos = env.reset(seed=3)
    assert infos["cav_0"]["fault_active"], "handed over as the window opens"
    steps = under = 0
    while env.agents:
        _, _, _, trunc, infos = env.step({})
        steps += 1
        under += infos["cav_0"]["under_control"]
    closed = env.recovery_windows[0].closed
    assert closed is not None and env.episode_step * env.config.step_length == np.float64(closed + 4.0).round(6)
    assert env.episode_step < env.config.horizon and all(trunc.values())
    assert under / steps > 0.5, f"most steps are recovery steps ({under}/{steps})"
