"""Bad input found when probing (issue 8): each gets a clear error naming the key or value (or, where the
input is legitimate but has no effect, a warning) - never a silent no-op or a crash inside SUMO."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env.config import ConfigError, ConfigWarning
from mixedautonomy_env.networks import cache_problem

TESTS = Path(__file__).resolve().parent


def stall(**kw) -> list[dict]:
    return [{"kind": "stall", "duration": 3.0, **kw}]


def test_fault_targets_that_match_nothing_and_late_starts():
    with pytest.raises(ConfigError, match=r"faults\[0\] \(stall\): target 'humna' matches no vehicle.*'human'"):
        ma.load_scenario("merge_0", {"faults": stall(target="humna")})
    with pytest.raises(ConfigError, match=r"target 'cav_99' matches no vehicle \(agent names are not vehicle ids"):
        ma.load_scenario("merge_0", {"faults": stall(target="cav_99")})
    with pytest.raises(ConfigError, match=r"target 'cav' matches no vehicle: this scenario has no cav"):
        ma.load_scenario("grid_0", {"faults": stall(target="cav")})  # the grid has no CAVs
    with pytest.raises(ConfigError, match=r"\(signal_failure\): target 'tl_9' matches no traffic light.*tl_0\.\.tl_8"):
        ma.load_scenario("grid_0", {"faults": [{"kind": "signal_failure", "duration": 3.0, "target": "tl_9"}]})
    with pytest.raises(ConfigError, match=r"\(demand_surge\): target 'ramp' matches no entry"):
        ma.load_scenario("merge_0", {"demand.ramp_inflow": 0.0,
                                     "faults": [{"kind": "demand_surge", "duration": 3.0, "target": "ramp"}]})
    for ok in ("any", "human", "cav", "human_init.4", "human_main.0", "cav_main.0"):  # these exist in merge_0
        ma.load_scenario("merge_0", {"faults": stall(target=ok)})
    with pytest.warns(ConfigWarning, match=r"faults\[0\] \(stall\) never happens: faults\[0\].start begins at 50 s"):
        ma.load_scenario("merge_0", {"horizon": 5, "faults": stall(start=50.0)})
    with pytest.warns(ConfigWarning, match=r"faults\[0\].start_window begins at 10 s.*horizon 5"):
        ma.load_scenario("merge_0", {"horizon": 5, "faults": stall(start_window=[10.0, 20.0])})


def test_inflow_must_be_finite_and_below_the_lane_capacity(make_env):
    for bad in (float("inf"), float("nan")):
        with pytest.raises(ConfigError, match=r"demand.inflow must be a finite number"):
            ma.load_scenario("merge_0", {"demand.inflow": bad})
    with pytest.raises(ConfigError, match=r"demand.inflow must be <= 3600 veh/h per entry lane .*got 1e\+09"):
        ma.load_scenario("merge_0", {"demand.inflow": 1e9})
    with pytest.raises(ConfigError, match=r"demand.ramp_inflow must be <= 3600"):
        ma.load_scenario("merge_0", {"demand.ramp_inflow": 1e5})
    with pytest.raises(ConfigError, match=r"demand.inflow must be 0 on a closed network"):
        ma.load_scenario("figure_eight_0", {"demand.inflow": 100.0})
    env = make_env("merge_0", horizon=3, faults=[], demand={"inflow": 3600.0, "ramp_inflow": 3600.0})  # the cap runs
    env.reset(seed=0)
    env.step({})


def test_geometry_lengths_must_be_positive():
    for radius in (0.0, -5.0):
        with pytest.raises(ConfigError, match=rf"network.radius must be > 0 m, got {radius:g}"):
            ma.load_scenario("figure_eight_0", {"network.radius": radius})
    with pytest.raises(ConfigError, match="network.pre_merge_length must be > 0 m"):
        ma.load_scenario("merge_0", {"network.pre_merge_length": 0.0})
    with pytest.raises(ConfigError, match=r"network.lengths\[1\] must be > 0 m"):
        ma.load_scenario("bottleneck_0", {"network.lengths": [100.0, -1.0, 140.0, 280.0, 155.0]})
    with pytest.raises(ConfigError, match="network.resolution must be >= 2"):
        ma.load_scenario("figure_eight_0", {"network.resolution": 1})
    with pytest.raises(ConfigError, match="network.speed_limit must be > 0 m/s"):
        ma.load_scenario("grid_0", {"network.speed_limit": 0.0})


def test_sim_step_below_sumo_resolution(make_env):
    with pytest.raises(ConfigError, match=r"sim_step must be >= 0.001 s .*got 1e-09"):
        ma.load_scenario("merge_0", {"sim_step": 1e-9})
    env = make_env("merge_0", sim_step=0.001, horizon=3, faults=[])  # the bound itself runs
    env.reset(seed=0)
    env.step({})


def test_sensor_noise_sigma_is_bounded():
    noise = [{"kind": "sensor_noise", "duration": float("inf"), "sigma": 1e6}]
    with pytest.raises(ConfigError, match=r"faults\[0\] \(sensor_noise\): sigma must be <= 5 m/s\^2.*got 1e\+06"):
        ma.load_scenario("merge_0", {"faults": noise})
    with pytest.raises(ConfigError, match=r"faults\[0\].sigma must be a finite number, got inf"):
        ma.load_scenario("merge_0", {"faults": [{**noise[0], "sigma": float("inf")}]})


def test_agent_names_that_only_look_like_ours(make_env):
    env = make_env("merge_0", horizon=5, faults=[])
    env.reset(seed=0)
    for name in ("cav_00", "cav_\u0661", "cav_+1", " cav_0", "cav_5"):
        with pytest.raises(ValueError, match=re.escape(f"unknown agent {name!r}; this scenario's agents are cav_0..")):
            env.step({name: np.zeros(1, np.float32)})
    env.step({"cav_0": np.zeros(1, np.float32), np.str_("cav_4"): 0.5})  # exact names (also numpy str) work


def test_numpy_integer_seeds_and_bool_seeds(make_env):
    env = make_env("merge_0", horizon=5, faults=[])

    def digest(seed) -> str:
        h = hashlib.sha256()
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, *_ = env.step({})
            h.update(env.state().tobytes() + np.concatenate(list(obs.values())).tobytes())
        return h.hexdigest()

    assert digest(np.int64(3)) == digest(3) != digest(4)
    for bad in (True, False, np.bool_(True), 3.0, "3"):
        with pytest.raises(TypeError, match=r"reset\(seed=\.\.\.\) must be a non-negative integer"):
            env.reset(seed=bad)
    with pytest.raises(ValueError, match=r"seed=\.\.\.\) must be a non-negative integer or None, got -1"):
        env.reset(seed=np.int32(-1))


RUN_ONE_STEP = """
import warnings
warnings.simplefilter("ignore")
import mixedautonomy_env as ma
env = ma.parallel_env("merge_0", horizon=3, faults=[])
env.reset(seed=0)
env.step({})
print("ran", env.network.net_file)
env.close()
"""


def test_damaged_cache_entries_are_rebuilt(tmp_path, monkeypatch, make_env):
    monkeypatch.setenv("MIXEDAUTONOMY_CACHE", str(tmp_path))
    env = make_env("merge_0", horizon=3, faults=[])
    net, routes = env.network.net_file, env.demand.route_file
    assert net.is_relative_to(tmp_path) and (net.parent / "manifest.json").is_file()
    good = net.read_bytes()

    def intact() -> bool:  # netconvert stamps the date, so a rebuilt file is not byte-identical
        return cache_problem(net.parent) is None and len(net.read_bytes()) == len(good)

    env.reset(seed=0)
    env.close()
    net.write_bytes(good[: len(good) // 2])  # truncated
    routes.write_text(routes.read_text()[:100])
    env = make_env("merge_0", horizon=3, faults=[])
    env.reset(seed=0)
    env.step({})
    assert intact() and routes.read_text().endswith("</routes>\n")
    net.write_bytes(b"")  # emptied, and deleted between two resets of a built env
    env.close()
    env = make_env("merge_0", horizon=3, faults=[])
    assert intact()
    env.reset(seed=0)
    net.unlink()
    routes.unlink()
    env.reset(seed=0)  # rebuilds the files transparently
    env.step({})
    assert intact() and routes.is_file()
    env.close()
    net.write_text("<net/>")  # valid but empty: SUMO segfaulted on it, so check in a child process
    done = subprocess.run([sys.executable, "-c", RUN_ONE_STEP], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "MIXEDAUTONOMY_CACHE": str(tmp_path)})
    assert done.returncode == 0 and f"ran {net}" in done.stdout, done.stderr[-2000:]
    assert intact()


def test_reset_replaces_a_dead_worker(make_env):
    first = make_env("merge_0", horizon=5, faults=[])
    first.reset(seed=0)
    with pytest.warns(RuntimeWarning, match="worker process"):
        second = make_env("merge_0", horizon=5, faults=[])
        second.reset(seed=0)
    assert not second.simulation.in_process and second.simulation.alive
    os.kill(second.simulation.pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while second.simulation.alive and time.monotonic() < deadline:  # alive reaps it once it is gone
        time.sleep(0.01)
    with pytest.raises(RuntimeError, match=r"SUMO worker process exited \(code -9\); reset\(\) starts a new one"):
        second.step({})
    with pytest.warns(RuntimeWarning, match="worker process"):
        second.reset(seed=0)
    assert second.simulation.alive
    second.step({})
    assert second.snapshot.time > 0


def test_cli_score_exits_non_zero_when_the_run_failed(tmp_path, capsys):
    from leaderboard.cli import main

    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "submission.toml").write_text("name = [unclosed")
    db = tmp_path / "board.sqlite"
    with pytest.raises(SystemExit) as exit_info:
        main(["score", str(folder), "--db", str(db), "--suite", str(TESTS / "data" / "suite_small.toml")])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert "run 1 failed" in err and "not valid TOML" in err, err
    status, reason = sqlite3.connect(db).execute("SELECT status, reason FROM runs WHERE id = 1").fetchone()
    assert status == "failed" and "not valid TOML" in reason
    typo = tmp_path / "typo.sqlite"  # a mistyped path is an error on the command line: nothing recorded
    with pytest.raises(SystemExit) as exit_info:
        main(["score", str(tmp_path / "no_such_folder"), "--db", str(typo)])
    assert exit_info.value.code == 2 and "no such folder" in capsys.readouterr().err and not typo.exists()


def test_no_warning_for_the_registered_scenarios():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        for sid in ma.list_scenarios():
            ma.load_scenario(sid)


def test_meter_gap_must_fit_on_edge_3():
    with pytest.raises(ConfigError, match=r"network.meter_gap must be 0 \(no meter\) or up to "
                                          r"network.lengths\[2\] - 10 = 130 m, got 135"):
        ma.load_scenario("bottleneck_1", {"network.meter_gap": 135.0})
    with pytest.raises(ConfigError, match=r"network.meter_gap must be 0"):
        ma.load_scenario("bottleneck_1", {"network.meter_gap": -1.0})
