"""The registry and the configs: ids, Table 1/7 values, validation of keys and overrides."""

from __future__ import annotations

import pettingzoo
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.config import ConfigError

SEEN = ("bottleneck_0", "bottleneck_1", "bottleneck_2", "figure_eight_0", "figure_eight_1", "figure_eight_2",
        "grid_0", "grid_1", "merge_0", "merge_1", "merge_2")
UNSEEN = ("bottleneck_unseen", "figure_eight_unseen", "grid_unseen", "merge_unseen")

# What the paper's Tables 1 and 7 state, per id: (horizon, humans, cavs, cav_share, inflow, lanes or grid)
TABLES = {
    "bottleneck_0": (1000, None, None, 0.10, 2500.0, (4, 2, 1)),
    "bottleneck_1": (1000, None, None, 0.10, 2500.0, (4, 2, 1)),
    "bottleneck_2": (1000, None, None, 0.10, 5000.0, (8, 4, 2)),
    "bottleneck_unseen": (1000, None, None, 0.15, 3500.0, (6, 3, 2)),
    "figure_eight_0": (750, 13, 1, None, None, None),
    "figure_eight_1": (750, 7, 7, None, None, None),
    "figure_eight_2": (750, 0, 14, None, None, None),
    "figure_eight_unseen": (750, 10, 4, None, None, None),
    "grid_0": (400, None, None, None, 300.0, (3, 3)),
    "grid_1": (400, None, None, None, 300.0, (5, 5)),
    "grid_unseen": (400, None, None, None, 350.0, (4, 4)),
    "merge_0": (750, None, None, 0.10, 2000.0, None),
    "merge_1": (750, None, None, 0.25, 2000.0, None),
    "merge_2": (750, None, None, 0.335, 2000.0, None),
    "merge_unseen": (750, None, None, 0.20, 2000.0, None),
}
# Where suite v5 departs from the tables' inflow (veh/h), said in the scenario's notes: the tables'
# bottleneck inflows break down with no fault under Flow's CoRL humans, the merge's is over its
# capacity (docs/fundamental_diagram/)
V5_INFLOW = {"bottleneck_0": 1600.0, "bottleneck_1": 1900.0, "bottleneck_2": 3000.0, "bottleneck_unseen": 2600.0,
             "merge_0": 1500.0, "merge_1": 1500.0, "merge_2": 1500.0, "merge_unseen": 1500.0}


def test_all_fifteen_ids_are_listed_and_registered():
    assert ma.list_scenarios() == SEEN + UNSEEN
    for sid in SEEN + UNSEEN:
        assert ma.registered_id(sid) in pettingzoo.parallel_registry
        assert ma.registered_id(sid) in pettingzoo.aec_registry


def test_pettingzoo_make_builds_the_env():
    env = pettingzoo.make("parallel", "mixedautonomy/grid_0-v0", horizon=5)
    try:
        assert env.config.id == "grid_0" and env.config.horizon == 5
        assert env.possible_agents == [f"tl_{i}" for i in range(9)]
    finally:
        env.close()


@pytest.mark.parametrize("sid", sorted(TABLES))
def test_configs_follow_the_papers_tables(sid):
    cfg = ma.load_scenario(sid)
    horizon, humans, cavs, share, inflow, shape = TABLES[sid]
    assert cfg.horizon == horizon
    if humans is not None:
        assert (cfg.demand.humans, cfg.demand.cavs, cfg.control.cav_slots) == (humans, cavs, cavs)
    if share is not None:
        assert cfg.demand.cav_share == pytest.approx(share)
    if sid in V5_INFLOW:
        assert cfg.demand.inflow == V5_INFLOW[sid]
        assert f"{inflow:.0f} veh/h" in cfg.notes and ("breaks down with no fault" in cfg.notes
                                                       or "over this merge's capacity" in cfg.notes)
    elif inflow is not None:
        assert cfg.demand.inflow == inflow
    if cfg.family == "bottleneck":
        assert cfg.network.lanes == shape
    if cfg.family == "grid":
        assert (cfg.network.rows, cfg.network.cols) == shape
        assert cfg.control.cav_slots == 0


