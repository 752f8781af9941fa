"""Scenario configuration: small frozen dataclasses, loaded from TOML and validated.

A scenario is one :class:`ScenarioConfig`. Its TOML file (``configs/scenarios/<id>.toml``) names a
``family``; the family's shared values live in ``configs/families/<family>.toml`` and the variant file
sets only what differs. Both files, and every user override, go through :func:`build_config`, which
rejects unknown keys and ill-typed values with an error naming the dotted key, so a typo never passes
silently.

Units everywhere: metres (m), seconds (s), metres per second (m/s), m/s^2, vehicles per hour (veh/h).

This module holds :class:`ScenarioConfig`, its loading (:func:`merge_tables`, :func:`expand_dotted`,
:func:`build_config`, :func:`config_to_dict`) and its validation (:func:`validate_scenario`); the
tables it gathers live in :mod:`mixedautonomy_env.config_networks` (the networks' geometry) and
:mod:`mixedautonomy_env.config_tables` (the rest), and every name of theirs is importable from here.
Together they are the package's bottom layer: they import nothing else of it.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Union

from mixedautonomy_env.config_networks import (
    NETWORK_TYPES,
    BottleneckNetwork,
    FigureEightNetwork,
    GridNetwork,
    MergeNetwork,
    Network,
    SumoNetwork,
)
from mixedautonomy_env.config_networks import _mentions as _mentions  # private, still importable here
from mixedautonomy_env.config_networks import _mentions_cached as _mentions_cached  # private, still importable here
from mixedautonomy_env.config_tables import (
    Control,
    Demand,
    Detectors,
    Episode,
    FaultParams,
    FaultSpec,
    Observation,
    Recovery,
    Reward,
    SumoOptions,
    VehicleType,
)
from mixedautonomy_env.config_tables import _fault_params as _fault_params  # private, still importable here

__all__ = [
    "FAMILIES", "MAX_LANE_INFLOW", "MAX_NOISE_SIGMA", "MAX_SURGE_MULTIPLIER", "MIN_SIM_STEP", "NETWORK_TYPES",
    "BottleneckNetwork", "ConfigError", "ConfigWarning", "Control", "Demand", "Detectors", "Episode", "Family",
    "FaultParams", "FaultSpec", "FigureEightNetwork", "GridNetwork", "MergeNetwork", "Network", "Observation",
    "Recovery", "Reward", "ScenarioConfig", "SumoNetwork", "SumoOptions", "VehicleType", "build_config",
    "config_to_dict", "expand_dotted", "merge_tables", "validate_scenario",
]

Family = Literal["bottleneck", "figure_eight", "grid", "merge", "sumo"]
FAMILIES: tuple[str, ...] = typing.get_args(Family)


class ConfigError(ValueError):
    """A scenario config or override is malformed; the message names the key and the fix."""


class ConfigWarning(UserWarning):
    """A scenario config is valid but part of it has no effect (e.g. a fault that starts after the horizon)."""


# Limits that :func:`validate_scenario` checks beyond the types (why each one, in its comment).
MIN_SIM_STEP = 0.001  # s: SUMO's time resolution is 1 ms; shorter steps make SUMO fail ("Process Error")
MAX_LANE_INFLOW = 3600.0  # veh/h per entry lane: one vehicle per second per lane, far above a lane's
# capacity (about 2000-2400 veh/h); more only grows the insertion backlog (and SUMO rejects absurd rates)
MAX_NOISE_SIGMA = 5.0  # m/s^2: sensor noise beyond comfortable braking (4.5 m/s^2) swamps any controller
MAX_SURGE_MULTIPLIER = 100.0  # demand_surge: beyond this a surge adds thousands of vehicles per step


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
    observation: Observation = field(default_factory=Observation)
    reward: Reward = field(default_factory=Reward)
    sumo: SumoOptions = field(default_factory=SumoOptions)
    faults: tuple[FaultSpec, ...] = ()  # the default fault schedule; [] switches injection off
    detectors: Detectors = field(default_factory=Detectors)
    recovery: Recovery = field(default_factory=Recovery)
    episode: Episode = field(default_factory=Episode)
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
    """Check value ranges that the types alone cannot express; return ``cfg`` unchanged.

    Every number must be finite (``inf`` only where it means "forever": fault durations, detector and
    recovery times, SUMO options; NaN nowhere). The limits: ``sim_step`` >= :data:`MIN_SIM_STEP`,
    inflows <= :data:`MAX_LANE_INFLOW` per entry lane, geometry lengths and speed limits > 0, fault
    ``sigma`` <= :data:`MAX_NOISE_SIGMA` and ``multiplier`` <= :data:`MAX_SURGE_MULTIPLIER`, fault
    targets that exist in the scenario. Raises :class:`ConfigError` naming the key; warns with a
    :class:`ConfigWarning` about a fault that cannot start before the horizon ends.
    """
    for key, value in _non_finite(cfg):
        if math.isnan(value) or not _INF_ALLOWED.match(key):
            raise ConfigError(f"scenario {cfg.id!r}: {key} must be a finite number, got {value}")
    dem = cfg.demand
    main_lanes, ramp_lanes = _entry_lanes(cfg.network)
    checks = [
        (cfg.horizon > 0, "horizon must be > 0 env steps"),
        (cfg.sim_step >= MIN_SIM_STEP, f"sim_step must be >= {MIN_SIM_STEP:g} s (SUMO's time resolution is "
         f"1 ms), got {cfg.sim_step:g}"),
        (cfg.sims_per_step >= 1, "sims_per_step must be >= 1"),
        (cfg.warmup_steps >= 0, "warmup_steps must be >= 0"),
        (0.0 <= cfg.demand.cav_share <= 1.0, "demand.cav_share must be within [0, 1]"),
        (0.0 <= cfg.demand.human_lane_changers <= 1.0, "demand.human_lane_changers must be within [0, 1]"),
        (cfg.demand.humans >= 0 and cfg.demand.cavs >= 0, "demand.humans and demand.cavs must be >= 0"),
        (dem.inflow >= 0, f"demand.inflow must be >= 0 veh/h, got {dem.inflow:g}"),
        (dem.ramp_inflow >= 0, f"demand.ramp_inflow must be >= 0 veh/h, got {dem.ramp_inflow:g}"),
        (main_lanes > 0 or dem.inflow == 0, f"demand.inflow must be 0 on a closed network ({cfg.family} has no "
         f"entry; place vehicles with demand.humans and demand.cavs), got {dem.inflow:g}"),
        (main_lanes <= 0 or dem.inflow <= MAX_LANE_INFLOW * main_lanes,
         f"demand.inflow must be <= {MAX_LANE_INFLOW:g} veh/h per entry lane ({MAX_LANE_INFLOW * main_lanes:g} "
         f"veh/h for {main_lanes} lane(s)), got {dem.inflow:g}"),
        (ramp_lanes > 0 or dem.ramp_inflow == 0, f"demand.ramp_inflow must be 0: only the merge has an on-ramp, "
         f"got {dem.ramp_inflow:g}"),
        (ramp_lanes <= 0 or dem.ramp_inflow <= MAX_LANE_INFLOW * ramp_lanes,
         f"demand.ramp_inflow must be <= {MAX_LANE_INFLOW:g} veh/h per ramp lane "
         f"({MAX_LANE_INFLOW * ramp_lanes:g} veh/h for {ramp_lanes} lane(s)), got {dem.ramp_inflow:g}"),
        (cfg.control.cav_slots >= 0, "control.cav_slots must be >= 0"),
        (cfg.control.max_accel > 0 and cfg.control.max_decel > 0, "control.max_accel/max_decel must be > 0"),
        (cfg.control.yellow_time >= 0, "control.yellow_time must be >= 0 s"),
        (0 < cfg.control.min_green <= cfg.control.max_green,
         f"control.min_green must be > 0 s and <= control.max_green, got {cfg.control.min_green:g} and "
         f"{cfg.control.max_green:g}"),
        (cfg.reward.outflow_window > 0, "reward.outflow_window must be > 0 s"),
    ]
    checks += _geometry_checks(cfg.network)
    for name, vt in (("human", cfg.human), ("cav", cfg.cav)):
        checks += [
            (vt.accel > 0 and vt.decel > 0 and vt.tau > 0 and vt.min_gap >= 0,
             f"{name}.accel, {name}.decel and {name}.tau must be > 0 and {name}.min_gap >= 0"),
            (0 <= vt.sigma <= 1, f"{name}.sigma must be within [0, 1] (SUMO's driver imperfection), got {vt.sigma:g}"),
            (vt.action_step_length >= 0, f"{name}.action_step_length must be >= 0 s (0: every simulation step), "
             f"got {vt.action_step_length:g}"),
            (0 <= vt.accel_noise <= MAX_NOISE_SIGMA, f"{name}.accel_noise must be within [0, {MAX_NOISE_SIGMA:g}] "
             f"m/s^2, got {vt.accel_noise:g}"),
        ]
    d, r = cfg.detectors, cfg.recovery
    checks += [
        (d.slow_speed >= 0 and d.slow_time > 0 and d.red_wait_limit > 0,
         "detectors.slow_speed must be >= 0 and slow_time, red_wait_limit > 0 s"),
        (d.throughput_window > 0 and 0 <= d.throughput_fraction <= 1, "detectors.throughput_window must be "
         "> 0 s and throughput_fraction within [0, 1]"),
        (d.reference_outflow >= 0, "detectors.reference_outflow must be >= 0 veh/h"),
        (r.hold_time >= 0 and r.speed_window > 0 and r.pre_fault_window > 0, "recovery times must be > 0 s"),
        (d.light_stuck_time > 0, f"detectors.light_stuck_time must be > 0 s, got {d.light_stuck_time:g}"),
        (not cfg.network.has_lights or cfg.control.light_action != "programme"
         or d.light_stuck_time > cfg.control.max_green,
         f"detectors.light_stuck_time ({d.light_stuck_time:g} s) must exceed control.max_green "
         f"({cfg.control.max_green:g} s): agents may hold a green that long (use max_green + yellow + a margin)"),
        (0 <= r.tolerance < 1, f"recovery.tolerance must be within [0, 1), got {r.tolerance:g}"),
        (cfg.episode.lead_time >= 0 and cfg.episode.margin >= 0,
         f"episode.lead_time and episode.margin must be >= 0 s, got {cfg.episode.lead_time:g} and "
         f"{cfg.episode.margin:g}"),
        (cfg.reward.crash_weight >= 0 and cfg.reward.twin_gap_weight >= 0,
         "reward.crash_weight and reward.twin_gap_weight must be >= 0 (they are costs)"),
    ]
    for i, f in enumerate(cfg.faults):
        where = f"faults[{i}] ({f.kind})"
        checks += [
            (f.duration > 0, f"{where}: duration must be > 0 s, got {f.duration}"),
            (f.start >= 0, f"{where}: start must be >= 0 s"),
            (len(f.start_window) in (0, 2) and (not f.start_window or 0 <= f.start_window[0] <= f.start_window[1]),
             f"{where}: start_window must be [earliest, latest] with 0 <= earliest <= latest"),
            (0 <= f.probability <= 1, f"{where}: probability must be within [0, 1]"),
            (isinstance(f.params, FaultParams), f"{where}: params must be a table of name = value (strings, "
             f"numbers, booleans, lists or tables of them), got {f.params!r}"),
            (f.decel > 0 and f.speed_factor > 0 and f.multiplier >= 0 and f.sigma >= 0,
             f"{where}: decel, speed_factor must be > 0 and multiplier, sigma >= 0"),
            (f.sigma <= MAX_NOISE_SIGMA, f"{where}: sigma must be <= {MAX_NOISE_SIGMA:g} m/s^2 (the std of the "
             f"noise on applied accelerations), got {f.sigma:g}"),
            (f.multiplier <= MAX_SURGE_MULTIPLIER, f"{where}: multiplier must be <= {MAX_SURGE_MULTIPLIER:g} "
             f"(x the inflow), got {f.multiplier:g}"),
        ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"scenario {cfg.id!r}: {message}")
    _warn_late_faults(cfg)
    return cfg


# Keys whose value may be infinite ("forever"); everything else must be a finite number.
_INF_ALLOWED = re.compile(r"^(faults\[\d+\]\.duration|detectors\..*|recovery\..*|sumo\..*)$")


def _non_finite(obj: Any, path: str = "") -> typing.Iterator[tuple[str, float]]:
    """(dotted key, value) of every float field of a config that is NaN or infinite."""
    for f in dataclasses.fields(obj):
        key, value = _join(path, f.name), getattr(obj, f.name)
        items = [(f"{key}[{i}]", v) for i, v in enumerate(value)] if isinstance(value, tuple) else [(key, value)]
        for k, v in items:
            if dataclasses.is_dataclass(v):
                yield from _non_finite(v, k)
            elif isinstance(v, float) and not math.isfinite(v):
                yield k, v


def _entry_lanes(net: Network) -> tuple[int, int]:
    """Lanes of the entry edge that ``demand.inflow`` uses and of the merge on-ramp (0: none)."""
    if isinstance(net, MergeNetwork):
        return net.highway_lanes, net.merge_lanes
    if isinstance(net, GridNetwork):
        return net.lanes, 0
    if isinstance(net, BottleneckNetwork):
        return net.lanes[0], 0
    return 0, 0  # the figure eight is closed


def _geometry_checks(net: Network) -> list[tuple[bool, str]]:
    """Lengths and speed limits > 0, lane and light counts >= 1 (each message names its key)."""
    if isinstance(net, SumoNetwork):  # its files are checked when the scenario is composed (families.sumo_files)
        return [(bool(net.net_file), "network.net_file must name your .net.xml"),
                (bool(net.route_file), "network.route_file must name your route file (.rou.xml)")]
    lengths = {
        FigureEightNetwork: ("radius",),
        MergeNetwork: ("inflow_edge_length", "pre_merge_length", "post_merge_length", "merge_length"),
        GridNetwork: ("inner_length", "entry_length", "exit_length"),
        BottleneckNetwork: (),
    }[type(net)]
    counts = {
        FigureEightNetwork: ("lanes",),
        MergeNetwork: ("highway_lanes", "merge_lanes"),
        GridNetwork: ("rows", "cols", "lanes"),
        BottleneckNetwork: (),
    }[type(net)]
    out = [(getattr(net, name) > 0, f"network.{name} must be > 0 m, got {getattr(net, name):g}") for name in lengths]
    out += [(getattr(net, name) >= 1, f"network.{name} must be >= 1, got {getattr(net, name)}") for name in counts]
    out.append((net.speed_limit > 0, f"network.speed_limit must be > 0 m/s, got {net.speed_limit:g}"))
    if isinstance(net, BottleneckNetwork):
        out += [(n >= 1, f"network.lanes[{i}] must be >= 1, got {n}") for i, n in enumerate(net.lanes)]
        out += [(x > 0, f"network.lengths[{i}] must be > 0 m, got {x:g}") for i, x in enumerate(net.lengths)]
        out.append((0 <= net.meter_gap <= net.lengths[2] - 10, f"network.meter_gap must be 0 (no meter) or up to "
                    f"network.lengths[2] - 10 = {net.lengths[2] - 10:g} m, got {net.meter_gap:g}"))
    if isinstance(net, GridNetwork):
        out.append((net.tls_yellow >= 1 and net.tls_cycle >= 4 * net.tls_yellow, "network.tls_yellow must be "
                    ">= 1 s and network.tls_cycle >= 4 x tls_yellow (two greens, two yellows)"))
    if isinstance(net, FigureEightNetwork):
        out.append((net.resolution >= 2, f"network.resolution must be >= 2 shape points, got {net.resolution}"))
    if isinstance(net, MergeNetwork):
        out.append((0 < net.merge_angle < 180, f"network.merge_angle must be within (0, 180) degrees, "
                    f"got {net.merge_angle:g}"))
    return out


def _warn_late_faults(cfg: ScenarioConfig) -> None:
    """Warn about faults whose earliest start is after the episode's last step: they never happen."""
    last = (cfg.horizon - 1) * cfg.step_length  # s after the episode start, of the last env step
    for i, f in enumerate(cfg.faults):
        earliest = f.start_window[0] if f.start_window else f.start
        if f.probability > 0 and earliest > last + 1e-9:
            key = f"faults[{i}].start_window" if f.start_window else f"faults[{i}].start"
            warnings.warn(
                f"scenario {cfg.id!r}: faults[{i}] ({f.kind}) never happens: {key} begins at {earliest:g} s, after "
                f"the episode's last step at {last:g} s (horizon {cfg.horizon} x {cfg.step_length:g} s)",
                ConfigWarning, stacklevel=3)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, TOML/JSON-friendly dict of a config (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(dataclasses.asdict(cfg))
