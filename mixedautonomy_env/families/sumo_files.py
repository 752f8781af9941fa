"""Your own SUMO network (family "sumo"): a ``.net.xml`` and a route file, used as they are.

* **Build**: no netconvert - the net file is copied into the network cache, keyed by its SHA-256
  (``networks/sumo-<key>/net.net.xml``, with the manifest every entry has).
* **Spec** (:func:`read_net`, with sumolib): every non-internal edge (length, lanes, speed limit);
  every traffic light is a light agent, in sorted id order (``tl_i`` is ``sorted(tls ids)[i]``); each
  light's incoming edges go to its west, south, east and north approaches by the heading they arrive
  with (an edge heading east comes from the west; ``""`` where a light has no such approach; with
  more than four, the four best matched); exits are the edges that lead nowhere but back.
* **Demand** (:meth:`SumoFiles.demand_rows`): the route file's ``route``, ``routeDistribution``,
  ``vehicle``, ``trip`` and ``flow`` elements, each vehicle of the scenario's ``human`` or ``cav``
  type (the file's own ``vType`` s are replaced; persons and containers are dropped). The CAVs are the
  ``round(cav_share x n)`` vehicles and trips whose ids hash lowest (SHA-256 of ``"cav:" + id``): the
  same vehicles in every episode and in the fault-free twin. A flow is split into a human flow (its
  own id) and a CAV flow (``<id>_cav``) carrying ``cav_share`` of it. Departures after the episode's
  end are left out.
* **Derived values** (filled in only where the scenario leaves them out, see
  :mod:`mixedautonomy_env.calibration`): ``horizon`` from the last departure, the CAV slots from the
  fault-free mean number of vehicles, the detector thresholds measured fault-free, and the fault
  schedule of :meth:`SumoFiles.derive`.
* **State**: per edge the occupancy (vehicles x 7.5 m / (length x lanes)) and the mean speed / the
  edge's limit, then per light time in state / 60, direction, yellow flag.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import logging
import math
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from mixedautonomy_env.config import ConfigError, ScenarioConfig, SumoNetwork
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import BuiltNetwork, NetworkSpec, cache_key, cache_root, cached_entry, sumo_version

logger = logging.getLogger(__name__)

BUILD_VERSION = 1  # bump when the cache copy or the spec derivation changes
MAX_AUTO_HORIZON_S = 3600.0  # s: the derived horizon covers the route file's departures, up to an hour
MIN_AUTO_HORIZON_S = 120.0  # s
MAX_CAV_SLOTS = 32  # the derived control.cav_slots is at most this
JAM_SPACING = 7.5  # m per standing vehicle (5 m length + 2.5 m gap): occupancy 1
VEHICLES = ("vehicle", "trip", "flow")
KEPT = ("route", "routeDistribution")  # route-file elements copied as they are
DROPPED = ("vType", "vTypeDistribution")  # replaced by the scenario's vehicle types
_SLOT_HEADING = (0.0, 90.0, 180.0, 270.0)  # W, S, E, N approach: arriving heading east, north, west, south


@dataclass(frozen=True)
class NetSummary:
    """What the family reads from a ``.net.xml`` (see the module docstring)."""

    edges: tuple[dict, ...]  # rows: id, from, to, length (m), numLanes, speed (m/s)
    lights: tuple[str, ...]  # sorted tls ids
    approaches: dict[str, tuple[str, str, str, str]]
    exits: tuple[str, ...]
    open_lanes: tuple[str, ...]  # multi-lane non-exit edges whose every lane admits passenger cars


@dataclass(frozen=True)
class RouteSummary:
    """The route file's elements that the demand keeps, in file order, and its last departure (s)."""

    kept: tuple[str, ...]  # route / routeDistribution elements, as XML
    vehicles: tuple[tuple[str, float, ElementTree.Element], ...]  # (tag, depart or begin s, element)
    last_depart: float
    dropped: tuple[str, ...]  # tags left out (persons, containers, ...)


def file_digest(path: str) -> str:
    """SHA-256 of a file, cached per file version (path, mtime, size)."""
    st = os.stat(path)
    return _digest(path, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=64)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _checked_file(path: str, key: str, what: str, fix: str) -> str:
    if not path:
        raise ConfigError(f"{key} is empty: {fix}")
    if not os.path.isfile(path):
        raise ConfigError(f"{key}: no such file {path!r} ({what}); {fix}")
    return path


