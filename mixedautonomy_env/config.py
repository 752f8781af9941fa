"""Scenario configuration: small frozen dataclasses, loaded from TOML and validated.

A scenario is one :class:`ScenarioConfig`. Its TOML file (``configs/scenarios/<id>.toml``) names a
``family``; the family's shared values live in ``configs/families/<family>.toml`` and the variant file
sets only what differs. Both files, and every user override, go through :func:`build_config`, which
rejects unknown keys and ill-typed values with an error naming the dotted key, so a typo never passes
silently.

Units everywhere: metres (m), seconds (s), metres per second (m/s), m/s^2, vehicles per hour (veh/h).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Union

Family = Literal["bottleneck", "figure_eight", "grid", "merge"]
FAMILIES: tuple[str, ...] = typing.get_args(Family)


class ConfigError(ValueError):
    """A scenario config or override is malformed; the message names the key and the fix."""


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vehicle type (``vType``). Humans use SUMO's IDM with these parameters.

    ``speed_mode`` and ``lane_change_mode`` are SUMO's bit sets (e.g. 1 = safe speed only,
    9 = safe speed + right of way, 25 = + brake at red, 31 = all checks; lane change 0 = never,
    512 = no lane changes except safety, 1621 = SUMO default behaviour).
    """

    accel: float = 2.6  # m/s^2, maximum acceleration
    decel: float = 4.5  # m/s^2, comfortable deceleration
    emergency_decel: float = 9.0  # m/s^2
    tau: float = 1.0  # s, desired time headway
    min_gap: float = 2.5  # m, standstill gap
    max_speed: float = 30.0  # m/s
    delta: float = 4.0  # IDM acceleration exponent
    speed_factor: float = 1.0  # multiplier on the lane speed limit
    speed_dev: float = 0.1  # std of the per-vehicle speed factor
    impatience: float = 0.5
    length: float = 5.0  # m
    speed_mode: int = 25
    lane_change_mode: int = 512
    emission_class: str = "HBEFA4/PC_petrol_Euro-4"


@dataclass(frozen=True)
class FigureEightNetwork:
    """Flow's figure eight: two 3/4 rings joined by a crossing. Closed network."""

    radius: float = 30.0  # m, ring radius
    lanes: int = 1
    speed_limit: float = 30.0  # m/s
    resolution: int = 40  # shape points per ring


@dataclass(frozen=True)
class MergeNetwork:
    """Flow's merge: a one-lane highway with an on-ramp joining at 45 degrees."""

    inflow_edge_length: float = 100.0  # m, first highway edge and first ramp edge
    pre_merge_length: float = 500.0  # m, highway before the merge
    post_merge_length: float = 100.0  # m, highway after the merge
    merge_length: float = 100.0  # m, ramp edge that joins the highway
    highway_lanes: int = 1
    merge_lanes: int = 1
    speed_limit: float = 30.0  # m/s
    merge_angle: float = 45.0  # degrees


@dataclass(frozen=True)
class GridNetwork:
    """Flow's traffic-light grid: rows x cols lights, straight-through traffic only."""

    rows: int = 3
    cols: int = 3
    inner_length: float = 300.0  # m, between neighbouring lights
    entry_length: float = 300.0  # m, entry edges (Flow's short_length)
    exit_length: float = 100.0  # m, exit edges (Flow's long_length)
    lanes: int = 1
    speed_limit: float = 35.0  # m/s


@dataclass(frozen=True)
class BottleneckNetwork:
    """Flow's Bay Bridge bottleneck: lanes narrow twice (4S -> 2S -> S in Flow)."""

    lanes: tuple[int, int, int] = (4, 2, 1)  # lanes on edges 1-3, on edge 4, on edge 5
    lengths: tuple[float, float, float, float, float] = (100.0, 310.0, 140.0, 280.0, 155.0)  # m
    speed_limit: float = 23.0  # m/s


Network = FigureEightNetwork | MergeNetwork | GridNetwork | BottleneckNetwork
NETWORK_TYPES: dict[str, type] = {
    "figure_eight": FigureEightNetwork,
    "merge": MergeNetwork,
    "grid": GridNetwork,
    "bottleneck": BottleneckNetwork,
}


