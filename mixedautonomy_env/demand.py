"""Demand: vehicle types, routes, initial vehicles and inflows as a SUMO route file.

Humans are SUMO IDM vehicles with Flow's parameters; CAVs are their own vehicle type, driven by SUMO's
IDM until an agent commands them. Vehicle ids start with their type: ``human...`` or ``cav...``
(a user network's vehicles keep their route file's ids).
Closed networks (figure eight) place all vehicles at reset and loop them for the whole episode (route
``repeat``); open networks insert by flows (``vehsPerHour``); a user network's route file adds its own
vehicles, trips and flows (:func:`family_rows`). The file is cached under a hash of
everything that goes into it, and rewritten whenever its content no longer matches that hash.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from mixedautonomy_env import families
from mixedautonomy_env.config import ScenarioConfig, VehicleType
from mixedautonomy_env.networks import BuiltNetwork, NetworkSpec, cache_key, cache_root

logger = logging.getLogger(__name__)

LANE_CHANGER_MODE = 1621  # SUMO's default lane-change behaviour, used for lane-changing humans


@dataclass(frozen=True)
class InitialVehicle:
    """A vehicle placed at reset: id, vehicle type, route id, start edge position (m)."""

    id: str
    type: str
    route: str
    pos: float


@dataclass(frozen=True)
class Demand:
    """A written route file and what it contains."""

    route_file: Path
    initial: tuple[InitialVehicle, ...]
    modes: dict[str, tuple[int, int]]  # vehicle type -> (speed mode, lane-change mode)


def vehicle_types(cfg: ScenarioConfig) -> dict[str, VehicleType]:
    """The vehicle types of a scenario by SUMO id: human, optional human_lc, cav."""
    types = {"human": cfg.human, "cav": cfg.cav}
    if cfg.demand.human_lane_changers > 0:
        types["human_lc"] = dataclasses.replace(cfg.human, lane_change_mode=LANE_CHANGER_MODE)
    return types


def episode_seconds(cfg: ScenarioConfig) -> float:
    """Simulated seconds of one episode, warm-up included."""
    return (cfg.warmup_steps + cfg.horizon) * cfg.step_length


def build_demand(cfg: ScenarioConfig, net: BuiltNetwork) -> Demand:
    """Write (or reuse from the cache) the route file of a scenario."""
    types = vehicle_types(cfg)
    initial = initial_vehicles(cfg, net)
    end = episode_seconds(cfg) + 1.0
    text = _route_xml(cfg, net, types, initial, end)
    key = cache_key(text)
    path = cache_root() / "routes" / f"{cfg.family}-{key}.rou.xml"
    if not _holds(path, text):  # missing, truncated or edited: (re)write it atomically
        if path.exists():
            logger.warning("route cache file %s does not match its content hash; rewriting it", path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.{id(text)}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    modes = {name: (vt.speed_mode, vt.lane_change_mode) for name, vt in types.items()}
    return Demand(path, initial, modes)


def _holds(path: Path, text: str) -> bool:
    """Whether the cached route file holds exactly ``text`` (its name is the hash of that text)."""
    try:
        return path.read_text() == text
    except (OSError, UnicodeDecodeError):
        return False


def _spread(n_total: int, n_cav: int) -> set[int]:
    """Indices of ``n_cav`` CAVs spread evenly among ``n_total`` vehicles."""
    return {math.floor(k * n_total / n_cav) for k in range(n_cav)} if n_cav else set()


def initial_vehicles(cfg: ScenarioConfig, net: BuiltNetwork) -> tuple[InitialVehicle, ...]:
    """Vehicles placed at reset, in insertion order.

    Where they stand is the family's ``place`` (figure eight: evenly around the loop; grid: one per
    entry in turn; merge and bottleneck: evenly along the main route); CAVs are spread evenly.
    """
    n = cfg.demand.humans + cfg.demand.cavs
    if n == 0:
        return ()
    cav_index = _spread(n, cfg.demand.cavs)
    lengths = {e["id"]: float(e["length"]) for e in net.spec.edges}
    family = families.get(net.spec.family)
    out, counts = [], {"human": 0, "cav": 0}
    for k in range(n):
        kind = "cav" if k in cav_index else "human"
        route, _, pos = family.place(net.spec, lengths, k, n)
        out.append(InitialVehicle(f"{kind}_init.{counts[kind]}", kind, route, round(pos, 2)))
        counts[kind] += 1
    return tuple(out)


def family_rows(cfg: ScenarioConfig, spec: NetworkSpec) -> tuple[str, ...]:
    """The route-file rows the family's own demand adds (its ``demand_rows`` hook: a user network's
    routes, vehicles, trips and flows), () for the families whose demand is all config."""
    rows = getattr(families.get(spec.family), "demand_rows", None)
    return tuple(rows(cfg, spec)) if rows is not None else ()


def _attrs(**kw: object) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None)


def _vtype_xml(name: str, vt: VehicleType) -> str:
    color = {"cav": "1,0,0", "human": "1,1,1", "human_lc": "0.8,0.8,1"}[name]
    return "  <vType " + _attrs(
        id=name, accel=vt.accel, decel=vt.decel, emergencyDecel=vt.emergency_decel, tau=vt.tau,
        minGap=vt.min_gap, maxSpeed=vt.max_speed, delta=vt.delta, speedFactor=vt.speed_factor,
        speedDev=vt.speed_dev, sigma=vt.sigma, actionStepLength=vt.action_step_length or None,
        impatience=vt.impatience, length=vt.length, carFollowModel="IDM",
        laneChangeModel="LC2013", emissionClass=vt.emission_class, color=color,
    ) + "/>"


def _route_xml(cfg: ScenarioConfig, net: BuiltNetwork, types: dict[str, VehicleType],
               initial: tuple[InitialVehicle, ...], end: float) -> str:
    spec = net.spec
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    lines += [_vtype_xml(name, vt) for name, vt in types.items()]
    if spec.loop:
        lengths = sum(float(e["length"]) for e in spec.edges if e["id"] in spec.loop)
        repeat = math.ceil(end * cfg.network.speed_limit / lengths) + 2
        for rid, edges in spec.routes.items():
            lines.append(f'  <route {_attrs(id=rid, edges=" ".join(edges), repeat=repeat)}/>')
    else:
        for rid, edges in spec.routes.items():
            lines.append(f'  <route {_attrs(id=rid, edges=" ".join(edges))}/>')
        main = spec.routes.get(spec.entries.get("main", ""), ())
        for i, e in enumerate(main):  # suffixes of the main route, for vehicles placed at reset
            lines.append(f'  <route {_attrs(id=f"from_{e}", edges=" ".join(main[i:]))}/>')
    lines += [f"  {row}" for row in family_rows(cfg, spec)]
    for v in initial:
        lines.append("  <vehicle " + _attrs(id=v.id, type=v.type, route=v.route, depart="0",
                                             departPos=v.pos, departSpeed="0", departLane="free") + "/>")
    lines += _flows(cfg, net, end)
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def _flows(cfg: ScenarioConfig, net: BuiltNetwork, end: float) -> list[str]:
    spec, d = net.spec, cfg.demand
    rows: list[tuple[str, str, str, float, float]] = []  # id, type, route, veh/h, depart speed
    human_types = [("human", 1.0 - d.human_lane_changers), ("human_lc", d.human_lane_changers)]
    entries = [(role, spec.entries[role]) for role in spec.inflow_roles if role in spec.entries]
    for role, route in entries:
        for vtype, share in human_types:
            rows.append((f"{vtype}_{role}", vtype, route, d.inflow * (1 - d.cav_share) * share, d.depart_speed))
        rows.append((f"cav_{role}", "cav", route, d.inflow * d.cav_share, d.depart_speed))
    if "ramp" in spec.entries and d.ramp_inflow > 0:
        rows.append(("human_ramp", "human", spec.entries["ramp"], d.ramp_inflow, d.ramp_depart_speed))
    return [
        "  <flow " + _attrs(id=fid, type=vtype, route=route, begin="0", end=f"{end:g}",
                            vehsPerHour=f"{vph:.6g}", departLane=cfg.demand.depart_lane,
                            departSpeed=f"{speed:g}") + "/>"
        for fid, vtype, route, vph, speed in rows if vph > 0
    ]