def test_bottleneck_lane_changing_variants():
    assert ma.load_scenario("bottleneck_0").demand.human_lane_changers == 0.0
    assert ma.load_scenario("bottleneck_1").demand.human_lane_changers == 1.0
    assert ma.load_scenario("bottleneck_unseen").demand.human_lane_changers == 0.5


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ma.UnknownScenarioError) as err:
        ma.parallel_env("grid_9")
    assert "grid_9" in str(err.value) and "grid_1" in str(err.value) and "merge_unseen" in str(err.value)
    with pytest.raises(ma.UnknownScenarioError, match="v0, not v3"):
        ma.load_scenario("mixedautonomy/grid_1-v3")


def test_full_registered_id_is_accepted():
    assert ma.load_scenario("mixedautonomy/merge_2-v0").id == "merge_2"


def test_overrides_are_validated():
    cfg = ma.load_scenario("merge_0", {"horizon": 30, "demand.inflow": 1500.0, "reward": {"headway_weight": 0.2}})
    assert (cfg.horizon, cfg.demand.inflow, cfg.reward.headway_weight) == (30, 1500.0, 0.2)
    assert cfg.demand.cav_share == 0.1  # untouched values stay
    with pytest.raises(ConfigError, match="unknown config key 'horizn'"):
        ma.load_scenario("merge_0", {"horizn": 3})
    with pytest.raises(ConfigError, match="unknown config key 'demand.inflw'.*known keys:.*inflow"):
        ma.load_scenario("merge_0", {"demand": {"inflw": 3}})
    with pytest.raises(ConfigError, match="horizon must be an integer, got str"):
        ma.load_scenario("merge_0", {"horizon": "100"})
    with pytest.raises(ConfigError, match="demand.inflow must be a number, got bool"):
        ma.load_scenario("merge_0", {"demand.inflow": True})
    with pytest.raises(ConfigError, match=r"network.lanes must have 3 entries"):
        ma.load_scenario("bottleneck_0", {"network.lanes": [4, 2]})
    with pytest.raises(ConfigError, match="reward.kind .speed. is not registered. Registered: desired_velocity, merge, "
                                          "outflow"):
        ma.load_scenario("merge_0", {"reward.kind": "speed"})
    with pytest.raises(ConfigError, match="horizon must be > 0"):
        ma.load_scenario("merge_0", {"horizon": 0})
    with pytest.raises(ConfigError, match="cav_share must be within"):
        ma.load_scenario("merge_0", {"demand.cav_share": 1.5})
    with pytest.raises(ConfigError, match="'family' cannot be overridden"):
        ma.load_scenario("merge_0", {"family": "grid"})


def test_env_constructor_rejects_bad_overrides_and_render_mode():
    with pytest.raises(ConfigError, match="unknown config key 'control.slots'"):
        ma.parallel_env("merge_0", control={"slots": 3})
    with pytest.raises(ValueError, match="render_mode"):
        ma.parallel_env("merge_0", render_mode="human_gui")


def test_every_config_file_loads_and_notes_the_choices():
    for sid in ma.list_scenarios():
        cfg = ma.load_scenario(sid)
        assert cfg.id == sid and cfg.description
    # where Table 1 and Flow disagree the variant says what we chose
    assert "copy error" in ma.load_scenario("figure_eight_0").notes
    assert "6 -> 3 -> 2" in ma.load_scenario("bottleneck_unseen").notes


def test_overrides_on_a_config_object_are_range_checked():
    cfg = ma.load_scenario("merge_0")
    with pytest.raises(ConfigError, match="horizon must be > 0"):
        ma.parallel_env(cfg, horizon=-1)
