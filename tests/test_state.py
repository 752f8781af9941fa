"""state(): Flow's centralized layouts, sizes as in the scenario table of docs/environments.md, values by hand."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.env import state_size


def table_state_sizes() -> dict[str, int]:
    text = (Path(__file__).resolve().parent.parent / "docs" / "environments.md").read_text()
    sizes = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 6 and re.fullmatch(r"`[a-z_0-9]+`", cells[0]):
            sizes[cells[0].strip("`")] = int(cells[5])
    return sizes


def test_the_scenario_table_lists_every_scenario():
    assert sorted(table_state_sizes()) == sorted(ma.list_scenarios())


@pytest.mark.parametrize("sid", ma.list_scenarios())
def test_state_size_matches_the_scenario_table(sid, make_env):
    env = make_env(sid, horizon=3)
    env.reset(seed=0)
    env.step({})
    state = env.state()
    assert state.shape == env.state_space.shape == (table_state_sizes()[sid],) == (state_size(env.config),)
    assert state.dtype == np.float32 and env.state_space.contains(state)


def test_flow_sizes_for_table_1():
    sizes = table_state_sizes()
    assert [sizes[s] for s in ("bottleneck_0", "bottleneck_2", "grid_0", "grid_1")] == [141, 281, 339, 915]
    assert [sizes[s] for s in ("merge_0", "merge_1", "merge_2")] == [25, 65, 85]
    assert sizes["figure_eight_1"] == 28


def test_figure_eight_state_at_reset_is_evenly_spread(make_env):
    env = make_env("figure_eight_1")
    env.reset(seed=0)
    state = env.state()
    speeds, positions = state[:14], state[14:]
    assert np.all(speeds < 0.01), "vehicles start at rest"
    gaps = np.diff(np.sort(positions))
    assert gaps.std() < 0.01 and gaps.mean() == pytest.approx(1 / 14, abs=0.01)


def test_merge_state_by_hand(make_env):
    env = make_env("merge_1", horizon=100)
    env.reset(seed=1)
    for _ in range(60):
        env.step({})
    state, snap, rows = env.state().reshape(-1, 5), env.snapshot, env.slot_rows
    fn = env.state_function
    for slot, row in enumerate(rows):
        if row < 0:
            assert not state[slot].any()
            continue
        v = snap.cav_speed[row]
        assert state[slot, 0] == pytest.approx(v / 30.0, abs=1e-6)
        if np.isfinite(snap.cav_leader_gap[row]):
            assert state[slot, 1] == pytest.approx((snap.cav_leader_speed[row] - v) / 30.0, abs=1e-6)
            assert state[slot, 2] == pytest.approx(snap.cav_leader_gap[row] / fn.length, abs=1e-6)
        else:
            assert state[slot, 2] == pytest.approx(1.0)


def test_bottleneck_state_counts_vehicles(make_env):
    env = make_env("bottleneck_0", horizon=50)
    env.reset(seed=0)
    for _ in range(50):
        env.step({})
    state = env.state()
    n = env.state_function.n_cells
    humans, cavs = state[:n] * 20, state[n:2 * n] * 20
    veh = env.simulation.vehicles()
    on_cells = [(lane, t) for lane, t in zip(veh["lane"], veh["type"]) if not lane.startswith(":")]
    assert round(humans.sum()) == sum(t != "cav" for _, t in on_cells)
    assert round(cavs.sum()) == sum(t == "cav" for _, t in on_cells)
    assert 0 <= state[-1] <= 1


def test_grid_state_light_blocks(make_env):
    env = make_env("grid_0", horizon=20, control={"light_action": "switch"})
    env.reset(seed=0)
    switch = {f"tl_{i}": 1 if i < 4 else 0 for i in range(9)}
    env.step(switch)
    state = env.state()
    direction, yellow = state[-18:-9], state[-9:]
    assert list(direction) == [1] * 4 + [0] * 5 and list(yellow) == [1] * 4 + [0] * 5