@dataclass(frozen=True)
class Demand:
    """Who drives. Closed networks place ``humans`` + ``cavs`` at reset; open ones insert by flows.

    ``inflow`` (veh/h) means: merge - the highway entry; bottleneck - the entry edge, all lanes
    together; grid - each entry edge. ``cav_share`` of it are CAVs, the rest humans.
    """

    humans: int = 0  # human vehicles placed at reset
    cavs: int = 0  # CAVs placed at reset (spread evenly among the humans)
    inflow: float = 0.0  # veh/h, see above
    cav_share: float = 0.0  # fraction of `inflow` that are CAVs
    ramp_inflow: float = 0.0  # veh/h of humans on the merge on-ramp
    depart_speed: float = 10.0  # m/s, speed of inserted vehicles
    ramp_depart_speed: float = 7.5  # m/s, merge on-ramp insertion speed
    depart_lane: str = "free"  # SUMO departLane of inflows ("free", "random", "best", ...)
    human_lane_changers: float = 0.0  # share of humans that use SUMO's default lane changing (1621)


@dataclass(frozen=True)
class Control:
    """What the agents control and within which bounds."""

    cav_slots: int = 0  # fixed number of CAV agents; extra CAVs drive as humans
    # when agents' actions apply: "always"; "on_faults", only while a recovery window is open; "never",
    # the no-recovery reference (CAVs on SUMO's car-following, lights on their own programme)
    actions: Literal["always", "on_faults", "never"] = "always"
    max_accel: float = 3.0  # m/s^2, upper action bound
    max_decel: float = 3.0  # m/s^2, lower action bound is -max_decel
    yellow_time: float = 3.0  # s, a switching light shows yellow this long (Flow's switch_time)


@dataclass(frozen=True)
class Reward:
    """The shared team reward (paper eqs. 9-12).

    ``desired_velocity``: eqs. 11/12, Flow's desired_velocity with ``target_velocity``.
    ``merge``: eq. 10, desired_velocity minus ``headway_weight`` * sum over controlled CAVs of
    max(``headway_threshold`` - time headway, 0) (Flow: 0.1 and 1 s).
    ``outflow``: eq. 9, outflow over the last ``outflow_window`` s in veh/h divided by
    ``outflow_per_lane`` * entry lanes (Flow: 2000 * S = 500 * 4S).
    """

    kind: Literal["desired_velocity", "merge", "outflow"] = "desired_velocity"
    target_velocity: float = 20.0  # m/s
    headway_weight: float = 0.1
    headway_threshold: float = 1.0  # s, time headway
    outflow_window: float = 5.0  # s
    outflow_per_lane: float = 500.0  # veh/h per entry lane
    zero_on_crash: bool = True  # a step with a collision earns 0 (desired-velocity term)


