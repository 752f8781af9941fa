"""The expert references: their rules on hand-made observations, and pz-eval --algo expert on SUMO."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mixedautonomy_env as ma
from agents.evaluate import main as pz_eval
from mixedautonomy_env.experts import BottleneckExpert, BottleneckParams, Expert, ExpertParams, expert_for
from mixedautonomy_env.lights import END_GREEN, EXTEND, FOLLOW
from mixedautonomy_env.observations import GAP_SCALE, QUEUE_SCALE, SPEED_SCALE, TIME_SCALE
from mixedautonomy_env.protocol import evaluation_overrides, run_episode


def light(direction=0, shown=20.0, yellow=False, queues=(0, 0, 0, 0)):
    """A light observation: direction, seconds shown, yellow, halting W/S/E/N, speeds (all free)."""
    q = np.asarray(queues, np.float32) / QUEUE_SCALE
    return np.array([direction, shown / TIME_SCALE, float(yellow), *q, 1, 1, 1, 1], np.float32)


def cav(speed, lead_speed, gap, present=True):
    return np.array([speed / SPEED_SCALE, lead_speed / SPEED_SCALE, min(gap, GAP_SCALE) / GAP_SCALE, 0, 1, 0.8, 0.5,
                     0, float(present)], np.float32)


def test_max_pressure_extends_serves_and_waits_out_yellow():
    expert = Expert(ExpertParams(min_green_s=8.0, switch_margin_veh=5.0))
    acts = expert({
        "tl_0": light(0, queues=(0, 4, 0, 3)),          # north-south green with the longer queue: extend
        "tl_1": light(0, queues=(6, 0, 4, 0)),          # east-west waits 10 > 0 + 5: end the green
        "tl_2": light(0, shown=5.0, queues=(6, 0, 4, 0)),  # ... but not before the minimum green
        "tl_3": light(1, yellow=True, queues=(0, 9, 0, 9)),  # yellow: the programme decides
        "tl_4": light(1, queues=(0, 2, 0, 1)),          # east-west green, 3 waiting < margin: programme
    })
    assert acts == {"tl_0": EXTEND, "tl_1": END_GREEN, "tl_2": FOLLOW, "tl_3": FOLLOW, "tl_4": FOLLOW}


def test_cav_rules_brake_early_restart_and_stay_in_bounds():
    p = ExpertParams()
    expert = Expert(p, max_accel=1.5, max_decel=1.5)
    acts = expert({
        "cav_0": cav(20.0, 0.0, 50.0),    # closing at 20 m/s on a stopped leader 50 m ahead: brake early
        "cav_1": cav(0.0, 3.0, 12.0),     # standing, leader pulling away: restart
        "cav_2": cav(15.0, 15.0, 60.0),   # free following: cruise
        "cav_3": cav(0, 0, 0, present=False),
    })
    assert acts["cav_0"][0] == -p.brake_mps2 and acts["cav_1"][0] == p.restart_mps2
    assert acts["cav_2"][0] == pytest.approx(min(p.cruise_mps2, 1.5)) and acts["cav_3"][0] == 0.0
    assert all(a.dtype == np.float32 and a.shape == (1,) for a in acts.values())


def test_pz_eval_runs_the_expert_reference(tmp_path, capsys):
    out = tmp_path / "expert.jsonl"
    pz_eval(["--algo", "expert", "--scenario", "grid_0", "--episodes", "1", "--seed", "3", "--out", str(out)])
    record = json.loads(out.read_text().splitlines()[0])
    assert record["algo"] == "expert" and record["scenario"] == "grid_0" and record["seed"] == 3
    assert record["mean_speed_kmh"] > 0 and "expert" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pz_eval(["--algo", "expert", str(tmp_path / "x.pt"), "--scenario", "grid_0"])


def test_bottleneck_expert_brakes_and_restarts_but_does_not_cruise():
    p = BottleneckParams()
    expert = BottleneckExpert(p)
    acts = expert({
        "cav_0": cav(20.0, 0.0, 50.0),    # closing on a stopped leader: brake early
        "cav_1": cav(0.0, 3.0, 12.0),     # standing, leader pulling away: restart at once
        "cav_2": cav(15.0, 15.0, 60.0),   # free following: nominal (no cruising residual)
        "cav_3": cav(2.0, 2.0, 5.0),      # crawling in a queue: nominal (no holding)
        "cav_4": cav(0, 0, 0, present=False),
    })
    assert acts["cav_0"][0] == -p.brake_mps2 and acts["cav_1"][0] == p.restart_mps2
    assert acts["cav_2"][0] == 0.0 and acts["cav_3"][0] == 0.0 and acts["cav_4"][0] == 0.0


def _episode(scenario, seed, actions, use_expert):
    env = ma.parallel_env(scenario, **evaluation_overrides(scenario, actions=actions))
    try:
        policy = expert_for(env) if use_expert else None
        return type(policy), run_episode(env, policy, seed)
    finally:
        env.close()


def test_expert_for_picks_the_bottleneck_expert_and_it_helps_on_a_tuning_seed():
    kind, expert = _episode("bottleneck_1", 11, "on_faults", True)
    _, none = _episode("bottleneck_1", 11, "never", False)
    assert kind is BottleneckExpert
    # seed 11 (tuning; most seeds are within +-0.05 of none): queue restart wins back a little
    assert expert["fault_delay_vh"] < none["fault_delay_vh"] and expert["crashes"] <= none["crashes"]
    env = ma.parallel_env("grid_0")
    try:
        assert type(expert_for(env)) is Expert
    finally:
        env.close()


def meter(is_open, shown, speed_after_drop):
    """A meter observation: open (1) or closed (0), seconds shown, no yellow, queues 0, the speed on
    edge 4 (after the first drop) as the east reading, the other speeds free."""
    obs = light(direction=int(is_open), shown=shown)
    obs[9] = speed_after_drop / SPEED_SCALE
    return obs


def test_bottleneck_meter_closes_on_congestion_after_the_drop_and_opens_once_it_flows():
    p = BottleneckParams()
    expert = BottleneckExpert(p)
    acts = expert({
        "tl_0": meter(True, 20.0, 3.0),     # open, congested after the drop: close
        "tl_1": meter(True, 4.0, 3.0),      # ... but not before its shortest green
        "tl_2": meter(False, 10.0, 12.0),   # closed, still below the opening speed: stay closed
        "tl_3": meter(False, 10.0, 18.0),   # closed, flowing again: let the red end
        "tl_4": meter(False, 60.0, 3.0),    # closed for its longest red (60 s): let it end
        "tl_5": meter(True, 20.0, 18.0),    # open and flowing: nothing to do
    })
    assert acts == {"tl_0": END_GREEN, "tl_1": FOLLOW, "tl_2": EXTEND, "tl_3": FOLLOW, "tl_4": FOLLOW,
                    "tl_5": FOLLOW}


def test_max_pressure_never_ends_a_green_on_a_stale_reading():
    """A time in state at the observation's cap is a failed light or one released this step: ending
    its green would end the green its programme has just resumed."""
    acts = Expert().light_actions(np.stack([light(0, 30.0, queues=(9, 0, 9, 0)), light(0, 60.0, queues=(9, 0, 9, 0))]))
    assert acts.tolist() == [END_GREEN, FOLLOW]
