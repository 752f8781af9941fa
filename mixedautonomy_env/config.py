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
import functools
import math
import os
import re
import types
import typing
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Union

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
class VehicleType:
    """One SUMO vehicle type (``vType``). Humans use SUMO's IDM with these parameters.

    Every value is the ``[human]`` / ``[cav]`` table's key of the same name; the families' TOMLs give
    their sources. ``action_step_length`` is SUMO's reaction time (``actionStepLength``: how often the
    driver decides, s; 0 = every simulation step). ``accel_noise`` is Flow's human acceleration noise
    (std in m/s^2, applied as ``sqrt(sim_step) * N(0, accel_noise)`` on each step's acceleration; 0 =
    none), drawn by the kernel (see :meth:`~mixedautonomy_env.kernel.Kernel.start`).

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
    sigma: float = 0.5  # SUMO's driver imperfection (its default; Flow's CoRL-era humans set 0.5)
    action_step_length: float = 0.0  # s, SUMO actionStepLength; 0 = the simulation step
    accel_noise: float = 0.0  # m/s^2, Flow's human acceleration noise (std); 0 = none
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

    has_lights = False  # traffic lights (light agents) in the network
    closed = True  # no inflow: the vehicles placed at reset drive for the whole episode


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

    has_lights = False
    closed = False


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
    # the lights' static programme (netconvert): yellow = Flow's switch_time (netconvert would derive
    # 7 s from the 35 m/s limit), greens fill the cycle: 2 x (42 s green + 3 s yellow) = 90 s
    tls_yellow: float = 3.0  # s
    tls_cycle: float = 90.0  # s

    has_lights = True
    closed = False


@dataclass(frozen=True)
class BottleneckNetwork:
    """Flow's Bay Bridge bottleneck: lanes narrow twice (4S -> 2S -> S in Flow).

    ``meter_gap`` > 0 adds a ramp meter: a traffic light across every lane of edge 3, that many m
    before the first lane drop (edge 3 ends there; a short edge ``3_meter`` runs on to the drop). Its
    programme is green for good, so with no agent acting it changes nothing; the light agent may
    close it (``families.bottleneck``). 0: no meter (Flow's benchmarks: ``disable_ramp_metering``).
    """

    lanes: tuple[int, int, int] = (4, 2, 1)  # lanes on edges 1-3, on edge 4, on edge 5
    lengths: tuple[float, float, float, float, float] = (100.0, 310.0, 140.0, 280.0, 155.0)  # m
    speed_limit: float = 23.0  # m/s
    meter_gap: float = 0.0  # m before the end of edge 3; 0 = no meter

    closed = False

    @property
    def has_lights(self) -> bool:
        return self.meter_gap > 0


@dataclass(frozen=True)
class SumoNetwork:
    """Your own SUMO network (``mixedautonomy_env.from_sumo``; ``families.sumo_files``): a ``.net.xml``
    and the route file (vehicles, trips, flows) that drives on it, as they are. Paths are absolute once
    the scenario is loaded (a scenario TOML may give them relative to its own folder)."""

    net_file: str = ""  # path of the .net.xml (netconvert / netgenerate / netedit output)
    route_file: str = ""  # path of the route file (.rou.xml: routes, vehicles, trips, flows)

    closed = False

    @property
    def has_lights(self) -> bool:
        """Whether the net file defines a traffic light (a ``<tlLogic``), read once per file version."""
        return _mentions(self.net_file, "<tlLogic")


def _mentions(path: str, text: str) -> bool:
    """Whether the file ``path`` contains ``text`` (False for a missing file), cached per file version."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return _mentions_cached(path, st.st_mtime_ns, st.st_size, text)


@functools.lru_cache(maxsize=64)
def _mentions_cached(path: str, mtime_ns: int, size: int, text: str) -> bool:
    needle = text.encode()
    with open(path, "rb") as f:
        tail = b""
        while chunk := f.read(1 << 20):
            if needle in tail + chunk:
                return True
            tail = chunk[-len(needle):]
    return False


Network = FigureEightNetwork | MergeNetwork | GridNetwork | BottleneckNetwork | SumoNetwork
NETWORK_TYPES: dict[str, type] = {
    "figure_eight": FigureEightNetwork,
    "merge": MergeNetwork,
    "grid": GridNetwork,
    "bottleneck": BottleneckNetwork,
    "sumo": SumoNetwork,
}


@dataclass(frozen=True)
class Demand:
    """Who drives. Closed networks place ``humans`` + ``cavs`` at reset; open ones insert by flows.

    ``inflow`` (veh/h) means: merge - the highway entry; bottleneck - the entry edge, all lanes
    together; grid - each entry edge. ``cav_share`` of it are CAVs, the rest humans. Inflows are finite
    and at most :data:`MAX_LANE_INFLOW` (3600 veh/h) per lane of the entry edge; a closed network
    (figure eight) has none, and ``ramp_inflow`` exists on the merge only.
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
    # what a CAV's action means: "residual" - an acceleration (m/s^2) added on top of its own IDM car
    # following, within a leader safety envelope (near junctions with foes SUMO's cap stays: there it
    # can only slow down); 0 = no command (SUMO drives it, exactly as with no agent); "absolute" - its
    # whole acceleration, capped at SUMO's IDM safe speed (Flow's experiments: it can brake but not
    # drive faster than IDM)
    cav_action: Literal["residual", "absolute"] = "residual"
    max_accel: float = 3.0  # m/s^2, upper action bound
    max_decel: float = 3.0  # m/s^2, lower action bound is -max_decel
    yellow_time: float = 3.0  # s, yellow of light_action "switch" (Flow's switch_time)
    # lights: "programme" - each light runs its own programme and an agent re-times it (0 follow,
    # 1 extend the green, 2 end it early; zero action = nominal); "switch" - Flow's grid: agents hold
    # the lights and give 0 keep / 1 switch through `yellow_time` of yellow
    light_action: Literal["programme", "switch"] = "programme"
    min_green: float = 8.0  # s a green shows before an agent may end it (light_action "programme")
    max_green: float = 60.0  # s an agent may extend a green to (light_action "programme")


@dataclass(frozen=True)
class Observation:
    """What the agents see: a registered observation function per agent kind
    (:func:`mixedautonomy_env.observations.register_observation`), checked when the scenario loads.
    "default" is the suite's layout (9 CAV features, 11 light features; ``observations.CAV_FEATURES``
    and ``LIGHT_FEATURES``), the one the shipped policies and the leaderboard expect."""

    cav: str = "default"
    light: str = "default"


@dataclass(frozen=True)
class Reward:
    """The shared team reward (paper eqs. 9-12).

    ``desired_velocity``: eqs. 11/12, Flow's desired_velocity with ``target_velocity``.
    ``merge``: eq. 10, desired_velocity minus ``headway_weight`` * sum over controlled CAVs of
    max(``headway_threshold`` - time headway, 0) (Flow: 0.1 and 1 s).
    ``outflow``: eq. 9, outflow over the last ``outflow_window`` s in veh/h divided by
    ``outflow_per_lane`` * entry lanes (Flow: 2000 * S = 500 * 4S).

    Two recovery terms are added to the family's terms (0 switches a term off and leaves the paper's
    reward exactly; the family TOMLs set both): ``crash_penalty`` = -``crash_weight`` x the crashes
    of the step (new colliding vehicle pairs, as the ``crashes`` metric counts them), and
    ``twin_gap`` = -``twin_gap_weight`` x max(v_twin - v, 0) / v_twin, the relative shortfall of the
    network mean speed v below that of the fault-free twin (see :class:`Recovery`) in the same step.
    """

    # the family's terms: a registered reward (mixedautonomy_env.rewards.register_reward): the
    # built-ins "desired_velocity", "merge" and "outflow", or your own, checked when the scenario loads
    kind: str = "desired_velocity"
    target_velocity: float = 20.0  # m/s
    headway_weight: float = 0.1
    headway_threshold: float = 1.0  # s, time headway
    outflow_window: float = 5.0  # s
    outflow_per_lane: float = 500.0  # veh/h per entry lane
    zero_on_crash: bool = True  # a step with a collision earns 0 (desired-velocity term)
    crash_weight: float = 0.0  # reward per crash (>= 0); the families: ~10 s of the full per-step reward
    twin_gap_weight: float = 0.0  # reward per step at a full relative speed gap to the twin (>= 0)


class FaultParams(dict):
    """A fault kind's own parameters (:attr:`FaultSpec.params`): a read-only, hashable dict of name ->
    value (str, int, float, bool, a tuple of them or a nested FaultParams), built from a TOML table
    (lists become tuples)."""

    __slots__ = ()

    def _read_only(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("a fault's params are read-only (build a new FaultSpec with dataclasses.replace)")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _read_only

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(tuple(sorted(self.items())))

    def __reduce__(self) -> tuple[Any, ...]:  # pickle and copy through the constructor
        return FaultParams, (dict(self),)


def _fault_params(value: Any) -> FaultParams | None:
    """``value`` (a table of name -> str/number/bool, lists and tables of them) frozen, else None."""

    def freeze(v: Any) -> Any:
        if isinstance(v, Mapping):
            if not all(isinstance(k, str) for k in v):
                raise TypeError("params names must be strings")
            return FaultParams({k: freeze(x) for k, x in v.items()})
        if isinstance(v, (list, tuple)):
            return tuple(freeze(x) for x in v)
        if isinstance(v, (str, int, float, bool)):
            return v
        raise TypeError(f"unsupported params value {v!r}")

    try:
        return freeze(value) if isinstance(value, Mapping) else None
    except TypeError:
        return None


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault of a scenario's schedule. Times are s after the episode starts (warm-up
    excluded); the start is ``start`` or, if ``start_window`` is given, drawn uniformly from it.

    ``target``: which vehicle or light - "any", "human", "cav", a vehicle id, "any_light" or
    "tl_<i>"; for demand_surge the entry ("all", "main", "ramp" or a grid entry route); for lane_block
    "any" (a random lane of a multi-lane edge, of ``edges`` when given) or a lane id ("4_0"). ``edges``
    (vehicle faults and lane_block): strike only vehicles or lanes on these edges of the network -
    where the fault is counterable, e.g. the bottleneck's two-lane edge "4" before its last merge;
    empty = any edge.
    ``probability``: chance that the fault happens in an episode (drawn from the episode seed).
    Kind parameters: ``decel`` (hard_brake and stall: the braking to a standstill, m/s^2),
    ``speed_factor`` (aggressive_driver: commanded speed / lane limit), ``multiplier`` (demand_surge,
    at most :data:`MAX_SURGE_MULTIPLIER`),
    ``sigma`` (sensor_noise, m/s^2, at most :data:`MAX_NOISE_SIGMA`). ``params``: a table of the
    kind's own parameters (for kinds you register; read-only, hashable: :class:`FaultParams`).
    ``kind`` must be a registered fault kind (:func:`mixedautonomy_env.faults.fault_kinds`; add one with
    :func:`mixedautonomy_env.faults.register_fault`, see docs/faults.md), checked when the scenario loads
    with the kind's own checks: a target that can match nothing in the scenario is a ConfigError (the
    legitimate targets per kind are listed in :func:`mixedautonomy_env.faults.target_problem`); a fault
    whose earliest start is after the episode's last step never happens and gets a :class:`ConfigWarning`.
    """

    kind: str  # a registered fault kind: "stall", "hard_brake", ... (checked by scenarios.checked_scenario)
    duration: float  # s; `inf` lasts to the end of the episode
    start: float = 0.0  # s
    start_window: tuple[float, ...] = ()  # (earliest, latest) s, overrides `start`
    target: str = "any"
    edges: tuple[str, ...] = ()  # vehicle faults, lane_block: strike only on these edges (network edge ids); () = any
    probability: float = 1.0
    decel: float = 7.5  # m/s^2
    speed_factor: float = 1.3
    multiplier: float = 2.0
    sigma: float = 0.01  # m/s^2
    params: Any = field(default_factory=FaultParams)  # the kind's own parameters: a table, frozen to FaultParams

    def __post_init__(self) -> None:
        frozen = _fault_params(self.params)  # a table (TOML, dict) frozen; anything else validate_scenario names
        if frozen is not None:
            object.__setattr__(self, "params", frozen)


