"""Fault injection: a scenario's fault schedule, played out in one episode.

Each :class:`~mixedautonomy_env.config.FaultSpec` becomes, at reset, a concrete fault drawn from
the episode's random generator: whether it happens (``probability``), when (``start`` or a uniform
draw from ``start_window``) and, when it starts, which vehicle or light it hits (``target``).
:meth:`Injectors.plan` turns active faults into simulation commands for the next step:

* ``stall``: a breakdown, modelled as SUMO models one - a stop on the vehicle's lane where it comes
  to rest braking at ``decel`` m/s^2, held until ``duration`` s after the start, then resumed. Traffic
  behind sees a stopped vehicle: SUMO's lane changers move out of its lane on multi-lane roads, and
  the scenario's ``sumo.time_to_teleport`` (-1, off, in every family) means no vehicle is ever
  teleported past it. Only a vehicle whose stopping point lies on its current lane is picked;
* ``hard_brake``: the vehicle brakes at ``decel`` m/s^2 to a standstill and stands until
  ``duration`` s after the start;
* ``aggressive_driver``: a human drives at ``speed_factor`` x the speed limit with SUMO's safety
  checks off (speed mode 0): it ignores safe gaps and can crash;
* ``lane_block``: an incident closes one lane of a multi-lane road for ``duration`` s (SUMO lane
  permissions): traffic moves to the other lanes, and a vehicle on it at its end waits for it to
  reopen;
* ``signal_failure``: a light is stuck on the signal it shows (no switching, no programme);
* ``demand_surge``: inflow on the target entries is multiplied by ``multiplier``;
* ``sensor_noise``: Gaussian noise (``sigma`` m/s^2) on every vehicle's applied acceleration.

Agents' commands never override a faulted vehicle or light. Same seed, same faults.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from mixedautonomy_env.config import FaultSpec, ScenarioConfig
from mixedautonomy_env.demand import _flows, episode_seconds, initial_vehicles
from mixedautonomy_env.families import build_spec
from mixedautonomy_env.kernel import (
    AddVehicle,
    BrakeTo,
    CloseLane,
    Command,
    HoldSignal,
    OpenLane,
    ResumeVehicle,
    SetSpeed,
    SetSpeedMode,
    Snapshot,
    StopVehicle,
)
from mixedautonomy_env.networks import BuiltNetwork, NetworkSpec

VEHICLE_FAULTS = ("stall", "hard_brake", "aggressive_driver")
AGGRESSIVE_SPEED_MODE = 0  # SUMO: no safe-speed, acceleration, deceleration or right-of-way checks


@dataclass(frozen=True)
class Injection:
    """One injected fault as it happened: kind, start and end (s after the episode start), target."""

    kind: str
    start: float
    end: float
    target: str
    detail: str = ""


@dataclass
class _Active:
    spec: FaultSpec
    start: float
    end: float
    target: str = ""
    light: int = -1
    surge: dict[str, float] = field(default_factory=dict)  # entry route -> fractional vehicles owed
    restore: list[Command] = field(default_factory=list)
    hold_from: float | None = None  # hard_brake: when the braking vehicle has stopped


@dataclass
class Commands:
    """What the active faults ask of the next step."""

    calls: list[Command] = field(default_factory=list)  # kernel commands for the next step (typed)
    blocked: set[str] = field(default_factory=set)  # vehicles whose agent commands are ignored
    frozen: set[int] = field(default_factory=set)  # lights that neither agents nor programmes switch
    released: set[int] = field(default_factory=set)  # lights unfrozen this step
    noise_sigma: float = 0.0


class Injectors:
    """Runs a scenario's fault schedule."""

    def __init__(self, cfg: ScenarioConfig, spec: NetworkSpec, modes: dict[str, tuple[int, int]]) -> None:
        self.specs = cfg.faults
        self._step = cfg.step_length
        self._modes = modes
        self._lights = spec.lights
        self._lanes = multi_lanes(spec)
        self._exits = set(spec.exits)
        self._entries = _entry_rates(cfg, spec)
        self._cav_share = cfg.demand.cav_share
        self._lc_share = cfg.demand.human_lane_changers
        self._depart_speed = cfg.demand.depart_speed
        self._depart_lane = cfg.demand.depart_lane
        self.log: list[Injection] = []
        self._pending: list[tuple[float, FaultSpec]] = []
        self._active: list[_Active] = []
        self._rng = np.random.default_rng(0)
        self._surge_count = 0

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's faults (which happen, and when) from ``rng``."""
        self._rng = rng
        self.log, self._active, self._surge_count = [], [], 0
        pending = []
        for spec in self.specs:
            happens = rng.random() < spec.probability
            start = rng.uniform(*spec.start_window) if spec.start_window else spec.start
            if happens:
                pending.append((float(start), spec))
        self._pending = sorted(pending, key=lambda p: p[0])

    def next_start(self) -> float | None:
        """Episode time (s) of the next fault still to start, None if none is left."""
        return self._pending[0][0] if self._pending else None

    def plan(self, t: float, snap: Snapshot, sim) -> Commands:
        """Commands for the step that starts at episode time ``t`` (s); ``sim`` answers the rare
        queries needed to pick a target (its lane, type, speed limit)."""
        out = Commands()
        while self._pending and self._pending[0][0] <= t + 1e-9:
            _, spec = self._pending.pop(0)
            active = self._begin(spec, t, snap, sim, out)
            if active is not None:
                self._active.append(active)
        still = []
        for a in self._active:
            gone = a.spec.kind in VEHICLE_FAULTS and a.target not in snap.ids
            if t >= a.end - 1e-9 or gone:
                self._finish(a, t, snap, out, gone)
            else:
                self._hold(a, t, out)
                still.append(a)
        self._active = still
        return out

    # -- per kind -------------------------------------------------------------------------------
    def _begin(self, spec: FaultSpec, t: float, snap: Snapshot, sim, out: Commands) -> _Active | None:
        a = _Active(spec, t, t + spec.duration)
        kind = spec.kind
        if kind in VEHICLE_FAULTS:
            stops = kind == "stall"
            fits = (lambda vid: sim.stop_distance(vid, spec.decel) is not None) if stops else None
            vid = self._pick_vehicle(spec.target if kind != "aggressive_driver" else "human", snap, sim, fits,
                                     spec.edges)
            if vid is None:
                return None  # no suitable vehicle now: the fault does not happen
            a.target = vid
            if stops:  # brake at `decel` (SUMO's own approach to a stop brakes at the driver's decel) onto the stop
                v = float(snap.speed[snap.ids.index(vid)])
                out.calls += [BrakeTo(vid, 0.0, max(v / spec.decel, self._step)),
                              StopVehicle(vid, sim.stop_distance(vid, spec.decel), spec.duration)]
                a.restore = [ResumeVehicle(vid)]
            elif kind == "hard_brake":  # brake at `decel` to a standstill, stand until the end
                v = float(snap.speed[snap.ids.index(vid)])
                out.calls.append(BrakeTo(vid, 0.0, max(v / spec.decel, self._step)))
                a.hold_from = t + v / spec.decel
                a.restore = [SetSpeed(vid, -1.0)]
            else:
                speed_mode = self._modes.get(sim.vehicle_type(vid), (31, 0))[0]
                limit = sim.allowed_speed(vid)
                out.calls += [SetSpeedMode(vid, AGGRESSIVE_SPEED_MODE), SetSpeed(vid, limit * spec.speed_factor)]
                a.restore = [SetSpeed(vid, -1.0), SetSpeedMode(vid, speed_mode)]
            out.blocked.add(vid)
        elif kind == "signal_failure":
            i = self._pick_light(spec.target)
            a.light, a.target = i, self._lights[i]
            out.calls.append(HoldSignal(a.target, snap.light_state[i]))
            out.frozen.add(i)
        elif kind == "demand_surge":
            a.surge = {route: 0.0 for route in self._surge_routes(spec.target)}
            a.target = spec.target
        elif kind == "lane_block":
            a.target = self._pick_lane(spec)
            out.calls.append(CloseLane(a.target))
            a.restore = [OpenLane(a.target)]
        else:  # sensor_noise
            a.target = "all vehicles"
            out.noise_sigma = max(out.noise_sigma, spec.sigma)
        self.log.append(Injection(kind, t, a.end, a.target, "start"))
        return a

    def _hold(self, a: _Active, t: float, out: Commands) -> None:
        kind = a.spec.kind
        if a.light >= 0:
            out.frozen.add(a.light)
        elif kind == "demand_surge":
            self._surge(a, out)
        elif kind == "sensor_noise":
            out.noise_sigma = max(out.noise_sigma, a.spec.sigma)
        elif kind == "lane_block":
            pass  # closed until _finish opens it
        elif a.target:
            out.blocked.add(a.target)
            if a.hold_from is not None and t >= a.hold_from - 1e-9:  # hard_brake: stopped, now stand
                out.calls.append(SetSpeed(a.target, 0.0))
                a.hold_from = None

    def _finish(self, a: _Active, t: float, snap: Snapshot, out: Commands, gone: bool) -> None:
        if not gone:
            out.calls += a.restore
        if a.light >= 0:
            out.released.add(a.light)
        self.log.append(Injection(a.spec.kind, a.start, t, a.target, "left the network" if gone else "end"))

    def _pick_vehicle(self, rule: str, snap: Snapshot, sim, fits=None, edges: tuple[str, ...] = ()) -> str | None:
        """A random vehicle of ``rule`` on an ordinary, non-exit road (one of ``edges`` when given, and
        for which ``fits(vid)`` holds, when given), or None."""
        cavs = set(snap.cav_ids)
        if rule == "any":
            pool = list(snap.ids)
        elif rule == "cav":
            pool = [v for v in snap.ids if v in cavs]
        elif rule == "human":
            pool = [v for v in snap.ids if v not in cavs]
        else:
            pool = [rule] if rule in snap.ids else []
        order = self._rng.permutation(len(pool)) if pool else []
        for i in order:  # the first one on an ordinary, non-exit road
            road = sim.road(pool[i])
            if (road and not road.startswith(":") and road not in self._exits and (not edges or road in edges)
                    and (fits is None or fits(pool[i]))):
                return pool[i]
        return None

    def _pick_lane(self, spec: FaultSpec) -> str:
        if spec.target != "any":
            return spec.target
        pool = [lane for edge, lanes in self._lanes.items() if not spec.edges or edge in spec.edges for lane in lanes]
        return pool[int(self._rng.integers(len(pool)))]

    def _pick_light(self, rule: str) -> int:
        if rule.startswith("tl_") and rule[3:].isdigit() and int(rule[3:]) < len(self._lights):
            return int(rule[3:])
        return int(self._rng.integers(len(self._lights)))

    def _surge_routes(self, rule: str) -> list[str]:
        if rule in ("all", "any"):
            return list(self._entries)
        return [r for r, role in ((r, v[0]) for r, v in self._entries.items()) if rule in (r, role)]

    def _surge(self, a: _Active, out: Commands) -> None:
        """Insert (multiplier - 1) x the entry's inflow as extra vehicles, keeping its mix."""
        for route, owed in a.surge.items():
            role, rate, speed = self._entries[route]
            owed += (a.spec.multiplier - 1.0) * rate * self._step / 3600.0
            while owed >= 1.0:
                owed -= 1.0
                if role == "ramp":  # the on-ramp carries humans only
                    vtype = "human"
                elif self._rng.random() < self._cav_share:
                    vtype = "cav"
                else:
                    vtype = "human_lc" if self._rng.random() < self._lc_share else "human"
                vid = f"{'cav' if vtype == 'cav' else 'human'}_surge.{self._surge_count}"
                self._surge_count += 1
                out.calls.append(AddVehicle(vid, route, vtype, self._depart_lane, speed))
            a.surge[route] = owed


