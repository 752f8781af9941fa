"""Fault injection, detection, recovery windows and the act-only-on-faults gate, on the real SUMO."""

from __future__ import annotations

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.config import ConfigError

GATED = {"control": {"actions": "on_faults"}}


def run(env, seed=0, policy=None):
    """One episode; returns the infos of every step."""
    env.reset(seed=seed)
    steps = []
    while env.agents:
        actions = policy(env) if policy else {}
        steps.append(env.step(actions)[4])
    return steps


def kinds(env) -> set[str]:
    return {e.kind for e in env.fault_log}


@pytest.mark.parametrize("sid, fault, expected", [
    ("merge_0", {"kind": "stall", "start": 60.0, "duration": 30.0}, {"slow_vehicle"}),
    ("merge_1", {"kind": "hard_brake", "start": 60.0, "duration": 15.0}, {"slow_vehicle"}),
    ("merge_1", {"kind": "aggressive_driver", "start": 60.0, "duration": 60.0}, {"crash"}),
    ("grid_0", {"kind": "signal_failure", "target": "tl_4", "start": 20.0, "duration": 150.0}, {"slow_vehicle"}),
    ("merge_1", {"kind": "demand_surge", "target": "ramp", "multiplier": 6.0, "start": 60.0, "duration": 120.0},
     {"slow_vehicle", "throughput_drop"}),
    ("figure_eight_1", {"kind": "stall", "start": 20.0, "duration": 15.0}, {"slow_vehicle"}),
])
def test_each_injector_makes_its_detector_fire(sid, fault, expected, make_env):
    env = make_env(sid, faults=[fault], horizon=220 if sid != "figure_eight_1" else 500, **GATED)
    run(env)
    assert env.injection_log and env.injection_log[0].kind == fault["kind"]
    assert kinds(env) & expected, f"{fault['kind']} fired {kinds(env)}"
    first = min(e.time for e in env.fault_log)
    assert first >= fault["start"], "nothing fires before the fault"


@pytest.mark.parametrize("sid", ["figure_eight_1", "merge_1", "grid_1", "bottleneck_0", "bottleneck_unseen"])
def test_fault_free_episodes_fire_nothing(sid, make_env):
    env = make_env(sid, faults=[], **GATED)
    for seed in (0, 1):
        infos = run(env, seed)
        assert env.fault_log == [] and env.injection_log == []
        assert not any(i["cav_0" if "cav_0" in i else "tl_0"]["fault_active"] for i in infos)
        assert env.last_episode["crashes"] == 0 and env.last_episode["nsr"] == 0


def test_default_schedules_produce_faults_in_most_episodes(make_env):
    for sid in ("figure_eight_0", "merge_2", "grid_0", "bottleneck_1"):
        env = make_env(sid, **GATED)
        hits = 0
        for seed in range(4):
            run(env, seed)
            hits += bool(env.fault_log)
        assert hits >= 3, sid
        env.close()


def test_same_seed_same_fault_log(make_env):
    a, b = make_env("merge_2", **GATED), make_env("merge_2", **GATED)
    logs = []
    for env, seed in ((a, 3), (b, 3), (a, 4)):
        run(env, seed)
        logs.append((list(env.injection_log), list(env.fault_log), env.recovery_windows))
    assert logs[0] == logs[1]
    assert logs[0][0] != logs[2][0], "another seed draws other faults"


def test_recovery_window_closes_and_ttr_is_open_to_close(make_env):
    env = make_env("merge_0", faults=[{"kind": "stall", "start": 60.0, "duration": 20.0}], horizon=400,
                   demand={"inflow": 1200.0}, **GATED)  # below capacity: the queue is gone well before 400 s
    infos = run(env)
    active = [i["cav_0"]["fault_active"] for i in infos]
    opened = active.index(True)
    closed = opened + active[opened:].index(False)
    dt = env.config.step_length
    window = env.recovery_windows[0]
    assert window.opened == pytest.approx((opened + 1) * dt) and window.closed == pytest.approx((closed + 1) * dt)
    assert window.ttr == pytest.approx((closed - opened) * dt)
    summary = infos[-1]["cav_0"]["episode"]
    closed_ttrs = [w.ttr for w in env.recovery_windows if w.closed is not None]
    assert summary["ttr_s"] == pytest.approx(np.mean(closed_ttrs)) and summary["nsr"] == len(closed_ttrs)
    assert summary["unrecovered"] == sum(w.closed is None for w in env.recovery_windows)


