"""Light switching: keep, or switch through yellow for yellow_time, as in Flow's grid."""

from __future__ import annotations

import numpy as np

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
    env = make_env("grid_0", horizon=20)
    obs, _ = env.reset(seed=0)
    assert obs["tl_4"][0] == 0 and obs["tl_4"][2] == 0  # green north-south, not yellow
    states = []
    for step in range(6):
        obs, *_ = env.step({"tl_4": 1 if step == 0 else 0})
        states.append((env._snap.light_state[4], obs["tl_4"][0], obs["tl_4"][2]))
    layout = env._lights.layout
    signal = [s for s, _, _ in states]
    assert signal[:3] == [layout.yellow(4, 0)] * 3 and signal[3:] == [layout.green(4, 1)] * 3
    assert [d for _, d, _ in states] == [1] * 6 and [y for _, _, y in states] == [1, 1, 1, 0, 0, 0]
    assert all(s == layout.green(i, 0) for i, s in enumerate(env._snap.light_state) if i != 4)