def multi_lanes(spec: NetworkSpec) -> dict[str, list[str]]:
    """Lane ids of every non-exit edge with two or more lanes (where a lane_block leaves a way past)."""
    return {e["id"]: [f"{e['id']}_{i}" for i in range(int(e["numLanes"]))] for e in spec.edges
            if int(e["numLanes"]) >= 2 and e["id"] not in spec.exits}


def _entry_rates(cfg: ScenarioConfig, spec: NetworkSpec) -> dict[str, tuple[str, float, float]]:
    """Entry route -> (role, inflow veh/h, depart speed m/s) of an open network."""
    d = cfg.demand
    inflow = [role for role in spec.entries if role in spec.inflow_roles]  # the entries' order
    out = {spec.entries[role]: (spec.surge_roles.get(spec.entries[role], role), d.inflow, d.depart_speed)
           for role in inflow}
    if "ramp" in spec.entries and d.ramp_inflow > 0:
        out[spec.entries["ramp"]] = ("ramp", d.ramp_inflow, d.ramp_depart_speed)
    return out


# -- config-time validation of fault targets ------------------------------------------------------
_VEHICLE_ID = re.compile(r"^(?P<prefix>[A-Za-z0-9_]+)\.(?P<n>0|[1-9][0-9]*)$")  # "<flow or init>.<n>"
_LIGHT_ID = re.compile(r"^tl_(0|[1-9][0-9]*)$")