def test_gate_holds_actions_back_outside_windows(make_env):
    def brake(env):
        return {a: np.array([-1.5], np.float32) for a in env.agents}

    plain = make_env("merge_1", faults=[], horizon=150, **GATED)
    run(plain, seed=2)
    nominal = plain.state()
    infos = run(plain, seed=2, policy=brake)
    assert np.array_equal(plain.state(), nominal), "no window: actions are not applied"
    assert not any(i["cav_0"]["under_control"] for i in infos)
    assert plain.last_episode["recovery_steps"] == 0
    plain.close()

    faulty = make_env("merge_1", faults=[{"kind": "stall", "start": 40.0, "duration": 30.0}], horizon=150, **GATED)
    infos = run(faulty, seed=2, policy=brake)
    under = [i["cav_0"]["under_control"] for i in infos]
    active = [i["cav_0"]["fault_active"] for i in infos]
    assert any(under) and not all(under)
    assert under[1:] == active[:-1], "actions apply exactly in steps that start inside a window"
    assert faulty.last_episode["recovery_steps"] == sum(under)


def test_gated_grid_lights_run_their_programme_until_a_window(make_env):
    env = make_env("grid_0", faults=[], horizon=120, **GATED)
    env.reset(seed=0)
    states = []
    for _ in range(120):
        env.step({f"tl_{i}": 1 for i in range(9)})  # switch requests are ignored
        states.append(env.snapshot.light_state[0])
    assert len(set(states)) == 4, "the static programme cycles through its 4 phases"


def test_metrics_agree_with_sumo_and_by_hand(make_env):
    env = make_env("merge_1", faults=[{"kind": "aggressive_driver", "start": 100.0, "duration": 60.0}], horizon=300)
    env.reset(seed=1)
    before = len(env.snapshot.departed)
    speeds, arrived, removed, rewards = [], 0, 0, 0.0
    while env.agents:
        _, rew, _, _, infos = env.step({})
        speeds.append(env.snapshot.speed.copy())
        arrived += len(env.snapshot.arrived)
        removed += len(env.snapshot.removed)
        rewards += rew["cav_0"]
    m = infos["cav_0"]["episode"]
    stat = lambda key: int(env.simulation.call("simulation", "getParameter", "", f"stats.{key}"))  # noqa: E731
    assert m["departed"] + before == stat("vehicles.inserted")
    assert stat("vehicles.inserted") - stat("vehicles.running") == arrived + removed
    crashed = {v for e in env.fault_log if e.kind == "crash" for v in e.vehicles}
    assert removed == len(crashed - set(env.snapshot.ids)), "crashed vehicles are taken out, not counted as arrived"
    assert m["arrived"] == arrived and m["crashes"] == stat("safety.collisions") >= 1
    hours = 300 * env.config.step_length / 3600
    assert m["outflow_vph"] == pytest.approx(arrived / hours)
    assert m["inflow_vph"] == pytest.approx(m["departed"] / hours)
    allv = np.concatenate(speeds)
    assert m["mean_speed_kmh"] == pytest.approx(3.6 * allv.mean())
    assert m["speed_cv"] == pytest.approx(allv.std() / allv.mean())
    assert m["episode_return"] == pytest.approx(rewards)
    assert m["throughput_efficiency"] == pytest.approx(m["outflow_vph"] / m["inflow_vph"])
    assert 100 < m["co2_g_per_km"] < 600, "CO2 of a petrol passenger car in congested traffic"
    assert m["fuel_ml_per_km"] == pytest.approx(m["co2_g_per_km"] / 3.08 / 0.745, rel=0.02)


def test_sensor_noise_perturbs_accelerations(make_env):
    plain = make_env("merge_0", faults=[], horizon=60)
    noisy = make_env("merge_0", faults=[{"kind": "sensor_noise", "duration": float("inf"), "sigma": 0.5}],
                     horizon=60)
    plain.reset(seed=0)
    noisy.reset(seed=0)
    for _ in range(60):
        plain.step({})
        noisy.step({})
    assert not np.array_equal(plain.state(), noisy.state())
    assert noisy.fault_log == [] and noisy.injection_log[0].kind == "sensor_noise"