@dataclass(frozen=True)
class Detectors:
    """Fault detection thresholds (run every env step).

    slow_vehicle: a vehicle below ``slow_speed`` for ``slow_time`` s; one waiting at a red or yellow
    light counts only after ``red_wait_limit`` s (longer than any normal red). Waiting at a light
    (``light_wait``): "lane" - every signal of the vehicle's lane is red or yellow (the families of
    the paper: one movement per lane); "queue" - its own next signal, on its lane, is red or yellow,
    or it queues behind such a vehicle (lanes that serve several movements: user networks). throughput_drop:
    outflow over the last ``throughput_window`` s below ``throughput_fraction`` of
    ``reference_outflow`` (veh/h, measured fault-free); checked only after ``throughput_after`` s
    and only when a reference is set. stuck_light: a traffic light that runs its programme (not held
    by agents under ``control.light_action = "switch"``) and shows the same signal string for more
    than ``light_stuck_time`` s - longer than its longest phase can last, agents' extensions
    included (with ``light_action = "programme"``: ``control.max_green`` + the programme's yellow
    and a margin); ``inf`` switches it off.
    """

    crash: bool = True
    slow_speed: float = 0.5  # m/s
    slow_time: float = 10.0  # s
    red_wait_limit: float = 90.0  # s
    light_wait: Literal["lane", "queue"] = "lane"  # what waiting at a light means (see above)
    throughput_window: float = 60.0  # s
    throughput_fraction: float = 0.5
    reference_outflow: float = 0.0  # veh/h; 0 switches the throughput detector off
    throughput_after: float = 120.0  # s after the episode start
    light_stuck_time: float = 70.0  # s; > control.max_green (60) + yellow (7 on the grid)