def target_problem(cfg: ScenarioConfig) -> str | None:
    """Why a fault of ``cfg``'s schedule has a ``target`` that can match nothing, else None.

    The legitimate targets per kind, as :class:`Injectors` picks them:

    * ``stall``, ``hard_brake``: "any", "human", "cav" (when the scenario has such vehicles) or a
      vehicle id the demand can produce: ``human_init.<k>`` / ``cav_init.<k>`` (placed at reset),
      ``<flow>.<n>`` of an inflow (e.g. ``human_main.3``, ``cav_main.0``, ``human_ramp.1``,
      ``human_route_bot0_0.2``; n below the flow's vehicle count) and ``human_surge.<n>`` /
      ``cav_surge.<n>`` when a demand_surge is scheduled. Agent names (``cav_0``) are not vehicle ids.
    * ``aggressive_driver``: always a human: "any" or "human".
    * ``signal_failure``: "any", "any_light" or "tl_<i>" for one of the scenario's lights.
    * ``demand_surge``: "all", "any", an entry role ("main"; "ramp" when it has an inflow; on the grid
      "east_west" or "north_south") or an entry route.
    * ``sensor_noise``: every vehicle: "any" or "all".
    * ``lane_block``: "any" or a lane id of a non-exit edge with two or more lanes (of ``edges`` when
      given); a network without such an edge (figure eight, merge, grid: one lane) has none.
    """
    spec = build_spec(cfg.network)
    vehicles = None
    for i, f in enumerate(cfg.faults):
        where, t = f"faults[{i}] ({f.kind}): target {f.target!r}", f.target
        problem = _placement_problem(i, f, spec)
        if problem:
            return problem
        if f.kind == "lane_block":
            continue
        if f.kind in VEHICLE_FAULTS:
            vehicles = vehicles or _vehicle_ids(cfg, spec)
            rules = ("any", "human") if f.kind == "aggressive_driver" else ("any", "human", "cav")
            if t in rules:
                if not vehicles[t]:
                    return f"{where} matches no vehicle: this scenario has no {t} vehicles"
                continue
            if f.kind != "aggressive_driver" and _known_vehicle(t, vehicles):
                continue
            names = ", ".join(repr(r) for r in rules)
            ids = "" if f.kind == "aggressive_driver" else f" or a vehicle id such as {_examples(vehicles)}"
            hint = " (agent names are not vehicle ids)" if re.fullmatch(r"(cav|tl)_\d+", t) else ""
            return f"{where} matches no vehicle{hint}{_close(t, rules)}; use {names}{ids}"
        if f.kind == "signal_failure":
            n = len(spec.lights)
            if t in ("any", "any_light") or (_LIGHT_ID.match(t) and int(t[3:]) < n):
                continue
            return (f"{where} matches no traffic light{_close(t, ('any_light',))}; use 'any_light' or one of "
                    f"tl_0..tl_{n - 1}")
        if f.kind == "demand_surge":
            entries = _entry_rates(cfg, spec)
            names = sorted({"all", "any", *entries, *(role for role, _, _ in entries.values())})
            if t not in names:
                return f"{where} matches no entry with an inflow{_close(t, names)}; use one of {', '.join(names)}"
        if f.kind == "sensor_noise" and t not in ("any", "all"):
            return f"{where}: sensor noise acts on every vehicle; use 'any' or 'all'"
    return None