def test_fault_config_errors():
    with pytest.raises(ConfigError, match=r"faults\[0\].kind must be one of \[.*'stall'"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "meteor", "duration": 3.0}]})
    with pytest.raises(ConfigError, match=r"faults\[0\] \(stall\): duration must be > 0 s, got -5"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "stall", "duration": -5.0}]})
    with pytest.raises(ConfigError, match="detectors.slow_speed must be a number, got str"):
        ma.load_scenario("merge_0", {"detectors.slow_speed": "fast"})
    with pytest.raises(ConfigError, match="missing required config key 'faults\\[0\\].duration'"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "stall"}]})
    with pytest.raises(ConfigError, match="no traffic lights"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "signal_failure", "duration": 3.0}]})
    meter_failure = {"faults": [{"kind": "signal_failure", "target": "tl_0", "duration": 3.0}]}
    assert ma.load_scenario("bottleneck_1", meter_failure).faults[0].kind == "signal_failure"  # its ramp meter
    with pytest.raises(ConfigError, match="no traffic lights"):
        ma.load_scenario("bottleneck_1", {**meter_failure, "network.meter_gap": 0.0})
    with pytest.raises(ConfigError, match="closed network has no inflow"):
        ma.load_scenario("figure_eight_0", {"faults": [{"kind": "demand_surge", "duration": 3.0}]})
    with pytest.raises(ConfigError, match="start_window must be"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "stall", "duration": 3.0, "start_window": [5.0, 1.0]}]})


def test_infos_carry_fault_fields_and_the_episode_summary(make_env):
    env = make_env("figure_eight_1", horizon=400, faults=[{"kind": "stall", "start": 5.0, "duration": 20.0}])
    infos = run(env)
    fired = [e for i in infos for e in i["cav_0"]["faults"]]
    assert fired == env.fault_log and fired
    assert all(set(i["cav_3"]) >= {"present", "fault_active", "under_control", "faults", "reward_terms"}
               for i in infos)
    summary = infos[-1]["cav_3"]["episode"]
    assert set(ma.metrics.METRICS) <= set(summary) and summary is env.last_episode
    assert "episode" not in infos[-2]["cav_3"]
    assert summary["throughput_efficiency"] is None, "a closed network has no inflow: no value (None, not NaN)"


def test_never_mode_is_the_no_recovery_reference(make_env):
    faults = [{"kind": "stall", "start": 5.0, "duration": 60.0}]
    env = make_env("grid_0", faults=faults, horizon=150, control={"actions": "never"})
    infos = run(env, seed=1, policy=lambda e: {a: 1 for a in e.agents})  # switch requests everywhere
    assert any(i["tl_0"]["fault_active"] for i in infos), "a window opens"
    assert not any(i["tl_0"]["under_control"] for i in infos)
    env.close()
    reference = make_env("grid_0", faults=faults, horizon=150, control={"actions": "never"})
    run(reference, seed=1)
    programme = make_env("grid_0", faults=[], horizon=150, control={"actions": "never"})
    run(programme, seed=1)
    assert reference.snapshot.light_state[0] == programme.snapshot.light_state[0], "lights keep their programme"


def _aggressive(*starts: float) -> list[dict]:
    return [{"kind": "aggressive_driver", "start": s, "duration": 200.0, "speed_factor": 2.0} for s in starts]


@pytest.mark.parametrize("sid, overrides", [
    ("figure_eight_0", {"horizon": 150, "faults": _aggressive(5.0)}),
    ("merge_0", {"horizon": 90, "faults": _aggressive(60.0)}),
    ("grid_0", {"horizon": 80, "faults": _aggressive(30.0, 60.0), "control": {"actions": "never"}}),
    ("bottleneck_0", {"horizon": 140, "faults": _aggressive(50.0)}),
])
def test_crashed_vehicles_leave_within_collision_stoptime(sid, overrides, make_env):
    """Every vehicle in a collision stands still and is gone collision_stoptime s later, reported as
    removed (not arrived); on the figure eight it was left standing to the horizon before."""
    env = make_env(sid, **overrides)
    stand = env.config.sumo.collision_stoptime
    env.reset(seed=0)
    crashed: dict[str, float] = {}
    removed: set[str] = set()
    while env.agents:
        env.step({})
        snap = env.snapshot
        for c in snap.collisions:
            crashed.setdefault(c.collider, c.time)
            crashed.setdefault(c.victim, c.time)
        removed.update(snap.removed)
        assert not set(snap.arrived) & set(crashed), "a crashed vehicle was counted as an arrival"
        for vid, speed in zip(snap.ids, snap.speed):
            if vid in crashed:
                assert snap.time - crashed[vid] < stand - 1e-6, f"{vid} still there {snap.time - crashed[vid]:.1f} s"
                if snap.time - crashed[vid] >= 2 * env.config.step_length:
                    assert speed == 0.0, f"crashed {vid} moves at {speed} m/s"
    assert crashed, "the schedule should have caused a crash"
    assert removed == {v for v, t in crashed.items() if t + stand <= snap.time + 1e-6}


