"""control.cav_action: "residual" CAV actions (on top of IDM; 0 = no command) and Flow's "absolute" ones.

Every episode is fault-free (faults=[]) and seeded, on real SUMO.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixedautonomy_env.kernel import CarFollowing, idm_speed, safe_speed

CAV = CarFollowing(accel=2.6, decel=4.5, emergency_decel=9.0, tau=1.0, min_gap=2.5, delta=4.0)


def rollout(make_env, sid: str, value: float, seed: int = 0, **overrides) -> dict:
    """One episode with action ``value`` (m/s^2) for every CAV agent at every step."""
    env = make_env(sid, faults=[], **overrides)
    env.reset(seed=seed)
    speeds, cavs, collisions = [], [], 0
    while env.agents:
        env.step({a: np.array([value], np.float32) for a in env.agents if a.startswith("cav")})
        snap = env.snapshot
        speeds.append((snap.ids, snap.speed.copy()))
        cavs.append(dict(zip(snap.cav_ids, snap.cav_speed.tolist())))
        collisions += len(snap.collisions)
    out = {"speeds": speeds, "cavs": cavs, "collisions": collisions, "kmh": env.last_episode["mean_speed_kmh"]}
    env.close()
    return out


def cav_speed_gap(a: dict, b: dict) -> tuple[float, float]:
    """Max and mean |speed difference| (m/s) of the CAVs present in both runs, over all steps."""
    diffs = [abs(x[v] - y[v]) for x, y in zip(a["cavs"], b["cavs"]) for v in x.keys() & y.keys()]
    return max(diffs), float(np.mean(diffs))


@pytest.mark.parametrize("sid", ["figure_eight_1", "merge_1"])
def test_zero_residual_is_exactly_the_no_recovery_run(make_env, sid):
    none = rollout(make_env, sid, 0.0, **{"control.actions": "never"})
    zero = rollout(make_env, sid, 0.0, **{"control.actions": "always"})
    assert len(none["speeds"]) == len(zero["speeds"])
    for (ids_a, v_a), (ids_b, v_b) in zip(none["speeds"], zero["speeds"]):
        assert ids_a == ids_b and np.array_equal(v_a, v_b)


# Measured on suite v5 (seed 0 of both, SUMO 1.28, 2026-12-22): figure_eight_1 max 0.088, mean 0.0081 m/s;
# merge_1 max 0.379, mean 0.0051 m/s. The Python IDM matches SUMO's to < 1e-6 m/s per step away from
# junctions; what is left comes from a one-substep lag where SUMO starts braking for something it alone
# sees (a junction, a merging vehicle), and on the merge from its gap-acceptance decisions, which amplify
# any tiny change (nominal SUMO with the CAVs' accel 0.05% higher: figure_eight_1 max 0.132, mean 0.0141;
# merge_1 max 0.012, mean 0.0012 m/s). The bounds are about 1.6x the measured values, on the first seed.
@pytest.mark.parametrize(("sid", "seed", "max_gap", "mean_gap"),
                         [("figure_eight_1", 0, 0.15, 0.013), ("merge_1", 0, 0.6, 0.008)])
def test_tiny_residual_tracks_the_no_recovery_run(make_env, sid, seed, max_gap, mean_gap):
    quiet = {"human.accel_noise": 0.0}  # Flow's human noise (figure eight) amplifies any change; this is about IDM
    none = rollout(make_env, sid, 0.0, seed, **{"control.actions": "never"}, **quiet)
    tiny = rollout(make_env, sid, 1e-3, seed, **quiet)
    worst, mean = cav_speed_gap(none, tiny)
    print(f"{sid} seed {seed}: residual 1e-3 m/s^2 vs none: max {worst:.4f} m/s, mean {mean:.5f} m/s")
    assert worst < max_gap and mean < mean_gap
    assert tiny["collisions"] == none["collisions"] == 0


def test_positive_residual_drives_faster_than_idm_without_crashes(make_env):
    # measured: none 17.38 km/h, +1 m/s^2 18.67 km/h (0 collisions each); "absolute" +3: 17.38 km/h
    none = rollout(make_env, "figure_eight_1", 0.0, **{"control.actions": "never"})
    plus = rollout(make_env, "figure_eight_1", 1.0)
    print(f"figure_eight_1: none {none['kmh']:.2f} km/h, residual +1 {plus['kmh']:.2f} km/h")
    assert plus["kmh"] > none["kmh"] + 1.0
    assert plus["collisions"] <= none["collisions"]


def test_max_residual_on_the_merge_stays_crash_free(make_env):
    # measured: none 27.58 km/h, +1.5 m/s^2 29.67 km/h, 0 collisions each
    none = rollout(make_env, "merge_1", 0.0, **{"control.actions": "never"})
    plus = rollout(make_env, "merge_1", 1.5)
    print(f"merge_1: none {none['kmh']:.2f} km/h, residual +1.5 {plus['kmh']:.2f} km/h, "
          f"collisions {none['collisions']} / {plus['collisions']}")
    assert plus["collisions"] <= none["collisions"] and plus["collisions"] == 0
    assert plus["kmh"] > none["kmh"]


def test_absolute_actions_are_capped_at_idm(make_env):
    none = rollout(make_env, "figure_eight_1", 0.0, **{"control.actions": "never"})
    absolute = rollout(make_env, "figure_eight_1", 3.0, **{"control.cav_action": "absolute"})
    assert abs(absolute["kmh"] - none["kmh"]) < 0.2


def test_speed_modes_are_restored_when_commands_stop(make_env):
    env = make_env("figure_eight_1", faults=[])
    env.reset(seed=0)
    plus = {a: np.array([1.0], np.float32) for a in env.possible_agents if a.startswith("cav")}
    cavs = env.snapshot.cav_ids
    modes = lambda: {env.simulation.call("vehicle", "getSpeedMode", v) for v in cavs}  # noqa: E731
    assert modes() == {1}
    seen = set()
    for _ in range(20):
        env.step(plus)
        seen |= modes()
    assert 0 in seen, "a commanded CAV has its safe-speed bit cleared"
    env.step({})
    assert modes() == {1}, "the first step without a residual gives back the configured mode"


def test_idm_speed_matches_the_idm_formula():
    v, v0, dt = 10.0, 30.0, 0.1
    free = CAV.accel * (1 - (v / v0) ** CAV.delta)  # no leader: no interaction term
    assert idm_speed(CAV, v, v0, dt) == pytest.approx(v + free * dt, abs=1e-9)
    gap, v_lead = 20.0, 8.0
    s_star = CAV.min_gap + v * CAV.tau + v * (v - v_lead) / (2 * math.sqrt(CAV.accel * CAV.decel))
    a = CAV.accel * (1 - (v / v0) ** CAV.delta - (s_star / gap) ** 2)
    assert idm_speed(CAV, v, v0, dt, gap, v_lead) == pytest.approx(v + a * dt)
    assert idm_speed(CAV, v, v0, dt, 0.5, 0.0) == pytest.approx(v - CAV.emergency_decel * dt)  # SUMO's bound


def test_safe_speed_stops_behind_a_braking_leader():
    for dt, decel, lead_decel in [(0.5, 4.5, 4.5), (0.1, 4.5, 7.5), (1.0, 7.5, 7.5)]:
        for gap, v_lead in [(10.0, 0.0), (20.0, 20.0), (5.0, 10.0), (40.0, 30.0), (1.0, 3.0)]:
            v = safe_speed(gap, v_lead, decel, lead_decel, dt)
            assert v > 0
            # Euler steps: the follower drives one step at v while the leader starts braking, then
            # both brake until they stop; the gap beyond minGap never drops below the margin
            x_f, x_l, vf, vl = v * dt, max(v_lead - lead_decel * dt, 0.0) * dt, v, max(v_lead - lead_decel * dt, 0.0)
            closest = gap + x_l - x_f
            while vf > 0 or vl > 0:
                vf, vl = max(vf - decel * dt, 0.0), max(vl - lead_decel * dt, 0.0)
                x_f, x_l = x_f + vf * dt, x_l + vl * dt
                closest = min(closest, gap + x_l - x_f)
            assert closest >= 0.5 - 1e-9, (dt, gap, v_lead, v)
    assert safe_speed(0.2, 0.0, 4.5, 4.5, 0.5) == 0.0  # closer than the margin: stop