FaultKind = Literal["stall", "hard_brake", "aggressive_driver", "signal_failure", "demand_surge", "sensor_noise"]
FAULT_KINDS: tuple[str, ...] = typing.get_args(FaultKind)


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault of a scenario's schedule. Times are s after the episode starts (warm-up
    excluded); the start is ``start`` or, if ``start_window`` is given, drawn uniformly from it.

    ``target``: which vehicle or light - "any", "human", "cav", a vehicle id, "any_light" or
    "tl_<i>"; for demand_surge the entry ("all", "main", "ramp" or a grid entry route).
    ``probability``: chance that the fault happens in an episode (drawn from the episode seed).
    Kind parameters: ``decel`` (hard_brake, m/s^2), ``speed_factor`` (aggressive_driver: commanded
    speed / lane limit), ``multiplier`` (demand_surge), ``sigma`` (sensor_noise, m/s^2).
    """

    kind: FaultKind
    duration: float  # s; `inf` lasts to the end of the episode
    start: float = 0.0  # s
    start_window: tuple[float, ...] = ()  # (earliest, latest) s, overrides `start`
    target: str = "any"
    probability: float = 1.0
    decel: float = 7.5  # m/s^2
    speed_factor: float = 1.3
    multiplier: float = 2.0
    sigma: float = 0.01  # m/s^2


@dataclass(frozen=True)
class Detectors:
    """Fault detection thresholds (run every env step).

    slow_vehicle: a vehicle below ``slow_speed`` for ``slow_time`` s; one waiting at a red or yellow
    light counts only after ``red_wait_limit`` s (longer than any normal red). throughput_drop:
    outflow over the last ``throughput_window`` s below ``throughput_fraction`` of
    ``reference_outflow`` (veh/h, measured fault-free); checked only after ``throughput_after`` s
    and only when a reference is set.
    """

    crash: bool = True
    slow_speed: float = 0.5  # m/s
    slow_time: float = 10.0  # s
    red_wait_limit: float = 90.0  # s
    throughput_window: float = 60.0  # s
    throughput_fraction: float = 0.5
    reference_outflow: float = 0.0  # veh/h; 0 switches the throughput detector off
    throughput_after: float = 120.0  # s after the episode start


@dataclass(frozen=True)
class Recovery:
    """Recovery windows: open at the first detection; close once no detector has been active for
    ``hold_time`` s and the mean speed over the last ``speed_window`` s is at least
    ``speed_fraction`` of the mean speed over the ``pre_fault_window`` s before the window opened.
    """

    hold_time: float = 10.0  # s
    speed_fraction: float = 0.8
    speed_window: float = 10.0  # s
    pre_fault_window: float = 30.0  # s


@dataclass(frozen=True)
class SumoOptions:
    """Options passed to SUMO itself."""

    collision_action: Literal["remove", "teleport", "warn"] = "remove"
    collision_stoptime: float = 10.0  # s a crashed vehicle stands before `collision_action`
    time_to_teleport: float = -1.0  # s; -1 disables jam teleports (as in Flow)


@dataclass(frozen=True)
class ScenarioConfig:
    """One registered scenario: everything needed to build and run its episodes."""

    id: str
    family: Family
    description: str
    horizon: int  # env steps per episode (after warm-up)
    sim_step: float  # s, SUMO step length
    sims_per_step: int = 1  # SUMO steps per env step (an action is held for all of them)
    warmup_steps: int = 0  # env steps simulated inside reset() with no actions
    network: Network = field(default_factory=FigureEightNetwork)
    demand: Demand = field(default_factory=Demand)
    human: VehicleType = field(default_factory=VehicleType)
    cav: VehicleType = field(default_factory=VehicleType)
    control: Control = field(default_factory=Control)
    reward: Reward = field(default_factory=Reward)
    sumo: SumoOptions = field(default_factory=SumoOptions)
    faults: tuple[FaultSpec, ...] = ()  # the default fault schedule; [] switches injection off
    detectors: Detectors = field(default_factory=Detectors)
    recovery: Recovery = field(default_factory=Recovery)
    notes: str = ""  # where this scenario departs from the paper or Flow, and why

    @property
    def step_length(self) -> float:
        """Seconds of simulated time per env step."""
        return self.sim_step * self.sims_per_step


def merge_tables(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Recursively overlay ``override`` on ``base`` (tables merge, other values replace).

    Keys are not checked here; :func:`build_config` validates the result.
    """
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def expand_dotted(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Turn ``{"demand.inflow": 1}`` into ``{"demand": {"inflow": 1}}``; plain keys pass through."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        parts = key.split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key!r} conflicts with a non-table value for {part!r}")
        node[parts[-1]] = value
    return merge_tables({}, out)


