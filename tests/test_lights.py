"""Light actions: programme-relative timing (default) and Flow's keep/switch through yellow."""

from __future__ import annotations

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.lights import LightController, LightLayout

# one light, four links: south, west, north, east (the link order SUMO happens to use does not matter)
LAYOUT = LightLayout(("c",), ((True, False, True, False),))


def run(controller, switches, dt=1.0):
    """Apply one switch flag per step; return the signal string shown in each step."""
    shown = "GrGr"
    controller.observe((shown,), dt, reset=True)
    out = []
    for flag in switches:
        shown = controller.command(np.array([flag])).get("c", shown)
        out.append(shown)
        controller.observe((shown,), dt)
    return out


def test_switch_goes_through_yellow_for_yellow_time():
    c = LightController(LAYOUT, yellow_time=3.0)
    shown = run(c, [1, 0, 0, 0, 0])
    assert shown == ["yryr", "yryr", "yryr", "rGrG", "rGrG"]
    assert c.direction[0] == 1 and not c.yellow[0] and c.timer[0] == 2.0


def test_switch_during_yellow_is_ignored_and_keep_keeps():
    c = LightController(LAYOUT, yellow_time=2.0)
    assert run(c, [1, 1, 1, 0, 1, 0, 0]) == ["yryr", "yryr", "rGrG", "rGrG", "ryry", "ryry", "GrGr"]
    assert run(LightController(LAYOUT, 2.0), [0, 0, 0]) == ["GrGr"] * 3


def test_parse_reads_direction_and_yellow():
    assert LAYOUT.parse(0, "GrGr") == (0, False)
    assert LAYOUT.parse(0, "rGrG") == (1, False)
    assert LAYOUT.parse(0, "yryr") == (1, True)  # yellow on north-south: east-west is next
    assert LAYOUT.parse(0, "ryry") == (0, True)


def test_grid_light_switches_in_sumo(make_env):
    env = make_env("grid_0", horizon=20, control={"light_action": "switch"})
    obs, _ = env.reset(seed=0)
    assert obs["tl_4"][0] == 0 and obs["tl_4"][2] == 0  # green north-south, not yellow
    states = []
    for step in range(6):
        obs, *_ = env.step({"tl_4": 1 if step == 0 else 0})
        states.append((env.snapshot.light_state[4], obs["tl_4"][0], obs["tl_4"][2]))
    layout = env.light_layout
    signal = [s for s, _, _ in states]
    assert signal[:3] == [layout.yellow(4, 0)] * 3 and signal[3:] == [layout.green(4, 1)] * 3
    assert [d for _, d, _ in states] == [1] * 6 and [y for _, _, y in states] == [1, 1, 1, 0, 0, 0]
    assert all(s == layout.green(i, 0) for i, s in enumerate(env.snapshot.light_state) if i != 4)


@pytest.mark.parametrize("sid", [s for s in ma.list_scenarios() if s.startswith("grid")])
def test_every_light_agent_switches_exactly_its_own_light(sid, make_env):
    """tl_i drives the light spec.lights[i] (center{i}) and only it, read back from SUMO by name; it
    leaves yellow after yellow_time. Light ids sort as strings in SUMO (center10 before center2)."""
    env = make_env(sid, horizon=40, control={"light_action": "switch"})
    env.reset(seed=0)
    lights, layout = env.network.spec.lights, env.light_layout
    assert lights == tuple(f"center{i}" for i in range(len(lights))) == layout.ids
    yellow = round(env.config.control.yellow_time / env.config.step_length)
    for step in range(len(lights) + yellow + 1):
        env.step({f"tl_{step}": 1} if step < len(lights) else {})
        for i, tl in enumerate(lights):
            shown = env.simulation.call("trafficlight", "getRedYellowGreenState", tl)
            expected = (layout.green(i, 0) if step < i else layout.yellow(i, 0) if step < i + yellow
                        else layout.green(i, 1))
            assert shown == expected, (sid, step, tl)
            assert env.snapshot.light_state[i] == shown