def read_net(path: str) -> NetSummary:
    """The :class:`NetSummary` of the net file ``path``; a ConfigError naming the problem and its fix
    for a missing file, a file sumolib cannot read as a network, or a network with no edges."""
    _checked_file(path, "network.net_file", "your .net.xml",
                  "pass the path of a SUMO network (netconvert, netgenerate or netedit output)")
    return _read_net(path, file_digest(path))


@functools.lru_cache(maxsize=16)
def _read_net(path: str, digest: str) -> NetSummary:
    import sumolib

    try:
        net = sumolib.net.readNet(path, withPrograms=True)
    except Exception as exc:  # sumolib raises the XML parser's errors, or worse on non-network XML
        raise ConfigError(f"network.net_file {path!r} is not a SUMO network sumolib can read ({exc}); pass a "
                          ".net.xml written by netconvert, netgenerate or netedit") from None
    edges = [e for e in net.getEdges() if not e.getID().startswith(":")]
    if not edges:
        raise ConfigError(f"network.net_file {path!r} has no edges: vehicles need roads. Build the network with "
                          "netconvert (from OSM or plain XML), netgenerate or netedit and pass that .net.xml")
    rows = tuple({"id": e.getID(), "from": e.getFromNode().getID(), "to": e.getToNode().getID(),
                  "length": round(e.getLength(), 4), "numLanes": e.getLaneNumber(), "speed": e.getSpeed()}
                 for e in edges)
    exits = tuple(e.getID() for e in edges
                  if all(o.getToNode() is e.getFromNode() for o in e.getOutgoing()))
    lights = tuple(sorted(tl.getID() for tl in net.getTrafficLights()))
    approaches = {tl.getID(): _approaches(tl.getEdges()) for tl in net.getTrafficLights()}
    open_lanes = tuple(e.getID() for e in edges if e.getLaneNumber() >= 2 and e.getID() not in exits
                       and all(lane.allows("passenger") for lane in e.getLanes()))
    return NetSummary(rows, lights, {tl: approaches[tl] for tl in lights}, exits, open_lanes)


def _heading(edge: Any) -> float:
    """The direction (degrees, 0 = east, counter-clockwise) an edge arrives in at its end."""
    shape = edge.getShape()
    (x0, y0), (x1, y1) = shape[-2], shape[-1]
    return math.degrees(math.atan2(y1 - y0, x1 - x0)) % 360.0


def _approaches(incoming: Any) -> tuple[str, str, str, str]:
    """(W, S, E, N) approach edges of a light: the assignment of its incoming edges (at most one each)
    with the least total angle between each edge's arriving heading and its slot's (an empty slot costs
    90 degrees); ties go to the edge with more lanes, then the lower id."""
    edges = sorted(incoming, key=lambda e: (-e.getLaneNumber(), e.getID()))[:8]
    heading = [_heading(e) for e in edges]

    def cost(choice: tuple[int | None, ...]) -> float:
        return sum(90.0 if i is None else abs((heading[i] - h + 180.0) % 360.0 - 180.0)
                   for i, h in zip(choice, _SLOT_HEADING))

    options = itertools.permutations([*range(len(edges)), None, None, None, None], 4)
    best = min(dict.fromkeys(options), key=cost)
    return tuple("" if i is None else edges[i].getID() for i in best)  # type: ignore[return-value]


def read_routes(path: str) -> RouteSummary:
    """The :class:`RouteSummary` of the route file ``path``; a ConfigError for a missing file, one that
    is not XML, or one with no vehicle, trip or flow."""
    _checked_file(path, "network.route_file", "your route file",
                  "pass a SUMO route file with vehicles, trips or flows (e.g. from randomTrips.py or duarouter)")
    return _read_routes(path, file_digest(path))


@functools.lru_cache(maxsize=16)
def _read_routes(path: str, digest: str) -> RouteSummary:
    try:
        root = ElementTree.parse(path).getroot()
    except ElementTree.ParseError as exc:
        raise ConfigError(f"network.route_file {path!r} is not valid XML ({exc}); pass a SUMO route file "
                          "(<routes> with vehicles, trips or flows)") from None
    kept, vehicles, dropped = [], [], []
    for el in root:
        tag = el.tag.rsplit("}", 1)[-1]
        if tag in KEPT:
            kept.append(ElementTree.tostring(el, encoding="unicode").strip())
        elif tag in VEHICLES:
            vehicles.append((tag, _time(el.get("begin" if tag == "flow" else "depart")), el))
        elif tag not in DROPPED:
            dropped.append(tag)
    if not vehicles:
        raise ConfigError(f"network.route_file {path!r} has no <vehicle>, <trip> or <flow>: nothing would drive. "
                          "Generate demand, e.g. randomTrips.py -n your.net.xml --validate -o trips.rou.xml")
    if dropped:
        logger.warning("%s: left out %s (only routes, vehicles, trips and flows are used)", path,
                       ", ".join(sorted(set(dropped))))
    last = max((_time(el.get("end")) if tag == "flow" and el.get("end") else t) for tag, t, el in vehicles)
    return RouteSummary(tuple(kept), tuple(vehicles), last, tuple(sorted(set(dropped))))