def _placement_problem(i: int, f: FaultSpec, spec: NetworkSpec) -> str | None:
    """Why fault ``i``'s ``edges`` (or a lane_block's target) match nothing in the network, else None."""
    edge_ids = sorted(e["id"] for e in spec.edges if e["id"] not in spec.exits)
    wrong = [e for e in f.edges if e not in edge_ids]
    if wrong:
        return (f"faults[{i}] ({f.kind}): edges {wrong!r} {'is' if len(wrong) == 1 else 'are'} not a non-exit "
                f"edge of this network{_close(wrong[0], edge_ids)}; use some of {edge_ids}")
    if f.edges and f.kind not in (*VEHICLE_FAULTS, "lane_block"):
        return f"faults[{i}] ({f.kind}): edges applies to {', '.join(VEHICLE_FAULTS)} and lane_block only"
    if f.kind != "lane_block":
        return None
    lanes = multi_lanes(spec)
    pool = [lane for e, ls in lanes.items() if not f.edges or e in f.edges for lane in ls]
    if not pool:
        return (f"faults[{i}] (lane_block): no multi-lane edge{' among edges' if f.edges else ''} in this network "
                f"to close a lane of (multi-lane edges: {sorted(lanes) or 'none'})")
    if f.target != "any" and f.target not in pool:
        return (f"faults[{i}] (lane_block): target {f.target!r} is not a lane of a multi-lane edge"
                f"{_close(f.target, pool)}; use 'any' or one of {', '.join(pool[:8])}")
    return None