def _programme_run(env, seed, actions_at):
    """Light states (by name, from SUMO) after each step, with ``actions_at(step)`` as the actions."""
    env.reset(seed=seed)
    shown = []
    step = 0
    while env.agents:
        env.step(actions_at(step))
        ids = env.light_layout.ids
        shown.append(tuple(env.simulation.call("trafficlight", "getRedYellowGreenState", tl) for tl in ids))
        step += 1
    return shown


@pytest.mark.parametrize("sid", ["grid_0", "grid_1"])
def test_zero_light_actions_run_the_programme_exactly(sid, make_env):
    never = make_env(sid, horizon=120, faults=[], control={"actions": "never"})
    programme = _programme_run(never, 2, lambda step: {})
    never.close()
    zeros = make_env(sid, horizon=120, faults=[], control={"actions": "always"})
    assert zeros.action_space("tl_0").n == 3
    assert _programme_run(zeros, 2, lambda step: {a: 0 for a in zeros.possible_agents}) == programme
    assert len(set(programme)) > 2, "the programme should have switched"


def test_end_green_respects_min_green_and_the_programme_yellow(make_env):
    env = make_env("grid_0", horizon=40, faults=[], control={"actions": "always", "min_green": 8.0})
    shown = _programme_run(env, 0, lambda step: {"tl_4": 2})  # ask to end the green at every step
    layout = env.light_layout
    states = [s[4] for s in shown]
    # reset leaves the programme 1 s into its first green; the green ends once it has shown 8 s
    first_yellow = states.index(layout.yellow(4, 0))
    assert first_yellow == 7 and all(s == layout.green(4, 0) for s in states[:first_yellow])
    # the programme's yellow (network.tls_yellow, 3 s), then the other green for min_green, then yellow again
    yellow = round(env.config.network.tls_yellow)
    assert states[first_yellow:first_yellow + yellow] == [layout.yellow(4, 0)] * yellow
    green = first_yellow + yellow
    assert states[green:green + 8] == [layout.green(4, 1)] * 8 and states[green + 8] == layout.yellow(4, 1)
    assert all(s[i] == layout.green(i, 0) for s in shown[:30] for i in range(9) if i != 4)  # others untouched


def test_extend_holds_green_up_to_max_green(make_env):
    env = make_env("grid_0", horizon=80, faults=[], control={"actions": "always", "max_green": 55.0})
    states = [s[0] for s in _programme_run(env, 0, lambda step: {"tl_0": 1})]
    layout = env.light_layout
    green = next(i for i, s in enumerate(states) if s != layout.green(0, 0))
    assert green == 54 and states[green] == layout.yellow(0, 0)  # programme: 42 s; extended to 55 s


def test_the_bottleneck_meter_stays_green_unless_closed_and_its_red_holds_every_lane(make_env):
    """Suite v5's ramp meter (network.meter_gap): with no agent acting it is green for good (nominal
    traffic); closed (END_GREEN, then EXTEND) it turns yellow, then red, and the vehicles stop at it in
    every lane, none passing; let go, its red ends and it is green again."""
    env = make_env("bottleneck_1", horizon=160, faults=[], control={"actions": "always"})
    assert env.network.spec.lights == ("meter",) and "tl_0" in env.possible_agents
    state = lambda: env.simulation.call("trafficlight", "getRedYellowGreenState", "meter")  # noqa: E731
    count = lambda edge: env.simulation.call("edge", "getLastStepVehicleNumber", edge)  # noqa: E731
    env.reset(seed=0)
    for _ in range(60):  # 30 s
        env.step({"tl_0": 0})
        assert state() == "GGGG"
    env.step({"tl_0": 2})  # end the green
    assert state() == "yyyy"
    shown = []
    for _ in range(80):  # 40 s closed
        env.step({"tl_0": 1})
        shown.append(state())
    red = shown.index("rrrr")
    assert set(shown[:red]) == {"yyyy"} and red <= 6, "the programme's 3-s yellow, then red"
    assert set(shown[red:]) == {"rrrr"} and count("3_meter") == 0, "no vehicle passes the red"
    halting = env.simulation.call("edge", "getLastStepHaltingNumber", "3")
    assert halting >= 8, f"the queue at the red: {halting} halting vehicles"
    for _ in range(4):
        env.step({"tl_0": 0})
    assert state() == "GGGG"
