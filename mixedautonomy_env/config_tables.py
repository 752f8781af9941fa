"""Scenario configuration, the other tables of a scenario: vehicle types, demand, control,
observation, reward, faults, detectors, recovery, SUMO options and episode bounds, one small frozen
dataclass each (the network's are in :mod:`mixedautonomy_env.config_networks`).

Part of the configuration's bottom layer (re-exported by :mod:`mixedautonomy_env.config`, where
:class:`~mixedautonomy_env.config.ScenarioConfig` gathers them): imports nothing of the package.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal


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
class Demand:
    """Who drives. Closed networks place ``humans`` + ``cavs`` at reset; open ones insert by flows.

    ``inflow`` (veh/h) means: merge - the highway entry; bottleneck - the entry edge, all lanes
    together; grid - each entry edge. ``cav_share`` of it are CAVs, the rest humans. Inflows are finite
    and at most :data:`~mixedautonomy_env.config.MAX_LANE_INFLOW` (3600 veh/h) per lane of the entry
    edge; a closed network (figure eight) has none, and ``ramp_inflow`` exists on the merge only.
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
    at most :data:`~mixedautonomy_env.config.MAX_SURGE_MULTIPLIER`),
    ``sigma`` (sensor_noise, m/s^2, at most :data:`~mixedautonomy_env.config.MAX_NOISE_SIGMA`).
    ``params``: a table of the kind's own parameters (for kinds you register; read-only, hashable:
    :class:`FaultParams`).
    ``kind`` must be a registered fault kind (:func:`mixedautonomy_env.faults.fault_kinds`; add one with
    :func:`mixedautonomy_env.faults.register_fault`, see docs/faults.md), checked when the scenario loads
    with the kind's own checks: a target that can match nothing in the scenario is a ConfigError (the
    legitimate targets per kind are listed in :func:`mixedautonomy_env.faults.target_problem`); a fault
    whose earliest start is after the episode's last step never happens and gets a
    :class:`~mixedautonomy_env.config.ConfigWarning`.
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
    light_stuck_time: float = 70.0  # s; > control.max_green (60) + yellow (3 on the grid)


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