@dataclass(frozen=True)
class Recovery:
    """Recovery windows: open at the first detection; close once no detector has been active for
    ``hold_time`` s and the run is back to its reference over the last ``speed_window`` s.

    ``reference = "twin"``: the reference is the fault-free twin - the same seed run in reset with no
    faults, no sensor noise and nominal control on the same SUMO seed. The window closes once the
    mean network speed over the last ``speed_window`` s is at least (1 - ``tolerance``) x the twin's
    over the same seconds (speed only: see :mod:`mixedautonomy_env.recovery` for why not outflow).
    ``reference = "pre_fault"``: the window closes once that mean speed is at least
    ``speed_fraction`` x the mean speed over the ``pre_fault_window`` s before the window opened.
    """

    hold_time: float = 10.0  # s
    speed_fraction: float = 0.8  # reference "pre_fault"
    speed_window: float = 10.0  # s
    pre_fault_window: float = 30.0  # s
    reference: Literal["twin", "pre_fault"] = "twin"
    tolerance: float = 0.1  # reference "twin": back within 10% of the twin's mean speed


@dataclass(frozen=True)
class SumoOptions:
    """Options passed to SUMO itself."""

    collision_action: Literal["remove", "teleport", "warn"] = "remove"
    collision_stoptime: float = 10.0  # s a crashed vehicle stands before `collision_action`
    time_to_teleport: float = -1.0  # s; -1 disables jam teleports (as in Flow)
    # SUMO's emission totals (CO2, fuel: the co2_g_per_km and fuel_ml_per_km metrics) cost about a third
    # of SUMO's step on the grid; training switches them off (the metrics are then None)
    emissions: bool = True


@dataclass(frozen=True)
class Episode:
    """Where an episode starts and ends - for training: evaluation keeps the defaults (full episodes).

    ``start = "before_fault"``: ``reset()`` runs the nominal part of the episode itself (no actions
    apply before a window opens under the gate anyway) and hands over ``lead_time`` s before the first
    scheduled fault, or when a window opens if that is earlier; ``"at_window"``: when the first window
    opens. With nothing scheduled or detected it hands over at the last step. ``end = "after_recovery"``:
    the episode truncates ``margin`` s after a recovery window closes (or at the horizon). Together
    they make most collected steps recovery steps.
    """

    start: Literal["reset", "before_fault", "at_window"] = "reset"
    lead_time: float = 10.0  # s before the first scheduled fault
    end: Literal["horizon", "after_recovery"] = "horizon"
    margin: float = 20.0  # s after a window closes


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
