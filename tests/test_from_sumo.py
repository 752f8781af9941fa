"""Your own network (issue 28 item 1): ``mixedautonomy_env.from_sumo`` on networks built here with
SUMO's own netgenerate and randomTrips.py, on the real SUMO (calibration, faults, twin and all)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
import sumo
from conftest import rollout_digest
from pettingzoo.test import parallel_api_test

import mixedautonomy_env as ma
from mixedautonomy_env import calibration
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.networks import cache_root
from mixedautonomy_env.protocol import evaluation_overrides, run_episode

RECORD_KEYS = ("fault_delay_vh", "nominal_gain_vh", "twin_mean_speed_kmh", "twin_outflow_vph", "ttr_s", "nsr",
               "unrecovered", "window_s", "mean_speed_kmh", "detections", "injected")


def _network(folder: Path, name: str, lanes: int, lights: bool, period: float = 3.0) -> tuple[Path, Path]:
    """A 3x3 grid of 200-m blocks from netgenerate and 400 s of random trips (fixed seed)."""
    env = dict(os.environ, SUMO_HOME=sumo.SUMO_HOME)
    net, routes = folder / f"{name}.net.xml", folder / f"{name}.rou.xml"
    subprocess.run([os.path.join(sumo.SUMO_HOME, "bin", "netgenerate"), "--grid", "--grid.number", "3",
                    "--grid.length", "200", "--default.lanenumber", str(lanes), "--tls.guess", str(lights).lower(),
                    "--no-turnarounds", "true", "-o", str(net)], check=True, capture_output=True, env=env)
    subprocess.run([sys.executable, os.path.join(sumo.SUMO_HOME, "tools", "randomTrips.py"), "-n", str(net),
                    "--seed", "7", "--period", f"{period:g}", "--end", "400", "--validate", "-o", str(routes)],
                   check=True, capture_output=True, env=env, cwd=folder)
    return net, routes


@pytest.fixture(scope="module", autouse=True)
def own_cache(tmp_path_factory):
    """A cache of this module's own: networks built here are new files every run."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MIXEDAUTONOMY_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """Two-lane grid with netgenerate's guessed traffic lights."""
    return _network(tmp_path_factory.mktemp("grid"), "grid", lanes=2, lights=True)


@pytest.fixture
def made():
    envs = []
    yield envs
    for env in envs:
        env.close()


def _run(env, seed: int) -> dict:
    env.reset(seed=seed)
    while env.agents:
        env.step({})
    return dict(env.last_episode)


def test_parallel_api(grid, made):
    env = ma.from_sumo(net_file=grid[0], route_file=grid[1], cav_share=0.2)
    made.append(env)
    parallel_api_test(env, num_cycles=500)


def test_one_light_agent_per_traffic_light_in_sorted_id_order(grid, made):
    tls = sorted({el.get("id") for el in ElementTree.parse(grid[0]).getroot().iter("tlLogic")})
    assert len(tls) >= 2
    env = ma.from_sumo(grid[0], grid[1])
    made.append(env)
    assert env.possible_agents == [f"tl_{i}" for i in range(len(tls))]  # cav_share 0: no CAV slots
    assert env.network.spec.lights == tuple(tls)
    # netgenerate's grid: columns A-C west to east, rows 0-2 south to north; approaches are W, S, E, N
    assert env.network.spec.approaches["B1"] == ("A1B1", "B0B1", "C1B1", "B2B1")
    assert env.network.spec.approaches["B0"] == ("A0B0", "", "C0B0", "B1B0")  # a T junction: no south
    env.reset(seed=0)
    assert env.light_layout.ids == tuple(tls)
    n_edges = len(env.network.spec.edges)
    assert env.state_space.shape == (2 * n_edges + 3 * len(tls),)
    for _ in range(30):
        env.step({})
    state = env.state()
    assert state.shape == env.state_space.shape and state.min() >= 0 and state.max() <= 1 and state.any()


def test_cavs_are_drawn_from_the_route_file_at_cav_share(grid, made):
    env = ma.from_sumo(grid[0], grid[1], cav_share=0.25)
    made.append(env)
    slots = env.config.control.cav_slots
    assert 1 <= slots <= 32 and env.possible_agents[:slots] == [f"cav_{i}" for i in range(slots)]
    routes = ElementTree.parse(env.demand.route_file).getroot()
    trips = [el for el in routes if el.tag == "trip"]
    n_cav = sum(el.get("type") == "cav" for el in trips)
    assert n_cav == round(0.25 * len(trips)) and {el.get("type") for el in trips} == {"cav", "human"}
    env.reset(seed=1)
    present = 0
    for _ in range(120):
        _, _, _, _, infos = env.step({})
        present = max(present, sum(infos[f"cav_{i}"]["present"] for i in range(slots)))
    assert present >= 1, "CAV agents drive the route file's CAVs"


def test_default_faults_are_detected_and_cost_delay_against_the_twin(grid, made):
    other_families = _merge_record_keys()
    env = ma.from_sumo(grid[0], grid[1], cav_share=0.1)
    made.append(env)
    cfg = env.config
    assert {f.kind for f in cfg.faults} == {"stall", "hard_brake", "lane_block", "signal_failure"}
    last = (cfg.horizon - 1) * cfg.step_length
    assert all(0 < f.start_window[0] <= f.start_window[1] <= last for f in cfg.faults)
    records = [_run(env, seed) for seed in range(4)]
    for ep in records:
        assert set(RECORD_KEYS) <= set(ep)
        assert set(ep) == set(other_families)
    detected = [ep["detections"] > 0 for ep in records]
    assert sum(detected) >= 3, records
    assert max(ep["fault_delay_vh"] for ep in records) > 0
    assert any(ep["ttr_s"] is not None for ep in records) and all(ep["twin_mean_speed_kmh"] > 0 for ep in records)


def _merge_record_keys() -> tuple[str, ...]:
    env = ma.parallel_env("merge_1", horizon=3)
    try:
        return tuple(_run(env, 0))
    finally:
        env.close()


def test_no_faults_no_delay_and_no_false_alarm(grid, made):
    env = ma.from_sumo(grid[0], grid[1], cav_share=0.1, faults=[])
    made.append(env)
    for seed in (5, 6):
        ep = _run(env, seed)
        assert ep["fault_delay_vh"] == 0 and ep["injected"] == 0
        assert ep["detections"] == 0 and ep["window_s"] == 0, env.fault_log  # the calibrated thresholds


def test_same_seed_same_trajectory(grid, made):
    env = ma.from_sumo(grid[0], grid[1], cav_share=0.2, horizon=150)
    made.append(env)
    first = rollout_digest(env, 3)
    assert rollout_digest(env, 3) == first
    env.close()
    again = ma.from_sumo(grid[0], grid[1], cav_share=0.2, horizon=150)
    made.append(again)
    assert rollout_digest(again, 3) == first and rollout_digest(again, 4) != first


def test_detectors_are_calibrated_once_and_cached(grid, monkeypatch):
    cfg = ma.sumo_scenario(grid[0], grid[1], cav_share=0.1)
    files = [json.loads(f.read_text()) for f in (cache_root() / "networks").glob("sumo-*/calibration/*.json")]
    readings = [r for r in files if len(r["runs"][0]["arrivals"]) == cfg.horizon]
    assert readings, "the readings live in the network's cache folder"
    assert readings[0]["seeds"] == list(calibration.SEEDS) and readings[0]["vehicles_mean"] > 0
    d = cfg.detectors
    assert d.slow_time >= 10 and d.red_wait_limit >= 90 and d.light_stuck_time > cfg.control.max_green
    calls = []

    def counted(*args):
        calls.append(args[-1])
        return real(*args)

    real = calibration._episode
    monkeypatch.setattr(calibration, "_episode", counted)
    assert ma.sumo_scenario(grid[0], grid[1], cav_share=0.1) == cfg and not calls  # from the cache
    mine = ma.sumo_scenario(grid[0], grid[1], cav_share=0.1, detectors={"slow_time": 25.0})
    assert mine.detectors.slow_time == 25.0 and not calls  # a value you set is yours; the same readings
    training = ma.sumo_scenario(grid[0], grid[1], cav_share=0.1, sumo={"emissions": False},
                                control={"actions": "on_faults"})  # what pz-train's episodes change
    assert training.detectors == cfg.detectors and training.faults == cfg.faults and not calls
    ma.sumo_scenario(grid[0], grid[1], cav_share=0.1, human={"tau": 1.4})
    assert calls == list(calibration.SEEDS)  # another fault-free run: measured again


def test_a_network_without_lights_or_multi_lane_roads_gets_vehicle_faults_only(tmp_path, made):
    net, routes = _network(tmp_path, "plain", lanes=1, lights=False, period=4.0)
    env = ma.from_sumo(net, routes, cav_share=0.2)
    made.append(env)
    assert not [a for a in env.possible_agents if a.startswith("tl_")]
    assert {f.kind for f in env.config.faults} == {"stall", "hard_brake"}
    assert set(RECORD_KEYS) <= set(_run(env, 0))


def test_leaderboard_style_evaluation_with_run_episode(grid, made):
    cfg = ma.sumo_scenario(grid[0], grid[1], cav_share=0.2)
    env = ma.from_sumo(grid[0], grid[1], cav_share=0.2, **evaluation_overrides(cfg))
    made.append(env)
    assert env.config.control.actions == "on_faults" and env.config.faults[-1].kind == "sensor_noise"
    expert = expert_for(env)
    ep = run_episode(env, expert, seed=1)
    assert ep["fault_delay_vh"] is not None and np.isfinite(ep["mean_speed_kmh"])


def test_a_scenario_toml_in_mixedautonomy_scenarios_names_the_files(grid, tmp_path, monkeypatch):
    """pz-train / pz-eval take scenario ids: a TOML with family = "sumo" in a folder of
    $MIXEDAUTONOMY_SCENARIOS (paths relative to it) is one."""
    relative = os.path.relpath(grid[0], tmp_path)
    (tmp_path / "my_city.toml").write_text(
        f'family = "sumo"\ndescription = "the test grid"\n[network]\nnet_file = "{relative}"\n'
        f'route_file = "{grid[1]}"\n[demand]\ncav_share = 0.1\n')
    monkeypatch.setenv("MIXEDAUTONOMY_SCENARIOS", str(tmp_path))
    assert "my_city" in ma.list_scenarios()
    cfg = ma.load_scenario("my_city")
    assert cfg.family == "sumo" and cfg.network.net_file == str(Path(grid[0]).resolve())
    assert cfg.detectors == ma.sumo_scenario(grid[0], grid[1], cav_share=0.1).detectors
    from agents.cli import parse_train_args
    from agents.config import discounts
    from agents.train import train_config_of

    train = train_config_of(parse_train_args(["--algo", "ppo", "--scenario", "my_city"]))
    assert discounts(train, cfg.family, cfg.step_length)[0] == pytest.approx(1 - 1 / 40)


@pytest.mark.parametrize("case, message", [
    ("missing net", r"network.net_file: no such file .*nope.net.xml.*pass the path of a SUMO network"),
    ("no edges", r"has no edges.*netconvert"),
    ("not a net", r"is not a SUMO network sumolib can read"),
    ("missing routes", r"network.route_file: no such file .*pass a SUMO route file"),
    ("no vehicles", r"has no <vehicle>, <trip> or <flow>.*randomTrips"),
    ("share above 1", r"cav_share must be within \[0, 1\].*got 1.5"),
    ("share below 0", r"cav_share must be within \[0, 1\].*got -0.1"),
    ("inflow", r"demand.inflow has no effect on your own network"),
    ("typo", r"unknown config key 'horizonn'"),
])
def test_bad_input_names_the_problem_and_the_fix(grid, tmp_path, case, message):
    net, routes, kw = grid[0], grid[1], {}
    if case == "missing net":
        net = tmp_path / "nope.net.xml"
    elif case == "no edges":
        net = tmp_path / "empty.net.xml"
        net.write_text('<net version="1.20"><location netOffset="0,0" convBoundary="0,0,0,0" '
                       'origBoundary="0,0,0,0" projParameter="!"/></net>\n')
    elif case == "not a net":
        net = tmp_path / "junk.net.xml"
        net.write_text("this is not xml")
    elif case == "missing routes":
        routes = tmp_path / "nope.rou.xml"
    elif case == "no vehicles":
        routes = tmp_path / "empty.rou.xml"
        routes.write_text('<routes><vType id="car"/></routes>\n')
    elif case == "share above 1":
        kw = {"cav_share": 1.5}
    elif case == "share below 0":
        kw = {"cav_share": -0.1}
    elif case == "inflow":
        kw = {"demand": {"inflow": 100.0}}
    else:
        kw = {"horizonn": 5}
    with pytest.raises(ma.ConfigError, match=message):
        ma.from_sumo(net, routes, **kw)
