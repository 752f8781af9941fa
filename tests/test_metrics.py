"""Recovery in physical units (suite v5): fault_delay_vh and nominal_gain_vh against the fault-free
twin, on hand-computed cases and on real SUMO episodes (open and closed networks)."""

from __future__ import annotations

import numpy as np
import pytest

from mixedautonomy_env.metrics import closed_delay, open_delay, twin_summary
from mixedautonomy_env.recovery import Twin

NEVER = {"control": {"actions": "never"}}
TWIN_KEYS = ("fault_delay_vh", "nominal_gain_vh", "twin_mean_speed_kmh", "twin_outflow_vph", "twin_vehicle_hours")


# -- hand-computed cases --------------------------------------------------------------------------
def test_open_delay_is_the_area_between_the_cumulative_arrival_curves():
    # twin: one arrival a step; the episode loses two vehicles for a while, then catches up and leads
    twin = np.array([1, 1, 1, 1, 1, 1])
    run = np.array([0, 0, 1, 2, 3, 0])
    # cumulative: twin 1 2 3 4 5 6, run 0 0 1 3 6 6 -> gap 1 2 2 1 -1 0
    delay, gain = open_delay(twin, run, dt=1800.0)  # half an hour per step
    assert delay == pytest.approx((1 + 2 + 2 + 1) * 0.5)
    assert gain == pytest.approx(1 * 0.5), "time gained over the twin is kept apart, never offset"


def test_open_delay_counts_vehicles_held_back_to_the_end():
    # a vehicle that never arrives (held at insertion, or removed after a crash) costs every step after
    delay, gain = open_delay(np.array([0, 1, 0, 0]), np.array([0, 0, 0, 0]), dt=3600.0)
    assert (delay, gain) == (3.0, 0.0)


def test_open_delay_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="twin has 3 steps"):
        open_delay(np.zeros(3, int), np.zeros(4, int), 1.0)


def test_closed_delay_is_the_distance_deficit_at_the_twin_speed():
    speed, count = np.array([10.0, 10.0, 10.0]), np.array([2, 2, 2])  # the twin: 2 vehicles at 10 m/s, 3 s
    # twin: 60 vehicle-metres in 6 vehicle-seconds; the episode drove 45 m: a quarter short
    delay, gain = closed_delay(speed, count, distance_m=45.0, dt=1.0)
    assert delay == pytest.approx(0.25 * 6 / 3600)
    assert gain == 0.0
    delay, gain = closed_delay(speed, count, distance_m=66.0, dt=1.0)
    assert (delay, gain) == (0.0, pytest.approx(0.1 * 6 / 3600))


def test_twin_summary_of_a_hand_built_twin():
    twin = Twin(np.array([10.0, 20.0, 20.0]), np.array([0, 1, 1]), np.array([1, 3, 2]))
    out = twin_summary(twin, steps=2, dt=0.5, closed=False, arrivals=[0, 0], distance_m=0.0)
    assert out["fault_delay_vh"] == pytest.approx(1 * 0.5 / 3600)  # one vehicle behind for one step
    assert out["twin_mean_speed_kmh"] == pytest.approx(3.6 * (10 * 1 + 20 * 3) / 4)
    assert out["twin_outflow_vph"] == pytest.approx(3600 * 1 / 1.0)
    assert out["twin_vehicle_hours"] == pytest.approx(4 * 0.5 / 3600)
    assert twin_summary(Twin(twin.speed, twin.arrivals), 2, 0.5, False, [0, 0], 0.0) == dict.fromkeys(TWIN_KEYS)


# -- real episodes --------------------------------------------------------------------------------
@pytest.mark.parametrize("sid", ["merge_1", "figure_eight_1"])
def test_a_fault_free_episode_equals_its_twin(sid, make_env):
    env = make_env(sid, horizon=150, faults=[], **NEVER)
    env.reset(seed=3)
    while env.agents:
        env.step({})
    m = env.last_episode
    assert m["fault_delay_vh"] == 0.0 and m["nominal_gain_vh"] == 0.0
    assert m["twin_mean_speed_kmh"] == pytest.approx(m["mean_speed_kmh"], rel=1e-12)
    if sid == "merge_1":
        assert m["twin_outflow_vph"] == pytest.approx(m["outflow_vph"])
    else:
        assert m["twin_outflow_vph"] is None, "the closed figure eight has no outflow"


def _episode(env, seed):
    """Per-step arrivals (all, regular) and vehicle-metres of one nominal-control episode."""
    env.reset(seed=seed)
    arrivals, distance = [], 0.0
    while env.agents:
        env.step({})
        arrivals.append(sum("_surge." not in v for v in env.snapshot.arrived))
        distance += float(env.snapshot.speed.sum()) * env.config.step_length
    return np.array(arrivals), distance


def test_open_delay_of_a_stall_by_hand(make_env):
    # a long stall, and a ramp surge whose extra vehicles are left out of the count
    faults = [{"kind": "stall", "start": 20.0, "duration": 60.0, "target": "human"},
              {"kind": "demand_surge", "target": "ramp", "multiplier": 4.0, "start": 10.0, "duration": 60.0}]
    env = make_env("merge_1", horizon=200, faults=faults, **NEVER)
    arrivals, _ = _episode(env, seed=5)
    m, twin, dt = env.last_episode, env.twin, env.config.step_length
    behind = np.cumsum(twin.arrivals) - np.cumsum(arrivals)
    assert m["fault_delay_vh"] == pytest.approx(sum(max(int(b), 0) for b in behind) * dt / 3600)
    assert m["fault_delay_vh"] > 0.05, "a 60-s stall on the one-lane highway holds traffic back"
    assert m["nominal_gain_vh"] == pytest.approx(sum(max(-int(b), 0) for b in behind) * dt / 3600)
    twin_curve, curve = env.arrival_curves()  # the curves the delay is the area between
    assert np.array_equal(twin_curve, np.cumsum(twin.arrivals)) and np.array_equal(curve, np.cumsum(arrivals))


def test_closed_delay_of_a_stall_by_hand(make_env):
    env = make_env("figure_eight_1", horizon=300, faults=[{"kind": "stall", "start": 5.0, "duration": 15.0}],
                   **NEVER)
    _, distance = _episode(env, seed=2)
    m, twin, dt = env.last_episode, env.twin, env.config.step_length
    twin_m = float((twin.speed * twin.count).sum()) * dt
    hours = float(twin.count.sum()) * dt / 3600
    assert m["fault_delay_vh"] == pytest.approx(max(twin_m - distance, 0) / twin_m * hours, rel=1e-9)
    assert m["fault_delay_vh"] > 0, "the ring stands behind a stall"
    assert m["twin_vehicle_hours"] == pytest.approx(hours)
    assert env.arrival_curves() is None, "a closed network has no arrival curves"