def _time(value: str | None) -> float:
    """A departure time in s (0 for a missing or symbolic one such as "triggered")."""
    try:
        return float(value) if value is not None else 0.0
    except ValueError:
        return 0.0


def _rank(vid: str) -> bytes:
    return hashlib.sha256(f"cav:{vid}".encode()).digest()


def _row(el: ElementTree.Element, **attrs: str) -> str:
    """``el`` as XML with ``attrs`` set (its children kept)."""
    copy = ElementTree.Element(el.tag.rsplit("}", 1)[-1], {**el.attrib, **attrs})
    copy.extend(list(el))
    return ElementTree.tostring(copy, encoding="unicode").strip()


def _split_flow(el: ElementTree.Element, shares: dict[str, float]) -> list[str]:
    """One flow per vehicle type with a share > 0, each carrying that share of the flow's vehicles."""
    out = []
    number = el.get("number")
    counts = _largest_remainder(int(number), shares) if number is not None else {}
    for vtype, share in shares.items():
        if share <= 0 or (number is not None and counts[vtype] == 0):
            continue
        attrs = {"type": vtype, "id": el.get("id") if vtype == "human" else f"{el.get('id')}_{vtype}"}
        if share < 1:
            for key in ("vehsPerHour", "perHour", "probability"):
                if el.get(key) is not None:
                    attrs[key] = f"{float(el.get(key)) * share:.6g}"
            period = el.get("period")
            if period is not None:
                match = re.fullmatch(r"exp\((.*)\)", period)
                attrs["period"] = f"exp({float(match[1]) * share:.6g})" if match else f"{float(period) / share:.6g}"
        if number is not None:
            attrs["number"] = str(counts[vtype])
        out.append(_row(el, **attrs))
    return out


def _largest_remainder(n: int, shares: dict[str, float]) -> dict[str, int]:
    raw = {k: n * s for k, s in shares.items()}
    counts = {k: math.floor(v) for k, v in raw.items()}
    for k in sorted(raw, key=lambda k: counts[k] - raw[k])[: n - sum(counts.values())]:
        counts[k] += 1
    return counts


@dataclass(frozen=True)
class SumoState:
    """The centralized state of a user network (2 x edges + 3 x lights values, in [0, 1]): per edge
    (``edges`` order, the net file's) occupancy = vehicles x 7.5 m / (length x lanes) and mean speed /
    the edge's speed limit (0 when empty); per light (``tl_i`` order) time in state / 60 s, direction
    (0 north-south, 1 east-west) and the yellow flag."""

    edges: tuple[str, ...]
    capacity: tuple[float, ...]  # m of lane per edge / JAM_SPACING: vehicles at occupancy 1
    speed_limit: tuple[float, ...]  # m/s
    lights: int

    @property
    def size(self) -> int:
        return 2 * len(self.edges) + 3 * self.lights

    def __call__(self, inputs: StateInputs) -> np.ndarray:
        veh, lights = inputs.vehicles(), inputs.lights
        index = {e: i for i, e in enumerate(self.edges)}
        count, speed = np.zeros(len(self.edges)), np.zeros(len(self.edges))
        for lane, v in zip(veh["lane"], veh["speed"]):
            i = index.get(lane.rsplit("_", 1)[0])
            if i is not None:
                count[i] += 1
                speed[i] += v
        occupancy = count / np.asarray(self.capacity)
        mean = np.divide(speed, count * np.asarray(self.speed_limit), out=np.zeros_like(speed), where=count > 0)
        parts = [occupancy, mean]
        if self.lights:
            parts += [lights.timer / 60.0, lights.direction, lights.yellow]
        return np.clip(np.concatenate(parts), 0.0, 1.0).astype(np.float32)