def build_config(cls: type, data: Mapping[str, Any], path: str = "") -> Any:
    """Build dataclass ``cls`` from a mapping, checking every key and value type.

    Raises :class:`ConfigError` naming the dotted key for unknown keys, missing required keys
    and values of the wrong type.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'} must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in [{path}]" if path else ""
        raise ConfigError(
            f"unknown config key {_join(path, unknown[0])!r}{where}; known keys: {', '.join(fields)}"
        )
    family = data.get("family") if cls is ScenarioConfig else None
    kwargs = {}
    for name, f in fields.items():
        key = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"missing required config key {key!r}")
            if name == "network" and family in NETWORK_TYPES:
                kwargs[name] = NETWORK_TYPES[family]()
            continue
        hint = hints[name]
        if name == "network" and cls is ScenarioConfig:
            if family not in NETWORK_TYPES:
                raise ConfigError(f"unknown family {family!r}; known families: {', '.join(FAMILIES)}")
            hint = NETWORK_TYPES[family]
        kwargs[name] = _coerce(hint, data[name], key)
    return cls(**kwargs)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _coerce(hint: Any, value: Any, key: str) -> Any:
    """Check ``value`` against the type ``hint`` and convert TOML types (lists to tuples)."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return build_config(hint, value, key)
    if origin is Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{key} must be one of {list(allowed)}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (Union, types.UnionType):
        errors = []
        for option in typing.get_args(hint):
            try:
                return _coerce(option, value, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{key}: {value!r} matches none of the allowed types ({'; '.join(errors)})")
    if hint is type(None):
        if value is not None:
            raise ConfigError(f"{key} must be empty")
        return None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {type(value).__name__} {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {type(value).__name__} {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {type(value).__name__} {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {type(value).__name__} {value!r}")
        return value
    if hint is Any:
        return value
    raise TypeError(f"config field {key} has an unsupported type {hint!r}")


def validate_scenario(cfg: ScenarioConfig) -> ScenarioConfig:
    """Check value ranges that the types alone cannot express; return ``cfg`` unchanged."""
    checks = [
        (cfg.horizon > 0, "horizon must be > 0 env steps"),
        (cfg.sim_step > 0, "sim_step must be > 0 s"),
        (cfg.sims_per_step >= 1, "sims_per_step must be >= 1"),
        (cfg.warmup_steps >= 0, "warmup_steps must be >= 0"),
        (0.0 <= cfg.demand.cav_share <= 1.0, "demand.cav_share must be within [0, 1]"),
        (0.0 <= cfg.demand.human_lane_changers <= 1.0, "demand.human_lane_changers must be within [0, 1]"),
        (cfg.demand.humans >= 0 and cfg.demand.cavs >= 0, "demand.humans and demand.cavs must be >= 0"),
        (cfg.demand.inflow >= 0 and cfg.demand.ramp_inflow >= 0, "inflows must be >= 0 veh/h"),
        (cfg.control.cav_slots >= 0, "control.cav_slots must be >= 0"),
        (cfg.control.max_accel > 0 and cfg.control.max_decel > 0, "control.max_accel/max_decel must be > 0"),
        (cfg.control.yellow_time >= 0, "control.yellow_time must be >= 0 s"),
        (cfg.reward.outflow_window > 0, "reward.outflow_window must be > 0 s"),
    ]
    d, r = cfg.detectors, cfg.recovery
    checks += [
        (d.slow_speed >= 0 and d.slow_time > 0 and d.red_wait_limit > 0,
         "detectors.slow_speed must be >= 0 and slow_time, red_wait_limit > 0 s"),
        (d.throughput_window > 0 and 0 <= d.throughput_fraction <= 1, "detectors.throughput_window must be "
         "> 0 s and throughput_fraction within [0, 1]"),
        (d.reference_outflow >= 0, "detectors.reference_outflow must be >= 0 veh/h"),
        (r.hold_time >= 0 and r.speed_window > 0 and r.pre_fault_window > 0, "recovery times must be > 0 s"),
    ]
    lights = cfg.family == "grid"
    for i, f in enumerate(cfg.faults):
        where = f"faults[{i}] ({f.kind})"
        checks += [
            (f.duration > 0, f"{where}: duration must be > 0 s, got {f.duration}"),
            (f.start >= 0, f"{where}: start must be >= 0 s"),
            (len(f.start_window) in (0, 2) and (not f.start_window or 0 <= f.start_window[0] <= f.start_window[1]),
             f"{where}: start_window must be [earliest, latest] with 0 <= earliest <= latest"),
            (0 <= f.probability <= 1, f"{where}: probability must be within [0, 1]"),
            (f.kind != "signal_failure" or lights, f"{where}: this scenario has no traffic lights"),
            (f.kind != "demand_surge" or cfg.family != "figure_eight", f"{where}: a closed network has no inflow"),
            (f.decel > 0 and f.speed_factor > 0 and f.multiplier >= 0 and f.sigma >= 0,
             f"{where}: decel, speed_factor must be > 0 and multiplier, sigma >= 0"),
        ]
    if isinstance(cfg.network, GridNetwork):
        checks.append((cfg.network.rows >= 1 and cfg.network.cols >= 1, "network.rows/cols must be >= 1"))
    if isinstance(cfg.network, BottleneckNetwork):
        checks.append((all(n >= 1 for n in cfg.network.lanes), "network.lanes must all be >= 1"))
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"scenario {cfg.id!r}: {message}")
    return cfg


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, TOML/JSON-friendly dict of a config (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(dataclasses.asdict(cfg))
