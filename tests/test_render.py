"""rgb_array rendering: a top-down numpy picture with a header (scenario, clock, window, faults), speed
colours, CAV and human shapes, signals, fault markers and a legend; no display."""

from __future__ import annotations

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.render import BACKGROUND, FAULT, SIGNAL, Overlay, overlay


def _is(img: np.ndarray, colour) -> np.ndarray:
    return (img == np.asarray(colour, np.uint8)).all(axis=-1)


def test_rgb_array_frames_show_vehicles_and_lights():
    env = ma.parallel_env("grid_0", horizon=30, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        empty = env.renderer
        for _ in range(20):
            env.step({})
        frame = env.render()
        r = env.renderer
        assert empty is None and frame.dtype == np.uint8 and frame.shape == (r.height, r.width, 3)
        assert (frame != BACKGROUND).any(axis=2).mean() > 0.01
        changed = (frame != r.base).any(axis=2)
        assert changed[r.top:r.top + r.map_height].sum() > 50, "vehicles and signals are drawn over the lanes"
        assert _is(frame, SIGNAL["G"]).any() and _is(frame, SIGNAL["r"]).any(), "green and red signals are drawn"
        assert not _is(frame[:r.top + r.map_height], FAULT).any(), "nothing marked (but in the legend): no fault"
    finally:
        env.close()


def test_render_without_mode_returns_none(make_env):
    env = make_env("merge_0", horizon=5)
    env.reset(seed=0)
    assert env.render() is None


def test_header_shows_the_clock_and_the_window_state():
    env = ma.parallel_env("figure_eight_1", horizon=40, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        env.step({})
        early = env.render()
        for _ in range(10):
            env.step({})
        late = env.render()
        r = env.renderer
        header = slice(0, r.top)
        assert early.shape == late.shape
        assert (early[header] != late[header]).any(), "the clock is drawn"
        # the same vehicles at other header facts: only the header changes, and as each fact says
        vehicles, lights = env.simulation.positions(), env.snapshot.light_state
        at = {t: r.draw(vehicles, lights, Overlay("figure_eight_1", t)) for t in (1.0, 2.0)}
        assert (at[1.0][header] != at[2.0][header]).any()
        assert (at[1.0][r.top:] == at[2.0][r.top:]).all()
        shut = r.draw(vehicles, lights, Overlay("figure_eight_1", 5.0))
        open_ = r.draw(vehicles, lights, Overlay("figure_eight_1", 5.0, window_opened=3.2, window_cause="slow_vehicle"))
        assert not _is(shut[header], FAULT).any(), "no window: said in grey"
        assert _is(open_[header], FAULT).any(), "an open window: said in magenta"
        assert (shut[r.top:] == open_[r.top:]).all(), "no border: the window is a label"
    finally:
        env.close()


def test_cav_and_human_at_the_same_speed_look_different():
    env = ma.parallel_env("merge_1", horizon=5, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        env.render()
        r = env.renderer
        xy = np.array([[r.origin[0] + 200.0 / r.scale, r.origin[1] + (r.map_height / 2) / r.scale]])
        marks = {}
        for vtype in ("human", "cav"):
            img = r.draw({"ids": ("v",), "xy": xy, "speed": np.array([12.0]), "type": (vtype,)}, ())
            marks[vtype] = (img != r.draw({"ids": (), "xy": np.zeros((0, 2)), "speed": np.zeros(0), "type": ()},
                                          ()))[r.top:].any(axis=2)
        assert marks["human"].any() and marks["cav"].any()
        assert (marks["human"] != marks["cav"]).any() and marks["cav"].sum() > marks["human"].sum()
    finally:
        env.close()


def _frames_at(sid: str, faults: list[dict], steps: int, seed: int = 0):
    env = ma.parallel_env(sid, horizon=steps + 5, render_mode="rgb_array", faults=faults,
                          control={"actions": "never"})
    try:
        env.reset(seed=seed)
        for _ in range(steps):
            env.step({})
        return env.render(), overlay(env), env.renderer, env.simulation.positions()
    finally:
        env.close()


@pytest.mark.parametrize(("sid", "fault", "steps"), [
    ("figure_eight_1", {"kind": "stall", "start": 1.0, "duration": 30.0}, 30),
    ("grid_0", {"kind": "signal_failure", "target": "tl_4", "start": 2.0, "duration": 60.0}, 5),
    ("bottleneck_1", {"kind": "lane_block", "start": 2.0, "duration": 60.0}, 8),
])
def test_an_active_fault_is_marked_on_its_target(sid, fault, steps):
    plain, none, _, _ = _frames_at(sid, [], steps)
    marked, info, r, vehicles = _frames_at(sid, [fault], steps)
    assert none.faults == () and [m.kind for m in info.faults] == [fault["kind"]]
    assert not _is(plain[:r.top + r.map_height], FAULT).any()
    ring = _is(marked[r.top:r.top + r.map_height], FAULT)
    assert ring.sum() > 40, "the marker is drawn on the map"
    target = info.faults[0].target
    if target in vehicles["ids"]:  # the ring is around the faulted vehicle
        rows, cols = r._pixels(vehicles["xy"][list(vehicles["ids"]).index(target)])
        near = np.zeros_like(ring)
        near[max(rows[0] - 12, 0):rows[0] + 13, max(cols[0] - 12, 0):cols[0] + 13] = True
        assert (ring & near).sum() > 30, "a ring around it"
        assert (ring & ~near).sum() > 20, "and its kind written beside it"
    assert _is(marked[:r.top], FAULT).any(), "the header names the fault"


def test_same_seed_same_frames_and_rendering_changes_nothing():
    def run(render: bool):
        env = ma.parallel_env("figure_eight_1", horizon=40, render_mode="rgb_array" if render else None,
                              faults=[{"kind": "stall", "start": 1.0, "duration": 30.0}])
        try:
            env.reset(seed=3)
            frames, speeds = [], []
            for k in range(35):
                env.step({})
                speeds.append(env.mean_speed)
                if render and k % 7 == 0:
                    frames.append(env.render())
            return frames, speeds
        finally:
            env.close()

    first, speeds = run(True)
    again, speeds_again = run(True)
    _, unrendered = run(False)
    assert len(first) == 5 and all(np.array_equal(a, b) for a, b in zip(first, again))
    assert speeds == speeds_again == unrendered, "rendering reads the simulation, never changes it"


def test_pz_eval_render_picks_the_first_episode_with_a_window():
    pytest.importorskip("torch")
    from types import SimpleNamespace

    from agents.evaluate import RenderChoice
    from mixedautonomy_env.faults import Injection
    from mixedautonomy_env.recovery import Window

    noise = Injection("sensor_noise", 0.0, float("inf"), "all vehicles", "start")
    stall = Injection("stall", 30.0, 60.0, "human_3", "start")
    episodes = {1: ([noise], []), 2: ([noise, stall], []),
                3: ([noise, stall], [Window(35.0, None, "slow_vehicle", 9.0)]),
                4: ([noise, stall], [Window(31.0, 70.0, "slow_vehicle", 9.0)])}
    choice = RenderChoice()
    for seed, (log, windows) in episodes.items():
        if choice.done:
            break
        choice.offer(seed, [np.full((2, 2, 3), seed, np.uint8)], SimpleNamespace(injection_log=log,
                                                                                recovery_windows=windows))
    assert choice.seed == 3 and choice.frames[0][0, 0, 0] == 3 and [s for s, _ in choice.seeds] == [1, 2, 3]
    assert "seed 3 is the first evaluated episode with a recovery window (seeds 1-2: no window)" in choice.message()
    fallback = RenderChoice()
    for seed in (5, 6):
        fallback.offer(seed, [], SimpleNamespace(injection_log=[noise], recovery_windows=[]))
    assert fallback.seed == 5 and "seed 5, the first" in fallback.message(), "no window, no fault: the first"
    faulted = RenderChoice()
    for seed, log in ((7, [noise]), (8, [noise, stall])):
        faulted.offer(seed, [], SimpleNamespace(injection_log=log, recovery_windows=[]))
    assert faulted.seed == 8 and "first with an injected fault" in faulted.message()