class SumoFiles:
    name = "sumo"
    headline = "mean_speed_kmh"  # km/h
    expert = {"rule": "max_pressure"}  # its lights (if any), with the default parameters; CAVs: the default rule
    network = SumoNetwork
    # detector thresholds measured on fault-free episodes when the scenario leaves them out
    calibrate = ("slow_time", "red_wait_limit", "light_stuck_time", "reference_outflow", "throughput_after",
                 "throughput_fraction")

    def build_spec(self, net: SumoNetwork) -> NetworkSpec:
        s = read_net(net.net_file)
        return NetworkSpec("sumo", (), s.edges, (), {}, lights=s.lights, approaches=s.approaches, exits=s.exits,
                           inflow_roles=())

    def build(self, net: SumoNetwork) -> BuiltNetwork:
        """The net file copied into the cache entry ``networks/sumo-<key>``, key = hash of its SHA-256,
        :data:`BUILD_VERSION` and the SUMO version."""
        spec = self.build_spec(net)
        key = cache_key("sumo", file_digest(net.net_file), BUILD_VERSION, sumo_version())
        folder = cache_root() / "networks" / f"sumo-{key}"
        path = cached_entry(folder, lambda tmp: shutil.copyfile(net.net_file, tmp / "net.net.xml"),
                            f"sumo ({net.net_file})")
        return BuiltNetwork(spec, path, key)

    def state_size(self, cfg: ScenarioConfig) -> int:
        s = read_net(cfg.network.net_file)
        return 2 * len(s.edges) + 3 * len(s.lights)

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> SumoState:
        return SumoState(tuple(e["id"] for e in spec.edges),
                         tuple(float(e["length"]) * int(e["numLanes"]) / JAM_SPACING for e in spec.edges),
                         tuple(max(float(e["speed"]), 0.1) for e in spec.edges), len(spec.lights))

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        raise ConfigError("a user network places no vehicles at reset: its route file is the demand")

    def demand_rows(self, cfg: ScenarioConfig, spec: NetworkSpec) -> tuple[str, ...]:
        """The route file's rows for the scenario's route file (see the module docstring), departures
        sorted, those after the episode's end left out."""
        routes = read_routes(cfg.network.route_file)
        end = (cfg.warmup_steps + cfg.horizon) * cfg.step_length + 1.0
        d = cfg.demand
        humans = {"human": 1.0 - d.human_lane_changers, "human_lc": d.human_lane_changers}
        singles = [el.get("id") for tag, t, el in routes.vehicles if tag != "flow" and t <= end]
        ranked = sorted(singles, key=_rank)
        cavs = set(ranked[: round(d.cav_share * len(ranked))])
        lane_changers = set(sorted((v for v in singles if v not in cavs), key=lambda v: _rank(f"lc:{v}"))
                            [: round(d.human_lane_changers * (len(singles) - len(cavs)))])
        shares = {"cav": d.cav_share, **{k: (1.0 - d.cav_share) * s for k, s in humans.items()}}
        rows = list(routes.kept)
        for tag, t, el in sorted(routes.vehicles, key=lambda v: v[1]):
            if t > end:
                continue
            if tag == "flow":
                rows += _split_flow(el, shares)
            else:
                vid = el.get("id")
                rows.append(_row(el, type="cav" if vid in cavs else "human_lc" if vid in lane_changers else "human"))
        return tuple(rows)

    def prepare(self, data: dict[str, Any], base: Path | None) -> dict[str, Any]:
        """The scenario table with its file paths resolved (relative ones against ``base``, else the
        working folder), both files read (a ConfigError naming the problem otherwise), demand keys
        that would have no effect rejected, and derived where left out: ``horizon`` = the route
        file's last departure, within [:data:`MIN_AUTO_HORIZON_S`, :data:`MAX_AUTO_HORIZON_S`] s, and
        ``reward.target_velocity`` = the edges' speed limit weighted by their length (m/s)."""
        data = dict(data)
        network = dict(data.get("network") or {})
        for key in ("net_file", "route_file"):
            value = network.get(key)
            if not isinstance(value, (str, os.PathLike)) or not str(value):
                raise ConfigError(f"network.{key} must be the path of your "
                                  f"{'.net.xml' if key == 'net_file' else 'route file'}, got {value!r}")
            path = Path(value).expanduser()
            network[key] = str((base / path if base is not None and not path.is_absolute() else path).resolve())
        data["network"] = network
        summary, routes = read_net(network["net_file"]), read_routes(network["route_file"])
        reward = dict(data.get("reward") or {})
        if "target_velocity" not in reward:  # the speed limit, weighted by edge length
            total = sum(e["length"] for e in summary.edges) or 1.0
            reward["target_velocity"] = round(sum(e["length"] * e["speed"] for e in summary.edges) / total, 2)
            data["reward"] = reward
        demand = data.get("demand") or {}
        share = demand.get("cav_share", 0.0)
        if isinstance(share, (int, float)) and not isinstance(share, bool) and not 0.0 <= share <= 1.0:
            raise ConfigError(f"cav_share must be within [0, 1] (the share of the route file's vehicles that are "
                              f"CAVs), got {share!r}")
        for key in ("humans", "cavs", "inflow", "ramp_inflow"):
            if demand.get(key):
                raise ConfigError(f"demand.{key} has no effect on your own network: its route file is the demand "
                                  f"(add vehicles, trips or flows to {network['route_file']})")
        if "horizon" not in data:
            step = float(data.get("sim_step", 1.0)) * int(data.get("sims_per_step", 1))
            seconds = min(max(routes.last_depart, MIN_AUTO_HORIZON_S), MAX_AUTO_HORIZON_S)
            data["horizon"] = max(1, math.ceil(seconds / step - 1e-9))
        return data

    def derive(self, cfg: ScenarioConfig, measured: dict[str, Any]) -> dict[str, Any]:
        """Values for the keys the scenario leaves out, from its calibrated config ``cfg`` (detector
        thresholds already measured) and the fault-free measurements: ``control.cav_slots`` = the
        expected number of CAVs in the network at once (cav_share x the fault-free mean number of
        vehicles, rounded up, at most :data:`MAX_CAV_SLOTS`), and the fault schedule - a stall and a
        hard brake of any vehicle, a lane block where the network has multi-lane roads open to cars,
        a stuck light (signal_failure) where it has lights - each lasting past its detector's threshold
        (vehicle faults: ``slow_time`` + the longest fault-free red wait + 10 s, at least 30 s; a lane
        block 30 s more; a stuck light ``light_stuck_time`` + 60 s) and starting inside the episode,
        once the network has filled (see docs/from_sumo.md)."""
        d, dt = cfg.detectors, cfg.step_length
        horizon_s = cfg.horizon * dt
        filled = min(float(measured.get("filled_s", 0.0)), 0.4 * horizon_s)
        window = [round(max(filled, 0.15 * horizon_s), 1), round(0.6 * horizon_s, 1)]
        # a struck vehicle may be waiting at a red light already: it must stand on for slow_time after the
        # longest fault-free red (+ 10 s) to be told from the queue it stands in
        red = max((float(r["red_wait_s"]) for r in measured.get("runs", ())), default=0.0)
        slow = max(30.0, math.ceil(d.slow_time + red + 10.0))
        faults: list[dict[str, Any]] = [
            {"kind": "stall", "target": "any", "start_window": window, "duration": slow, "probability": 0.8},
            {"kind": "hard_brake", "target": "any", "start_window": window, "duration": slow, "probability": 0.5},
        ]
        summary = read_net(cfg.network.net_file)
        if summary.open_lanes:
            every = len(summary.open_lanes) == sum(e["numLanes"] >= 2 and e["id"] not in summary.exits
                                                   for e in summary.edges)
            faults.append({"kind": "lane_block", "target": "any", "start_window": window,
                           "duration": slow + 30.0, "probability": 0.5,
                           **({} if every else {"edges": list(summary.open_lanes)})})
        if summary.lights:
            faults.append({"kind": "signal_failure", "target": "any_light", "start_window": window,
                           "duration": d.light_stuck_time + 60.0, "probability": 0.5})
        slots = math.ceil(cfg.demand.cav_share * float(measured.get("vehicles_mean", 0.0)) - 1e-9)
        slots = min(max(slots, 1 if cfg.demand.cav_share > 0 else 0), MAX_CAV_SLOTS)
        return {"control": {"cav_slots": slots}, "faults": faults}

    def variant(self, net_file: str | os.PathLike, route_file: str | os.PathLike, cav_share: float,
                scenario_id: str | None = None) -> dict[str, Any]:
        """The scenario table of :func:`mixedautonomy_env.from_sumo` (before the family's TOML)."""
        stem = Path(net_file).name.split(".")[0]
        sid = scenario_id or "sumo_" + (re.sub(r"[^a-z0-9_]+", "_", stem.lower()).strip("_") or "network")
        return {"id": sid, "family": self.name, "description": f"your network {Path(net_file).name} with "
                f"{Path(route_file).name}", "network": {"net_file": str(net_file), "route_file": str(route_file)},
                "demand": {"cav_share": cav_share}}


FAMILY = SumoFiles()
