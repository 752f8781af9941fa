"""A fault kind of your own: defined here, registered without touching the package, run on the real
SUMO, and unregistered afterwards (the fixture) so that other tests see only the built-in kinds."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import mixedautonomy_env as ma
from mixedautonomy_env import FaultKind, fault_kinds, register_fault
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.faults import unregister_fault
from mixedautonomy_env.kernel import SetSpeed

START, DURATION, SPEED = 20.0, 40.0, 3.0
SCHEDULE = tomllib.loads(f"""
[[faults]]
kind = "speed_limit_drop"
start = {START}
duration = {DURATION}
params = {{ edge = "left", speed = {SPEED} }}
""")["faults"]


class SpeedLimitDrop(FaultKind):
    """Every vehicle on edge ``params.edge`` drives at ``params.speed`` m/s while the fault lasts
    (built from SetSpeed: held while on the edge, handed back to SUMO when it leaves or at the end)."""

    def begin(self, t, snap, sim, out):
        self.edge, self.speed, self.held = self.spec.params["edge"], float(self.spec.params["speed"]), set()
        return self.edge  # hold() runs in this step too

    def hold(self, t, snap, sim, out):
        on = {v for v in snap.ids if sim.road(v) == self.edge}
        out.calls += [SetSpeed(v, self.speed) for v in sorted(on - self.held)]
        out.calls += [SetSpeed(v, -1.0) for v in sorted(self.held - on) if v in snap.ids]
        out.blocked |= on  # agents may not override them
        self.held = on

    def finish(self, t, snap, sim, out, gone):
        out.calls += [SetSpeed(v, -1.0) for v in sorted(self.held) if v in snap.ids]

    @classmethod
    def check(cls, spec, scenario):
        edge, speed = spec.params.get("edge"), spec.params.get("speed")
        if edge not in scenario.edge_ids:
            return f"params.edge {edge!r} is not an edge of this network; use one of {scenario.edge_ids}"
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or speed <= 0:
            return f"params.speed must be a speed > 0 m/s, got {speed!r}"
        return None


@pytest.fixture
def speed_limit_drop():
    register_fault("speed_limit_drop")(SpeedLimitDrop)
    yield SpeedLimitDrop
    unregister_fault("speed_limit_drop")
    assert "speed_limit_drop" not in fault_kinds()


def edge_speeds(env, seed=0):
    """Episode time (s) -> mean speed on edge "left" (m/s; nan when empty) of one episode, no actions."""
    env.reset(seed=seed)
    out = {}
    while env.agents:
        env.step({})
        n = env.simulation.call("edge", "getLastStepVehicleNumber", "left")
        speed = env.simulation.call("edge", "getLastStepMeanSpeed", "left") if n else np.nan
        out[env.episode_step * env.config.step_length] = speed
    return out


def test_a_registered_kind_is_injected_acts_and_ends_at_its_duration(speed_limit_drop, make_env):
    assert "speed_limit_drop" in fault_kinds() and "stall" in fault_kinds()
    env = make_env("merge_1", horizon=100, faults=SCHEDULE)
    assert env.config.faults[0].params == {"edge": "left", "speed": SPEED}
    faulted = edge_speeds(env)
    env.close()  # libsumo is free for the fault-free run (no worker process)
    log = [(i.kind, i.start, i.end, i.target, i.detail) for i in env.injection_log]
    assert log == [("speed_limit_drop", START, START + DURATION, "left", "start"),
                   ("speed_limit_drop", START, START + DURATION, "left", "end")], "injected, ended at its duration"
    nominal = edge_speeds(make_env("merge_1", horizon=100, faults=[]))
    during = [t for t in faulted if START + 10.0 <= t < START + DURATION]
    assert np.nanmax([faulted[t] for t in during]) < SPEED + 0.5, "every vehicle on the edge drives at the drop"
    assert np.nanmean([nominal[t] for t in during]) > 3 * SPEED, "where they drive far faster without it"
    after = [faulted[t] for t in faulted if t >= START + DURATION + 10.0]
    assert np.nanmax(after) > 3 * SPEED, "released at the end"


def test_a_registered_kind_checks_its_params(speed_limit_drop):
    bad_edge = [{**SCHEDULE[0], "params": {"edge": "nowhere", "speed": SPEED}}]
    with pytest.raises(ConfigError, match=r"faults\[0\] \(speed_limit_drop\): params.edge 'nowhere' is not an edge"):
        ma.load_scenario("merge_1", {"faults": bad_edge})
    with pytest.raises(ConfigError, match=r"params.speed must be a speed > 0 m/s, got -1"):
        ma.load_scenario("merge_1", {"faults": [{**SCHEDULE[0], "params": {"edge": "left", "speed": -1}}]})
    with pytest.raises(ConfigError, match=r"faults\[0\] \(speed_limit_drop\): params must be a table"):
        ma.load_scenario("merge_1", {"faults": [{**SCHEDULE[0], "params": 3.0}]})
    with pytest.raises(ConfigError, match=r"edges applies to .*stall only"):
        ma.load_scenario("merge_1", {"faults": [{**SCHEDULE[0], "edges": ["left"]}]})
    spec = ma.load_scenario("merge_1", {"faults": SCHEDULE}).faults[0]
    with pytest.raises(TypeError, match="read-only"):
        spec.params["speed"] = 1.0
    assert hash(spec) == hash(ma.load_scenario("merge_1", {"faults": SCHEDULE}).faults[0])


def test_an_unknown_kind_names_the_registered_ones_and_how_to_add_one(speed_limit_drop):
    with pytest.raises(ConfigError, match=r"faults\[0\].kind must be one of \[.*'speed_limit_drop'.*\], got "
                                          r"'speed_limit_dorp' \(did you mean 'speed_limit_drop'\?\).*register_fault"):
        ma.load_scenario("merge_1", {"faults": [{**SCHEDULE[0], "kind": "speed_limit_dorp"}]})


def test_a_kind_name_registers_once(speed_limit_drop):
    with pytest.raises(ValueError, match="'speed_limit_drop' is already registered"):
        register_fault("speed_limit_drop")(SpeedLimitDrop)
    with pytest.raises(ValueError, match="'stall' is already registered"):
        register_fault("stall")(SpeedLimitDrop)
    with pytest.raises(TypeError, match="must be a FaultKind subclass"):
        register_fault("not_a_kind")(object)
    assert "not_a_kind" not in fault_kinds()


def test_without_registration_the_kind_is_unknown():
    assert "speed_limit_drop" not in fault_kinds()
    with pytest.raises(ConfigError, match=r"faults\[0\].kind must be one of"):
        ma.load_scenario("merge_1", {"faults": SCHEDULE})