def test_emissions_off_leaves_the_trajectory_and_gives_no_co2(make_env):
    """sumo.emissions = false (training) skips SUMO's emission totals: same traffic, CO2/fuel None."""
    summaries = []
    for emissions in (True, False):
        env = make_env("merge_0", horizon=120, sumo={"emissions": emissions})
        run(env, seed=2)
        summaries.append(env.last_episode)
        env.close()
    on, off = summaries
    assert on["co2_g_per_km"] > 0 and off["co2_g_per_km"] is None and off["fuel_ml_per_km"] is None
    assert {k: v for k, v in on.items() if k not in ("co2_g_per_km", "fuel_ml_per_km")} == \
        {k: v for k, v in off.items() if k not in ("co2_g_per_km", "fuel_ml_per_km")}


def test_a_stall_is_a_sumo_stop_that_traffic_passes_and_nothing_teleports(make_env):
    env = make_env("bottleneck_1", horizon=200, faults=[{"kind": "stall", "start": 30.0, "duration": 40.0,
                                                        "target": "human"}], control={"actions": "never"})
    env.reset(seed=4)
    sim, dt = env.simulation, env.config.step_length
    stopped, lanes, teleports, passed = [], set(), 0, 0
    while env.agents:
        env.step({})
        t = env.episode_step * dt
        teleports += sim.call("simulation", "getStartingTeleportNumber")
        log = [i for i in env.injection_log if i.kind == "stall"]
        if log and log[0].target in env.snapshot.ids:
            vid = log[0].target
            stopped.append((t, sim.call("vehicle", "isStopped", vid)))
            if 45.0 <= t < 69.0:
                lanes.add(sim.call("vehicle", "getLaneID", vid))
                passed += len(env.snapshot.arrived)
    assert teleports == 0
    during = [s for t, s in stopped if 45.0 <= t < 69.0]  # it comes to rest at its stop within 15 s
    assert during and all(during), "a stalled vehicle stands at a SUMO stop (not a setSpeed hold)"
    assert len(lanes) == 1, "in its lane"
    assert not any(s for t, s in stopped if t >= 71.0), "and is resumed when the fault ends"
    assert passed > 5, "traffic behind it moves to the other lanes and goes on leaving the network"


def test_a_lane_block_closes_one_lane_and_traffic_uses_the_other(make_env):
    env = make_env("bottleneck_1", horizon=300, control={"actions": "never"},
                   faults=[{"kind": "lane_block", "edges": ["4"], "start": 60.0, "duration": 50.0}])
    env.reset(seed=1)
    sim, dt, inside, after = env.simulation, env.config.step_length, [], []
    while env.agents:
        env.step({})
        t = env.episode_step * dt
        (lane,) = {i.target for i in env.injection_log if i.kind == "lane_block"} or {None}
        if lane is not None and 70.0 <= t < 110.0:
            inside.append((sim.call("lane", "getDisallowed", lane), sim.call("lane", "getLastStepVehicleNumber", lane)))
        elif lane is not None and t >= 111.0:
            after.append(sim.call("lane", "getDisallowed", lane))
    assert lane in ("4_0", "4_1")
    assert all("passenger" in dis for dis, _ in inside), "closed for its duration"
    counts = [n for _, n in inside]
    assert all(b <= a for a, b in zip(counts, counts[1:])), "no vehicle enters it; those on it leave or wait"
    assert after and not any(after), "and open again"
    assert env.last_episode["fault_delay_vh"] > 0.1, "half the capacity for 50 s: a queue"


def test_lane_block_needs_a_multi_lane_edge():
    with pytest.raises(ConfigError, match=r"lane_block\): no multi-lane edge in this network"):
        ma.load_scenario("merge_0", {"faults": [{"kind": "lane_block", "duration": 5.0}]})
    with pytest.raises(ConfigError, match=r"is not a lane of a multi-lane edge .*did you mean '4_"):
        ma.load_scenario("bottleneck_0", {"faults": [{"kind": "lane_block", "duration": 5.0, "target": "4_9"}]})
    with pytest.raises(ConfigError, match=r"edges \['7'\] is not a non-exit edge"):
        ma.load_scenario("bottleneck_0", {"faults": [{"kind": "stall", "duration": 5.0, "edges": ["7"]}]})
