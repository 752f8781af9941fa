"""The fault-free twin, windows measured against it, the failed-light detector and the recovery reward
terms, on the real SUMO (issue 9, items 2 and 4)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.config import ConfigError, Recovery
from mixedautonomy_env.recovery import RecoveryTracker, Twin

NEVER = {"control": {"actions": "never"}}
NO_TWIN = {"recovery": {"reference": "pre_fault"}, "reward": {"twin_gap_weight": 0.0}}
env_mod = importlib.import_module("mixedautonomy_env.env")  # the package's `env` is the AEC factory


def run(env, seed, policy=None):
    """One episode: per step (network mean speed, all vehicle speeds, infos of the first agent)."""
    env.reset(seed=seed)
    agent = env.possible_agents[0]
    for i, a in enumerate(env.possible_agents):
        env.action_space(a).seed(seed + i)
    mean, speeds, infos = [], [], []
    while env.agents:
        out = env.step(policy(env) if policy else {})
        mean.append(env.mean_speed)
        speeds.append(env.snapshot.speed.copy())
        infos.append((out[1][agent], out[4][agent]))
    return np.array(mean), speeds, infos


def random_policy(env):
    return {a: env.action_space(a).sample() for a in env.agents}


# -- the twin itself ------------------------------------------------------------------------------
@pytest.mark.parametrize("sid", ["merge_1", "grid_0"])
def test_twin_is_the_fault_free_nominal_run_of_the_seed(sid, make_env):
    faulty = make_env(sid, horizon=200, faults=[{"kind": "stall", "start": 20.0, "duration": 30.0}])
    faulty.reset(seed=7)
    twin = faulty.twin
    assert twin.speed.shape == twin.arrivals.shape == (200,)
    faulty.close()
    plain = make_env(sid, horizon=200, faults=[], **NEVER, **NO_TWIN)
    plain.reset(seed=7)
    mean, arrivals = [], []
    while plain.agents:
        plain.step({})
        mean.append(plain.mean_speed)
        arrivals.append(len(plain.snapshot.arrived))
    assert plain.twin is None, "no twin where neither windows nor the reward use it"
    assert np.array_equal(mean, twin.speed), "step by step, bit for bit"
    assert np.array_equal(np.array(arrivals), twin.arrivals)


@pytest.mark.parametrize("sid", ["merge_1", "grid_0", "figure_eight_1"])
def test_real_episode_is_the_same_with_and_without_a_twin(sid, make_env):
    faults = [{"kind": "stall", "start": 10.0, "duration": 20.0}]
    if sid == "grid_0":
        faults.append({"kind": "signal_failure", "target": "tl_4", "start": 5.0, "duration": 100.0})
    with_twin = make_env(sid, horizon=150, faults=faults)
    runs = [run(with_twin, seed) for seed in (3, 4, 3)]  # the second 3 takes its twin from the cache
    assert with_twin.cached_twins == 2
    with_twin.close()
    without = make_env(sid, horizon=150, faults=faults, **NO_TWIN)
    for (mean, speeds, _), seed in zip(runs, (3, 4, 3)):
        ref_mean, ref_speeds, _ = run(without, seed)
        assert np.array_equal(mean, ref_mean)
        assert all(np.array_equal(a, b) for a, b in zip(speeds, ref_speeds, strict=True))
    # under random actions too (the agents' commands see the same vehicles)
    without.close()
    a = make_env(sid, horizon=80, faults=faults)
    first = run(a, 5, random_policy)[1]
    a.close()
    b = make_env(sid, horizon=80, faults=faults, **NO_TWIN)
    assert all(np.array_equal(x, y) for x, y in zip(first, run(b, 5, random_policy)[1], strict=True))


def test_twin_cache_is_bounded(make_env, monkeypatch):
    monkeypatch.setattr(env_mod, "TWIN_CACHE", 2)
    env = make_env("figure_eight_1", horizon=20)
    for seed in (1, 2, 3):
        env.reset(seed=seed)
    assert env.cached_twins == 2
    first = env.twin
    env.reset(seed=3)
    assert env.twin is first, "a repeated seed reuses the cached twin"


# -- windows against the twin ---------------------------------------------------------------------
@pytest.mark.parametrize("sid, fault, bound", [
    ("merge_0", {"kind": "stall", "start": 60.0, "duration": 20.0}, 40.0),
    ("figure_eight_1", {"kind": "stall", "start": 5.0, "duration": 15.0}, 10.0),  # a stop: 15 s to be detected
])
def test_window_closes_once_back_near_the_twin(sid, fault, bound, make_env):
    below = {"demand": {"inflow": 1200.0}} if sid.startswith("merge") else {}  # near capacity a queue stays
    env = make_env(sid, horizon=300, faults=[fault], **NEVER, **below)
    mean, _, infos = run(env, seed=0)
    cfg, dt = env.config.recovery, env.config.step_length
    (window,) = env.recovery_windows
    end = fault["start"] + fault["duration"]
    assert fault["start"] < window.opened <= end
    assert end + cfg.hold_time - 1e-9 <= window.closed <= end + cfg.hold_time + bound
    k, n = round(window.closed / dt) - 1, round(cfg.speed_window / dt)
    assert mean[k - n + 1:k + 1].mean() >= (1 - cfg.tolerance) * env.twin.speed[k - n + 1:k + 1].mean()
    summary = infos[-1][1]["episode"]
    assert summary["ttr_s"] == pytest.approx(window.closed - window.opened) and summary["nsr"] == 1
    assert summary["window_s"] == pytest.approx(window.ttr)
    assert summary["twin_speed_gap_kmh"] > 0


def test_over_capacity_window_closes_against_the_twin_not_the_pre_fault_level(make_env):
    """bottleneck_1 over capacity (Table 1's 2500 veh/h, Flow HEAD's humans: suite v4) slows fault-free
    from 19 to 4 m/s: 0.8 x the pre-fault speed is never reached again, 0.9 x the twin is (a stall from
    60 s to 100 s)."""
    over = {"demand": {"inflow": 2500.0}, "human": {"accel": 2.6, "decel": 4.5},
            "faults": [{"kind": "stall", "start": 60.0, "duration": 40.0}]}
    twin = make_env("bottleneck_1", **NEVER, **over)
    run(twin, seed=7)
    (w,) = twin.recovery_windows
    assert w.closed is not None and w.closed <= 100.0 + twin.config.recovery.hold_time + 30
    twin.close()
    pre = make_env("bottleneck_1", **NEVER, **NO_TWIN, **over)
    _, _, infos = run(pre, seed=7)
    (p,) = pre.recovery_windows
    assert p.opened == w.opened and p.closed is None
    assert infos[-1][1]["episode"]["window_s"] == pytest.approx(pre.config.horizon * pre.config.step_length - p.opened)
    assert infos[-1][1]["episode"]["twin_speed_gap_kmh"] is None, "no twin computed: None, never NaN"


def test_tracker_by_hand():
    """Synthetic speeds: the twin declines; the run stalls then follows it within 10%."""
    twin = Twin(np.concatenate([np.linspace(20.0, 2.0, 40), np.full(60, 2.0)]), np.zeros(100, np.int64))
    speed = twin.speed * 0.95
    speed[10:20] = 0.0
    out = {}
    for ref in ("twin", "pre_fault"):
        tracker = RecoveryTracker(Recovery(hold_time=5.0, speed_window=3.0, reference=ref, tolerance=0.1), 1.0)
        tracker.reset(twin)
        for k in range(100):
            t = k + 1.0
            tracker.step(t, float(speed[k]), "slow_vehicle" if k == 10 else None, 10 <= k < 20)
        out[ref] = tracker
    (w,) = out["twin"].windows
    assert w.opened == 11.0 and w.closed == 25.0, "hold 5 s after the last active step (20 s), then 3 s back"
    assert out["twin"].summary() == {"ttr_s": 14.0, "nsr": 1, "unrecovered": 0, "window_s": 14.0}
    (p,) = out["pre_fault"].windows
    assert p.closed is None, "0.8 x the pre-fault level (~19 m/s) never comes back"
    tracker = RecoveryTracker(Recovery(reference="pre_fault"), 1.0)
    tracker.reset()
    tracker.step(1.0, 10.0, "crash", True)
    assert tracker.summary() == {"ttr_s": None, "nsr": 0, "unrecovered": 1, "window_s": 0.0}


# -- the failed-light detector --------------------------------------------------------------------
@pytest.mark.parametrize("start", [20.0, 83.0])
def test_stuck_light_fires_within_its_threshold_of_a_signal_failure(start, make_env):
    env = make_env("grid_0", horizon=200, **NEVER,
                   faults=[{"kind": "signal_failure", "target": "tl_4", "start": start, "duration": 150.0}])
    run(env, seed=0)
    stuck = [e for e in env.fault_log if e.kind == "stuck_light"]
    assert stuck, env.fault_log
    delay = stuck[0].time - start
    limit = env.config.detectors.light_stuck_time
    assert limit - 38.0 - 1 <= delay <= limit + 1, "within the threshold (minus what the frozen phase had shown)"
    assert {e.place for e in stuck} == {env.network.spec.lights[4]}
    assert env.recovery_windows[0].opened <= stuck[0].time
    assert delay < env.config.detectors.red_wait_limit


@pytest.mark.parametrize("sid", ["grid_0", "grid_1"])
def test_stuck_light_quiet_fault_free(sid, make_env):
    """Full episodes: the programme (38 s greens) and agents stretching every green to max_green."""
    env = make_env(sid, faults=[])
    for policy in (None, lambda e: dict.fromkeys(e.agents, 1)):
        run(env, seed=1, policy=policy)
        assert [e for e in env.fault_log if e.kind == "stuck_light"] == []
    held = make_env(sid, horizon=150, faults=[], control={"light_action": "switch"})
    run(held, seed=1, policy=lambda e: dict.fromkeys(e.agents, 0))  # agents hold every light on one state
    assert [e for e in held.fault_log if e.kind == "stuck_light"] == []


def test_stuck_light_threshold_is_validated():
    with pytest.raises(ConfigError, match="light_stuck_time .* must exceed control.max_green"):
        ma.load_scenario("grid_0", {"detectors.light_stuck_time": 50.0})
    with pytest.raises(ConfigError, match="recovery.tolerance"):
        ma.load_scenario("merge_0", {"recovery.tolerance": 1.5})
    with pytest.raises(ConfigError, match="crash_weight"):
        ma.load_scenario("merge_0", {"reward.crash_weight": -1.0})


# -- reward terms ---------------------------------------------------------------------------------
def test_crash_penalty_lowers_the_reward_of_a_crash_step(make_env):
    faults = [{"kind": "aggressive_driver", "start": 60.0, "duration": 200.0, "speed_factor": 2.0}]
    env = make_env("merge_0", horizon=90, faults=faults)
    _, _, infos = run(env, seed=0)
    weight = env.config.reward.crash_weight
    assert weight >= 10.0
    crash_steps = 0
    for reward, info in infos:
        terms = info["reward_terms"]
        assert reward == pytest.approx(sum(terms.values()))
        crashes = sum(e.kind == "crash" for e in info["faults"])
        assert terms["crash_penalty"] == -weight * crashes
        if crashes:
            crash_steps += 1
            assert reward <= -weight * crashes + 1.0, "outweighs a full step of speed reward"
    assert crash_steps and infos[-1][1]["episode"]["crashes"] >= crash_steps


@pytest.mark.parametrize("sid", ["figure_eight_1", "merge_1", "bottleneck_0"])
def test_twin_gap_is_zero_fault_free_under_nominal_control(sid, make_env):
    for control in ("never", "on_faults"):
        env = make_env(sid, horizon=200, faults=[], control={"actions": control})
        _, _, infos = run(env, seed=2, policy=random_policy)  # gated: no window, actions never apply
        assert all(info["reward_terms"]["twin_gap"] == 0.0 for _, info in infos)
        assert infos[-1][1]["episode"]["twin_speed_gap_kmh"] == 0.0
        assert infos[-1][1]["episode"]["window_s"] == 0.0
        env.close()


def test_twin_gap_costs_a_stall(make_env):
    env = make_env("figure_eight_1", horizon=300, faults=[{"kind": "stall", "start": 5.0, "duration": 10.0}])
    mean, _, infos = run(env, seed=0)
    gaps = np.array([info["reward_terms"]["twin_gap"] for _, info in infos])
    expected = -env.config.reward.twin_gap_weight * np.maximum(env.twin.speed - mean, 0) / env.twin.speed
    assert np.allclose(gaps, expected) and gaps.min() < 0
    kmh = infos[-1][1]["episode"]["twin_speed_gap_kmh"]
    assert kmh == pytest.approx(3.6 * np.maximum(env.twin.speed - mean, 0).mean())