def _vehicle_ids(cfg: ScenarioConfig, spec: NetworkSpec) -> dict[str, object]:
    """What vehicles the demand can produce: ``human``/``cav``/``any`` flags, the exact initial ids,
    the flows (id prefix -> vehicle count) and the surge prefixes (unbounded)."""
    net = BuiltNetwork(spec, Path(), "")
    initial = {v.id: v.type for v in initial_vehicles(cfg, net)}
    flows: dict[str, tuple[str, int]] = {}  # flow id -> (vehicle type, most vehicles it can insert)
    end = episode_seconds(cfg) + 1.0
    for row in _flows(cfg, net, end):  # the rows of the route file, so ids never drift from demand.py
        el = ElementTree.fromstring(row)
        flows[el.get("id")] = (el.get("type"), math.ceil(float(el.get("vehsPerHour")) * end / 3600.0) + 1)
    surge: dict[str, str] = {}
    if any(f.kind == "demand_surge" and f.probability > 0 and f.multiplier > 1 for f in cfg.faults):
        entries = _entry_rates(cfg, spec)
        surge["human_surge"] = "human"
        if cfg.demand.cav_share > 0 and any(role != "ramp" for role, _, _ in entries.values()):
            surge["cav_surge"] = "cav"
    types = {*initial.values(), *(vt for vt, _ in flows.values()), *surge.values()}
    human = bool(types - {"cav"})
    return {"human": human, "cav": "cav" in types, "any": bool(types), "initial": initial, "flows": flows,
            "surge": surge}


def _known_vehicle(target: str, vehicles: dict) -> bool:
    if target in vehicles["initial"]:
        return True
    m = _VEHICLE_ID.match(target)
    if not m:
        return False
    prefix, n = m["prefix"], int(m["n"])
    if prefix in vehicles["flows"]:
        return n < vehicles["flows"][prefix][1]
    return prefix in vehicles["surge"]


def _examples(vehicles: dict) -> str:
    out = list(vehicles["initial"])[:1] + [f"{flow}.0" for flow in list(vehicles["flows"])[:2]]
    return ", ".join(out) or "human_init.0"


def _close(target: str, options) -> str:
    near = difflib.get_close_matches(target, list(options), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""
