"""The libsumo kernel: the one module that calls SUMO.

:class:`Kernel` drives one SUMO simulation through libsumo: start/load, stepping, the typed
:data:`Command` s that faults send, the residual and absolute CAV commands, light timing, collisions,
emissions and the per-step :class:`Snapshot` of numpy arrays that everything else (observations,
rewards, faults, metrics) is computed from. Where it runs (this process or a worker) is
:mod:`mixedautonomy_env.simulation`'s business.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from itertools import compress
from typing import Any, NamedTuple
from xml.etree import ElementTree

import numpy as np

logger = logging.getLogger(__name__)

LOOKAHEAD = 200.0  # m, how far ahead/behind leaders and followers are searched
QUEUE_GAP = 15.0  # m between the fronts of two slow vehicles of one queue (a car, its gap and slack)


@dataclass(frozen=True)
class LaneInfo:
    """Static data of one lane (internal junction lanes included)."""

    edge: str
    index: int
    length: float  # m
    max_speed: float  # m/s
    edge_lanes: int
    links: tuple[tuple[str, str], ...]  # (next lane, internal lane leading there or "")


@dataclass(frozen=True)
class NetworkInfo:
    """Static data read from the loaded network once per simulation start."""

    lanes: dict[str, LaneInfo]
    edges: tuple[str, ...]  # non-internal edges in SUMO's order
    lights: tuple[str, ...]
    light_links: dict[str, tuple[tuple[str, str], ...]]  # light -> (incoming lane, outgoing lane) per link
    light_states: dict[str, str]  # light -> its programme's current state at load


@dataclass(frozen=True)
class Collision:
    """One collision reported by SUMO (junction collisions included)."""

    time: float  # s
    collider: str
    victim: str
    kind: str  # SUMO's collision type: "collision", "frontal", "junction", ...
    lane: str
    pos: float  # m along the lane


class CarFollowing(NamedTuple):
    """One vehicle type's IDM parameters (SUMO's vType attribute in brackets), for residual commands."""

    accel: float  # m/s^2, maximum acceleration [accel]
    decel: float  # m/s^2, comfortable deceleration [decel]
    emergency_decel: float  # m/s^2 [emergencyDecel]
    tau: float  # s, desired time headway [tau]
    min_gap: float  # m, standstill gap [minGap]
    delta: float = 4.0  # acceleration exponent [delta]


ENVELOPE_MARGIN = 0.5  # m, kept beyond minGap by the residual safety envelope (SUMO counts a gap below
# minGap as a collision)
IDM_STEPPING = 0.25  # s, SUMO's default idmStepping: its IDM integrates one step in round(dt / 0.25) parts
_EPS = 1e-3  # SUMO's NUMERICAL_EPS


def idm_speed(cf: CarFollowing, v: float, v0: float, dt: float, gap: float = math.inf,
              v_lead: float = 0.0) -> float:
    """SUMO's IDM speed after one step of ``dt`` s (MSCFModel_IDM::_v and finalizeSpeed), in m/s.

    ``v`` own speed, ``v0`` desired speed (the lane's allowed speed for the vehicle), ``gap`` the
    bumper-to-bumper gap to the leader (m) and ``v_lead`` its speed; ``gap`` = inf is the free road.
    a = accel * (1 - (v/v0)^delta - (s*/s)^2), s* = minGap + max(0, v*tau + v*(v - v_lead) /
    (2*sqrt(accel*decel))), integrated in round(dt / IDM_STEPPING) Euler parts (at least 1) as SUMO
    does, the gap shrinking by the closing distance of each part; braking is bounded by
    ``emergency_decel`` as in SUMO. Junctions, lights and lane ends, which SUMO's own IDM also sees,
    are not modelled.
    """
    if gap == math.inf:  # SUMO's freeSpeed: 1e6 m to a "leader" at the desired speed, no minGap
        gap, v_lead, s0 = 1e6, v0, 0.0
    else:
        s0 = cf.min_gap
    steps = max(1, int(dt / IDM_STEPPING + 0.5))
    h, two_sqrt_ab, v0 = dt / steps, 2.0 * math.sqrt(cf.accel * cf.decel), max(_EPS, v0)
    speed = v
    for _ in range(steps):
        s = max(0.0, speed * cf.tau + speed * (speed - v_lead) / two_sqrt_ab) + s0
        gap = max(_EPS, gap)
        speed = max(0.0, speed + cf.accel * (1.0 - (speed / v0) ** cf.delta - (s * s) / (gap * gap)) * h)
        gap -= max(0.0, (speed - v_lead) * h)
    return max(speed, v - cf.emergency_decel * dt, 0.0)


def safe_speed(gap: float, v_lead: float, decel: float, lead_decel: float, dt: float,
               margin: float = ENVELOPE_MARGIN) -> float:
    """The residual safety envelope: the largest next speed (m/s) from which a vehicle can still stop
    behind its leader if the leader brakes at ``lead_decel`` from now on (a Gipps/Krauss safe speed).

    ``gap`` (m) is the gap beyond the follower's minGap (what ``vehicle.getLeader`` gives), ``v_lead``
    the leader's speed (m/s), ``decel`` the follower's braking (m/s^2), ``dt`` the step (s). The
    follower drives one step at the returned speed v (reaction), then brakes at ``decel``: it covers at
    most v*dt + v^2 / (2*decel); the leader, braking in Euler steps, covers at least
    max(v_lead - lead_decel*dt, 0)^2 / (2*lead_decel). Requiring both to leave ``margin`` m:

        v = -decel*dt + sqrt((decel*dt)^2 + 2*decel*(gap - margin + max(v_lead - lead_decel*dt, 0)^2
            / (2*lead_decel)))

    and 0 where the bracket is negative. With ``lead_decel`` >= ``decel`` the gap only shrinks until
    the follower stops, so the end positions bound it all the way.
    """
    room = gap - margin + max(v_lead - lead_decel * dt, 0.0) ** 2 / (2.0 * lead_decel)
    if room <= 0.0:
        return 0.0
    bt = decel * dt
    return -bt + math.sqrt(bt * bt + 2.0 * decel * room)


@dataclass(frozen=True)
class SetSpeed:
    """Hold a vehicle at ``speed`` m/s (SUMO's setSpeed); a negative speed hands it back to its
    car-following model."""

    vehicle: str
    speed: float


@dataclass(frozen=True)
class BrakeTo:
    """Brake a vehicle linearly to ``speed`` m/s over ``duration`` s (SUMO's slowDown)."""

    vehicle: str
    speed: float
    duration: float


@dataclass(frozen=True)
class SetSpeedMode:
    """Set a vehicle's SUMO speed mode (bit field: safe speed 1, max accel 2, max decel 4, ...)."""

    vehicle: str
    mode: int


@dataclass(frozen=True)
class HoldSignal:
    """Show ``state`` on a light until its programme is set again (SUMO's setRedYellowGreenState)."""

    light: str
    state: str


@dataclass(frozen=True)
class AddVehicle:
    """Insert a vehicle now on ``route`` (SUMO's vehicle.add with departLane ``lane``, speed m/s)."""

    vehicle: str
    route: str
    vtype: str
    lane: str
    speed: float


@dataclass(frozen=True)
class StopVehicle:
    """Stop a vehicle as SUMO models a breakdown: a stop on its lane, ``distance`` m ahead (where it
    comes to rest braking at the fault's deceleration; see :meth:`Kernel.stop_distance`), lasting at
    most ``duration`` s once reached. A stopped vehicle is an obstacle SUMO's lane changers avoid, and it
    is never teleported."""

    vehicle: str
    distance: float
    duration: float


@dataclass(frozen=True)
class ResumeVehicle:
    """End a :class:`StopVehicle`: resume the vehicle if it stands at the stop, else drop the stop."""

    vehicle: str


@dataclass(frozen=True)
class CloseLane:
    """Close a lane to traffic (SUMO lane permissions: no passenger vehicles, the class of every
    vehicle here): lane changers leave it, no vehicle enters it, a vehicle on it at its end waits."""

    lane: str


@dataclass(frozen=True)
class OpenLane:
    """Open a lane closed by :class:`CloseLane` again (every vehicle class allowed, the networks' own
    permissions)."""

    lane: str


Command = (SetSpeed | BrakeTo | SetSpeedMode | HoldSignal | AddVehicle | StopVehicle | ResumeVehicle | CloseLane
           | OpenLane)


@dataclass
class StepRequest:
    """What to do in one env step: commands first, then ``substeps`` SUMO steps.

    ``accel`` (m/s^2) is applied at every substep to each named vehicle as Flow does:
    v_next = max(v + a*dt, 0) through ``slowDown`` for one step. ``light_states`` are set once at
    the start; ``light_programs`` hand a light back to its own programme; ``light_extend`` makes the
    current phase of a light last at least that many s more, ``light_end`` ends it now (SUMO's
    ``setPhaseDuration``: the programme's next phase follows). ``commands`` are the fault injectors'
    :data:`Command` s, applied once before the substeps, e.g. ``SetSpeed("human_main.3", 0.0)``. With
    ``noise_sigma`` > 0 every vehicle's speed after each substep moves by N(0, sigma) * dt, i.e. its
    applied acceleration gets Gaussian noise (from the kernel's generator, seeded at start).

    ``residual`` (m/s^2) is added at every substep on top of the vehicle's own IDM car following,
    within a safety envelope behind its leader (see :func:`idm_speed`, :func:`safe_speed` and
    ``Kernel._residual_speed``); a vehicle left out gets no command and SUMO drives it. While a vehicle
    has a residual its speed mode has the safe-speed bit cleared (except near junctions with foes and
    where SUMO's own speed is lower), and it gets its configured mode back at the first step without
    one. Name a vehicle in ``accel`` or ``residual``, not both.
    """

    accel: dict[str, float] = field(default_factory=dict)
    residual: dict[str, float] = field(default_factory=dict)
    light_states: dict[str, str] = field(default_factory=dict)
    light_programs: dict[str, str] = field(default_factory=dict)
    light_extend: dict[str, float] = field(default_factory=dict)
    light_end: tuple[str, ...] = ()
    commands: list[Command] = field(default_factory=list)
    noise_sigma: float = 0.0  # m/s^2, Gaussian noise on every vehicle's applied acceleration
    substeps: int = 1
    lean: bool = False  # return a snapshot with only time, vehicle ids/speeds and the event lists


@dataclass
class Snapshot:
    """The state after one env step (or after reset), as plain arrays.

    Vehicle arrays follow ``ids`` (SUMO's order). CAV arrays follow ``cav_ids`` (departure order).
    Gaps are bumper to bumper (m), ``inf`` where there is no leader/follower within LOOKAHEAD.
    Departures, arrivals and collisions are gathered over all of the step's substeps.
    """

    time: float  # s
    ids: tuple[str, ...]
    speed: np.ndarray  # m/s
    cav_ids: tuple[str, ...]
    cav_speed: np.ndarray
    cav_lane: tuple[str, ...]
    cav_lane_pos: np.ndarray  # m
    cav_leader: tuple[str, ...]  # "" if none
    cav_leader_speed: np.ndarray
    cav_leader_gap: np.ndarray
    cav_follower: tuple[str, ...]
    cav_follower_speed: np.ndarray
    cav_follower_gap: np.ndarray
    light_state: tuple[str, ...]  # current signal strings, in NetworkInfo.lights order
    approach_halting: np.ndarray  # [lights, 4] halting vehicles per approach edge
    approach_speed: np.ndarray  # [lights, 4] mean speed per approach edge, m/s
    departed: tuple[str, ...]
    arrived: tuple[str, ...]
    collisions: tuple[Collision, ...]
    pending: int  # vehicles loaded but not yet inserted (insertion backlog)
    slow_ids: tuple[str, ...] = ()  # vehicles below the kernel's slow_speed
    slow_lanes: tuple[str, ...] = ()  # their lanes
    removed: tuple[str, ...] = ()  # vehicles taken out after a crash (not counted as arrived)
    # per slow vehicle, waiting at a red light by its own signal (the kernel's queue_wait; () otherwise)
    slow_held: tuple[bool, ...] = ()


class Kernel:
    """One libsumo simulation. Only this class calls libsumo."""

    def __init__(self) -> None:
        import libsumo

        self._k = libsumo
        self._running = False
        self.info: NetworkInfo | None = None
        self._modes: dict[str, tuple[int, int]] = {}
        self._cavs: dict[str, None] = {}  # CAVs in the network, departure order
        self._approach_edges: tuple[str, ...] = ()  # the lights' approach edges that exist, in order
        self._approach_rows: np.ndarray | None = None  # their rows in the [lights x 4] arrays (None: all 4 each)
        self._crashed: dict[str, float] = {}  # vehicle -> time of its first collision (s), until removed
        self._crash_stand = -1.0  # s a crashed vehicle stands before it is removed; < 0: never removed
        self._car_following: dict[str, CarFollowing] = {}  # vehicle type -> IDM parameters (residuals)
        self._commanded: dict[str, tuple[CarFollowing, int]] = {}  # residual vehicle -> (IDM, its mode)
        self._uncapped: set[str] = set()  # commanded vehicles whose safe-speed bit is cleared now
        self._predicted: dict[str, float] = {}  # commanded vehicle -> this IDM's speed for the last substep
        self._conflicts: dict[str, tuple[float, tuple[str, ...]]] = {}  # lane -> the next junction lane
        # with foes: m from the lane's end to it (see _conflict_ahead) and its foe lanes
        self._foes: dict[str, tuple[str, ...]] = {}  # internal lane -> its foe lanes
        self._dt = 1.0
        self._tmp: str | None = None  # folder for SUMO's edge-data output
        self._emissions = True  # emission totals requested at the last start
        # Hot-path getters bound once; libsumo's raw SWIG functions skip a Python wrapper frame.
        f = _Functions(libsumo)
        self._step_fn = f("simulation", "step", fallback=libsumo.simulationStep)
        self._speed, self._slow_down = f("vehicle", "getSpeed"), f("vehicle", "slowDown")
        self._ids, self._departed = f("vehicle", "getIDList"), f("simulation", "getDepartedIDList")
        self._arrived, self._collisions = f("simulation", "getArrivedIDList"), f("simulation", "getCollisions")
        self._leader, self._follower = f("vehicle", "getLeader"), f("vehicle", "getFollower")
        self._lane_id, self._lane_pos = f("vehicle", "getLaneID"), f("vehicle", "getLanePosition")
        self._min_gap, self._expected = f("vehicle", "getMinGap"), f("simulation", "getMinExpectedNumber")
        self._e_speed = f("edge", "getLastStepMeanSpeed")
        self._e_halting = f("edge", "getLastStepHaltingNumber")
        self._tl_state = f("trafficlight", "getRedYellowGreenState")
        self._set_previous_speed = f("vehicle", "setPreviousSpeed")
        self._allowed, self._decel = f("vehicle", "getAllowedSpeed"), f("vehicle", "getDecel")
        self._lane_count = f("lane", "getLastStepVehicleNumber")
        self._without_traci = f("vehicle", "getSpeedWithoutTraCI")
        self._time = f("simulation", "getTime")
        self._slow_speed = 0.0
        self._queue_wait = False
        self._noise = np.random.default_rng(0)
        self.sumo_seconds = 0.0  # wall time spent inside SUMO's own step, for benchmarks

    # -- lifecycle -------------------------------------------------------------------------
    def start(self, args: list[str], modes: dict[str, tuple[int, int]], approaches: dict[str, tuple[str, ...]],
              step_length: float, totals_window: tuple[float, float], slow_speed: float = 0.0,
              noise_seed: int = 0, car_following: dict[str, CarFollowing] | None = None,
              emissions: bool = True, accel_noise: dict[str, float] | None = None,
              queue_wait: bool = False) -> NetworkInfo:
        """Start (first call) or reload SUMO with ``args``; return the static network data.

        ``modes`` maps a vehicle type to (speed mode, lane-change mode), set at departure.
        ``approaches`` maps each traffic light to its 4 incoming edges (for queue and speed readings; ""
        where it has no such approach, read as 0),
        in the caller's light order: ``NetworkInfo.lights`` and every per-light array of the snapshot
        follow that order, not SUMO's (which sorts ids as strings: center0, center1, center10, ...).
        ``totals_window`` (begin, end) in s is the span of SUMO's own edge-based emission and traffic
        totals, read back with :meth:`episode_totals` once the simulation reaches ``end``.
        Vehicles below ``slow_speed`` (m/s) have their lanes reported in each snapshot.
        ``noise_seed`` seeds the acceleration noise of :attr:`StepRequest.noise_sigma`.
        ``car_following`` maps a vehicle type to its IDM parameters, used for
        :attr:`StepRequest.residual`; a type left out is read from SUMO on its first residual (with
        SUMO's default delta, 4). Pass it positionally through a :class:`WorkerSimulation`.
        ``emissions=False`` asks SUMO for no emission totals (they cost about a third of SUMO's step
        on the grid); :meth:`episode_totals` then has None for CO2 and fuel.
        ``accel_noise`` maps a vehicle type to the std (m/s^2) of Flow's human acceleration noise: after
        each SUMO step a vehicle of that type gets ``sqrt(dt) * N(0, std)`` m/s^2 on its acceleration
        for that step (Flow's ``BaseController``: ``accel += sqrt(sim_step) * normal(0, accel_noise)``),
        from a generator of its own seeded by ``noise_seed`` (the sensor-noise fault does not shift it).
        ``queue_wait``: each snapshot also says which slow vehicles wait at a red light by their own
        signal (:attr:`Snapshot.slow_held`, see :meth:`_queue_held`).
        """
        args = [*args, "-a", self._edge_data_file(*totals_window, emissions)]
        self._slow_speed = slow_speed
        self._queue_wait = queue_wait
        self._noise = np.random.default_rng(noise_seed)
        self._human_noise = np.random.default_rng([noise_seed, 1])
        self._noise_std = {t: float(x) for t, x in (accel_noise or {}).items() if x > 0}
        self._noisy: dict[str, float] = {}  # vehicle -> its type's acceleration-noise std (m/s^2)
        if self._running:
            self._k.load(args)
        else:
            self._k.start(["sumo", *args])
            self._running = True
        self._modes, self._dt = dict(modes), step_length
        flat = [edge for approach in approaches.values() for edge in approach]  # 4 per light; "" = no such approach
        self._approach_edges = tuple(edge for edge in flat if edge)
        self._approach_rows = None if all(flat) else np.flatnonzero([bool(edge) for edge in flat])
        self._cavs = {}
        self._gaps: dict[str, float] = {}  # vehicle -> minGap (m)
        self._crashed = {}
        self._car_following = {vtype: CarFollowing(*cf) for vtype, cf in (car_following or {}).items()}
        self._commanded, self._uncapped, self._predicted = {}, set(), {}
        action, stand = _option(args, "--collision.action", "teleport"), _option(args, "--collision.stoptime", "0")
        self._crash_stand = float(stand) if action == "remove" else -1.0
        if self.info is None:
            self.info = self._read_network(tuple(approaches))
        return self.info

    def _edge_data_file(self, begin: float, end: float, emissions: bool) -> str:
        if self._tmp is None:
            self._tmp = tempfile.mkdtemp(prefix="mixedautonomy-")
        self._emissions = emissions
        return write_edge_data_request(self._tmp, begin, end, emissions)

    def episode_totals(self) -> dict[str, float | None]:
        """SUMO's own totals over the episode: CO2 and fuel (mg; None when started without
        emissions), vehicle-metres driven (m).

        SUMO writes them when the simulation reaches ``episode_end``; before that they are 0.
        """
        totals: dict[str, float | None] = {"co2_mg": 0.0, "fuel_mg": 0.0, "distance_m": 0.0}
        if not self._emissions:
            totals["co2_mg"] = totals["fuel_mg"] = None
        for edge in _edges_in(os.path.join(self._tmp or "", "emissions.xml")):
            totals["co2_mg"] += float(edge.get("CO2_abs", 0.0))
            totals["fuel_mg"] += float(edge.get("fuel_abs", 0.0))
        for edge in _edges_in(os.path.join(self._tmp or "", "traffic.xml")):
            totals["distance_m"] += float(edge.get("sampledSeconds", 0.0)) * float(edge.get("speed", 0.0))
        return totals

    def close(self) -> None:
        if self._running:
            self._k.close()
            self._running = False
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def _read_network(self, lights: tuple[str, ...]) -> NetworkInfo:
        """Static network data; ``lights`` gives the order of the traffic lights (SUMO's set)."""
        k = self._k
        lanes = {}
        for lane in k.lane.getIDList():
            edge = k.lane.getEdgeID(lane)
            links = tuple((link[0], link[4]) for link in k.lane.getLinks(lane))
            lanes[lane] = LaneInfo(edge, int(lane.rsplit("_", 1)[1]), k.lane.getLength(lane),
                                   k.lane.getMaxSpeed(lane), k.edge.getLaneNumber(edge), links)
        edges = tuple(e for e in k.edge.getIDList() if not e.startswith(":"))
        if sorted(lights) != sorted(k.trafficlight.getIDList()):
            raise RuntimeError(f"the network's traffic lights {sorted(k.trafficlight.getIDList())} are not the "
                               f"expected {sorted(lights)}; delete the network cache ($MIXEDAUTONOMY_CACHE)")
        links = {
            tl: tuple((group[0][0], group[0][1]) if group else ("", "")
                      for group in k.trafficlight.getControlledLinks(tl))
            for tl in lights
        }
        states = {tl: k.trafficlight.getRedYellowGreenState(tl) for tl in lights}
        return NetworkInfo(lanes, edges, lights, links, states)

    # -- stepping --------------------------------------------------------------------------
    def step(self, req: StepRequest) -> Snapshot:
        """Apply the request's commands, advance ``req.substeps`` SUMO steps, return the snapshot."""
        k = self._k
        if self._commanded:  # no residual any more: the configured mode back, before faults set their own
            self._release(req.residual)
        for tl, state in req.light_states.items():
            k.trafficlight.setRedYellowGreenState(tl, state)
        for tl, program in req.light_programs.items():
            k.trafficlight.setProgram(tl, program)
        for tl in req.light_end:
            k.trafficlight.setPhaseDuration(tl, 0.0)
        if req.light_extend:
            now = k.simulation.getTime()
            for tl, at_least in req.light_extend.items():
                if k.trafficlight.getNextSwitch(tl) - now < at_least - 1e-9:
                    k.trafficlight.setPhaseDuration(tl, at_least)
        self._apply(req.commands)
        residual = self._command(req.residual) if req.residual else {}  # after faults' calls (restores)
        departed, arrived, removed, collisions = [], [], [], []
        accel, speed, slow_down, dt = req.accel, self._speed, self._slow_down, self._dt
        clock = time.perf_counter
        for _ in range(req.substeps):
            if self._crashed:  # crashed vehicles stand: no commands, no fault may drive them on
                accel = {v: a for v, a in accel.items() if v not in self._crashed}
                residual = {v: c for v, c in residual.items() if v not in self._crashed}
                for vid in self._crashed:
                    k.vehicle.setSpeed(vid, 0.0)
            for vid, a in accel.items():
                slow_down(vid, max(speed(vid) + a * dt, 0.0), 1e-3)
            for vid, (a, cf, mode) in residual.items():
                v_cmd = self._residual_speed(vid, a, cf, mode)
                if v_cmd is not None:
                    slow_down(vid, v_cmd, 1e-3)
            t0 = clock()
            self._step_fn(0.0)
            self.sumo_seconds += clock() - t0
            new = self._departed()
            if new:
                self._on_depart(new)
                departed.extend(new)
            gone = self._arrived()
            if gone:
                for vid in gone:  # SUMO lists vehicles removed after a crash as arrived too
                    (removed if self._crashed.pop(vid, None) is not None else arrived).append(vid)
                if accel or residual:  # no more commands for vehicles that left during this step
                    gone_set = set(gone)
                    accel = {v: a for v, a in accel.items() if v not in gone_set}
                    residual = {v: c for v, c in residual.items() if v not in gone_set}
                if self._commanded:
                    for vid in gone:
                        self._forget(vid)
            for c in self._collisions():
                collisions.append(Collision(k.simulation.getTime(), c.collider, c.victim, c.type, c.lane, c.pos))
                self._on_crash((c.collider, c.victim), k.simulation.getTime())
                if self._commanded:  # a crashed vehicle keeps the mode _on_crash gave it
                    self._forget(c.collider)
                    self._forget(c.victim)
            if self._crashed and self._crash_stand >= 0:
                removed.extend(self._remove_crashed(k.simulation.getTime()))
            if self._noisy:
                self._add_human_noise()
            if req.noise_sigma > 0:
                self._add_noise(req.noise_sigma)
        if req.lean:
            return self._lean_snapshot(tuple(departed), tuple(arrived), tuple(collisions), tuple(removed))
        return self._snapshot(tuple(departed), tuple(arrived), tuple(collisions), tuple(removed))

    def run_nominal(self, warmup: int, horizon: int, substeps: int
                    ) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
        """A whole nominal episode after :meth:`start` (no commands, no faults), in one call: one
        insertion step, ``warmup`` then ``horizon`` env steps of ``substeps`` SUMO steps. Returns the
        vehicles inserted by the first step and, per ``horizon`` step, the network mean speed after it
        (m/s; the previous value while the network is empty), the arrivals in it and the vehicles in the
        network after it. The same SUMO steps and departure/crash handling as :meth:`step`, with lean
        snapshots."""
        first = self.step(StepRequest(substeps=1, lean=True))
        snap = first
        for _ in range(warmup):
            snap = self.step(StepRequest(substeps=substeps, lean=True))
        mean = float(snap.speed.mean()) if len(snap.speed) else 0.0
        speed, arrivals, count = np.empty(horizon), np.empty(horizon, np.int64), np.empty(horizon, np.int64)
        for k in range(horizon):
            snap = self.step(StepRequest(substeps=substeps, lean=True))
            if len(snap.speed):
                mean = float(snap.speed.mean())
            speed[k], arrivals[k], count[k] = mean, len(snap.arrived), len(snap.speed)
        return first.departed, speed, arrivals, count

    def _lean_snapshot(self, departed, arrived, collisions, removed) -> Snapshot:
        """A snapshot with the vehicles' ids and speeds and the step's events; no CAV, light or slow
        vehicle data (empty arrays)."""
        ids = self._ids()
        speed = np.fromiter(map(self._speed, ids), float, len(ids))
        if self._cavs:
            present = set(ids)
            for vid in [v for v in self._cavs if v not in present]:
                del self._cavs[vid]
        e, n_tl = np.empty(0), len(self.info.lights) if self.info else 0
        return Snapshot(self._k.simulation.getTime(), ids, speed, (), e, (), e, (), e, e, (), e, e, ("",) * n_tl,
                        np.zeros((n_tl, 4)), np.zeros((n_tl, 4)), departed, arrived, collisions, 0, (), (), removed)

    def _release(self, residual: dict[str, float]) -> None:
        """Give the vehicles commanded last step but not in ``residual`` their configured speed mode."""
        for vid in [v for v in self._commanded if v not in residual]:
            if vid in self._uncapped:
                self._k.vehicle.setSpeedMode(vid, self._commanded[vid][1])
            self._forget(vid)

    def _forget(self, vid: str) -> None:
        """Drop a vehicle from the residual bookkeeping (no more commands; gone, crashed or released)."""
        self._commanded.pop(vid, None)
        self._uncapped.discard(vid)
        self._predicted.pop(vid, None)

    def _command(self, residual: dict[str, float]) -> dict[str, tuple[float, CarFollowing, int]]:
        """vehicle -> (residual, IDM parameters, configured speed mode) for this step's commands."""
        out = {}
        for vid, a in residual.items():
            if vid in self._crashed:
                continue
            if vid not in self._commanded:
                vtype = self._k.vehicle.getTypeID(vid)
                self._commanded[vid] = (self._car_following_of(vtype), self._modes.get(vtype, (31, 1621))[0])
            out[vid] = (a, *self._commanded[vid])
        return out

    def _car_following_of(self, vtype: str) -> CarFollowing:
        if vtype not in self._car_following:  # not given at start: read from SUMO (delta: SUMO's default)
            t = self._k.vehicletype
            self._car_following[vtype] = CarFollowing(t.getAccel(vtype), t.getDecel(vtype), t.getEmergencyDecel(vtype),
                                                      t.getTau(vtype), t.getMinGap(vtype))
        return self._car_following[vtype]

    def _residual_speed(self, vid: str, a_res: float, cf: CarFollowing, mode: int) -> float | None:
        """The speed (m/s) to command for one substep: clip(v_idm + a_res*dt, 0, v_max), with v_idm the
        IDM speed (:func:`idm_speed`) and v_max = min(allowed speed, max(envelope, v_idm)), the envelope
        being :func:`safe_speed` behind the leader within LOOKAHEAD, which is assumed to brake at
        max(own decel, its decel): it bounds what a residual adds, never IDM itself (IDM following a
        braking leader can be below it, and SUMO drives it so without a command).

        The vehicle's safe-speed bit (1) is cleared, so that SUMO does not cap the command at its IDM
        speed, except where SUMO knows of more than the leader: there it keeps its configured mode and
        SUMO caps the command at its own safe speed, junction rules included, so a residual can only
        slow it down (a positive one gets no command, None: SUMO drives as without one, since its cap
        would drop the emergency-braking bound of its own speed). That is where

        * SUMO's own speed for the last substep (``getSpeedWithoutTraCI``) was below this IDM's for it
          (junction yielding, lane ends, stops), or
        * it is within its braking reach v^2 / (2*decel) + v*(tau + dt) + minGap m of a junction with
          foe lanes (crossings, merges, zipper lane drops, lights), or inside one: SUMO applies the
          right-of-way and red-light bits only through the safe-speed cap. Always if the configured
          mode regards right of way (8) or red lights (16); if it regards neither but foes inside the
          junction (32 not set: Flow's figure eight, mode 1) only while a foe lane there is occupied.
        """
        v, v0, dt = self._speed(vid), self._allowed(vid), self._dt
        lead, gap = self._leader(vid, LOOKAHEAD)
        if lead:
            v_lead = self._speed(lead)
            v_next = idm_speed(cf, v, v0, dt, gap + cf.min_gap, v_lead)
            v_max = min(v0, max(safe_speed(gap, v_lead, cf.decel, max(cf.decel, self._decel(lead)), dt), v_next))
        else:
            v_next, v_max = idm_speed(cf, v, v0, dt), v0
        v_cmd = min(max(v_next + a_res * dt, 0.0), v_max)
        # SUMO's own speed (at most the command's) below what this IDM and the command gave: SUMO knew more
        capped = self._without_traci(vid) < self._predicted.get(vid, math.inf) - 1e-4
        if not capped:
            lane = self._lane_id(vid)
            conflict = self._conflicts.get(lane)
            if conflict is None:
                conflict = self._conflicts[lane] = self._conflict_ahead(lane)
            ahead, foes = conflict
            capped = ahead < math.inf and (self.info.lanes[lane].length - self._lane_pos(vid) + ahead
                                           < v * v / (2.0 * cf.decel) + v * (cf.tau + dt) + cf.min_gap)
            if capped and not mode & 24:  # neither right of way nor red lights: only foes inside the junction
                capped = not mode & 32 and any(map(self._lane_count, foes))
        if capped == (vid in self._uncapped):
            if capped:
                self._uncapped.discard(vid)
                self._k.vehicle.setSpeedMode(vid, mode)
            else:
                self._uncapped.add(vid)
                self._k.vehicle.setSpeedMode(vid, mode & ~1)
        if capped and a_res > 0.0:
            self._predicted[vid] = v_next
            return None
        self._predicted[vid] = min(v_next, v_cmd)
        return v_cmd

    def _conflict_ahead(self, lane: str) -> tuple[float, tuple[str, ...]]:
        """The nearest junction lane with foes along any continuation of ``lane``: m from the end of
        ``lane`` to it (-inf if ``lane`` is one, inf if there is none within LOOKAHEAD) and its foe lanes."""
        lanes = self.info.lanes

        def foes_of(x: str) -> tuple[str, ...]:
            if x not in self._foes:
                self._foes[x] = tuple(self._k.lane.getInternalFoes(x)) if x.startswith(":") else ()
            return self._foes[x]

        if foes_of(lane):
            return -math.inf, foes_of(lane)
        best, reached, todo = (math.inf, ()), {lane: 0.0}, [lane]
        while todo:
            cur = todo.pop()
            for nxt, via in lanes[cur].links:
                node = via or nxt
                if foes_of(node):
                    best = min(best, (reached[cur], foes_of(node)))
                    continue
                d = reached[cur] + lanes[node].length
                if d < min(best[0], LOOKAHEAD, reached.get(node, math.inf)):
                    reached[node] = d
                    todo.append(node)
        return best

    def _on_crash(self, vids: tuple[str, ...], now: float) -> None:
        """Stop the vehicles of a collision where they are (SUMO's own collision stop does not hold a
        vehicle whose speed a command or a fault sets, e.g. an aggressive driver)."""
        veh = self._k.vehicle
        for vid in vids:
            if vid not in self._crashed:
                self._crashed[vid] = now
                veh.setSpeedMode(vid, 0)
                veh.setSpeed(vid, 0.0)

    def _remove_crashed(self, now: float) -> list[str]:
        """Remove the crashed vehicles that have stood ``collision.stoptime`` s and are still there
        (SUMO removes most itself; vehicles locked together on a junction it leaves standing)."""
        done = [vid for vid, t in self._crashed.items() if now >= t + self._crash_stand - 1e-6]
        for vid in done:
            del self._crashed[vid]
            self._k.vehicle.remove(vid, 3)  # REMOVE_VAPORIZED: not an arrival
        return done

    def _apply(self, commands: list[Command]) -> None:
        veh = self._k.vehicle
        for c in commands:
            match c:
                case SetSpeed(vid, speed):
                    veh.setSpeed(vid, speed)
                case BrakeTo(vid, speed, duration):
                    veh.slowDown(vid, speed, duration)
                case SetSpeedMode(vid, mode):
                    veh.setSpeedMode(vid, mode)
                case HoldSignal(tl, state):
                    self._k.trafficlight.setRedYellowGreenState(tl, state)
                case AddVehicle(vid, route, vtype, lane, speed):
                    veh.add(vid, route, vtype, "now", lane, "base", f"{speed:g}")
                case StopVehicle(vid, distance, duration):
                    pos = veh.getLanePosition(vid) + distance
                    veh.setStop(vid, veh.getRoadID(vid), pos, veh.getLaneIndex(vid), duration)
                case CloseLane(lane):
                    self._k.lane.setDisallowed(lane, ["passenger"])
                case OpenLane(lane):
                    self._k.lane.setDisallowed(lane, [])
                case ResumeVehicle(vid):
                    if veh.isStopped(vid):
                        veh.resume(vid)
                    elif veh.getStops(vid):
                        veh.replaceStop(vid, 0, "")
                case _:
                    raise TypeError(f"not a kernel command: {c!r}")

    # -- queries for fault targets ----------------------------------------------------------
    def vehicle_type(self, vid: str) -> str:
        """The vehicle's type id ("human", "human_lc", "cav")."""
        return self._k.vehicle.getTypeID(vid)

    def road(self, vid: str) -> str:
        """The edge the vehicle is on (":..." inside a junction)."""
        return self._k.vehicle.getRoadID(vid)

    def allowed_speed(self, vid: str) -> float:
        """The vehicle's allowed speed on its lane (m/s)."""
        return self._k.vehicle.getAllowedSpeed(vid)

    def stop_distance(self, vid: str, decel: float) -> float | None:
        """How far ahead (m) the vehicle comes to rest braking at ``decel`` m/s^2 from its speed (plus
        half a metre), or None when that point is not on its current lane (a :class:`StopVehicle`
        must lie on the lane the vehicle drives on)."""
        veh = self._k.vehicle
        v = veh.getSpeed(vid)
        distance = v * v / (2.0 * decel) + 0.5
        room = self._k.lane.getLength(veh.getLaneID(vid)) - veh.getLanePosition(vid) - 0.1
        return distance if distance <= room else None

    def _add_noise(self, sigma: float) -> None:
        ids = self._ids()
        speeds = np.fromiter(map(self._speed, ids), float, len(ids))
        noisy = np.maximum(speeds + self._noise.normal(0.0, sigma, len(ids)) * self._dt, 0.0)
        set_speed = self._set_previous_speed
        for vid, v in zip(ids, noisy.tolist()):
            set_speed(vid, v)

    def _add_human_noise(self) -> None:
        """Flow's human acceleration noise on the vehicles of noisy types still in the network (in
        departure order; crashed vehicles stand)."""
        present = set(self._ids())
        for vid in [v for v in self._noisy if v not in present]:
            del self._noisy[vid]
        ids = [v for v in self._noisy if v not in self._crashed]
        if not ids:
            return
        std = np.array([self._noisy[v] for v in ids])
        accel = np.sqrt(self._dt) * self._human_noise.normal(0.0, 1.0, len(ids)) * std
        speeds = np.fromiter(map(self._speed, ids), float, len(ids))
        for vid, v in zip(ids, np.maximum(speeds + accel * self._dt, 0.0).tolist()):
            self._set_previous_speed(vid, v)

    def _on_depart(self, ids: tuple[str, ...]) -> None:
        veh = self._k.vehicle
        for vid in ids:
            vtype = veh.getTypeID(vid)
            if vtype in self._noise_std:
                self._noisy[vid] = self._noise_std[vtype]
            speed_mode, lc_mode = self._modes.get(vtype, (31, 1621))
            veh.setSpeedMode(vid, speed_mode)
            veh.setLaneChangeMode(vid, lc_mode)
            if vtype == "cav":
                self._cavs[vid] = None

    def _snapshot(self, departed, arrived, collisions, removed=()) -> Snapshot:
        """The full snapshot after a step. Each vehicle's speed is read once (the CAVs', leaders' and
        followers' speeds come from the same read), and per-vehicle Python work is kept to the CAVs
        and the slow vehicles."""
        ids = self._ids()
        speeds = list(map(self._speed, ids))
        speed = np.array(speeds, dtype=float)
        cav_ids: tuple[str, ...] = ()
        lanes: list[str] = []
        leaders: list[str] = []
        followers: list[str] = []
        c_speed, c_pos, l_speed, l_gap, f_speed, f_gap = [], [], [], [], [], []
        if self._cavs:
            row = dict(zip(ids, range(len(ids))))
            for vid in [v for v in self._cavs if v not in row]:
                del self._cavs[vid]
            cav_ids = tuple(self._cavs)
            lane_pos, lane_id, leader, follower = self._lane_pos, self._lane_id, self._leader, self._follower
            gaps, speed_of = self._gaps, self._speed

            def neighbour(other: str, gap: float, behind: str, ids_out: list, speed_out: list,
                          gap_out: list) -> None:
                """Record a leader/follower ``other`` (or none) with its speed and its bumper gap
                (SUMO's gap plus the minGap of ``behind``, the vehicle behind in the pair)."""
                ids_out.append(other)
                if not other:
                    speed_out.append(0.0)
                    gap_out.append(math.inf)
                    return
                i = row.get(other)
                speed_out.append(speeds[i] if i is not None else speed_of(other))
                own = gaps.get(behind)
                gap_out.append(gap + (own if own is not None else self._min_gap_of(behind)))

            for vid in cav_ids:
                c_speed.append(speeds[row[vid]])
                c_pos.append(lane_pos(vid))
                lanes.append(lane_id(vid))
                lead, gap = leader(vid, LOOKAHEAD)
                neighbour(lead, gap, vid, leaders, l_speed, l_gap)
                fol, gap = follower(vid, LOOKAHEAD)
                neighbour(fol, gap, fol, followers, f_speed, f_gap)
        lights = self.info.lights if self.info else ()
        states = tuple(map(self._tl_state, lights))
        edges = self._approach_edges
        halt = np.array(list(map(self._e_halting, edges)), dtype=float)
        aspeed = np.array(list(map(self._e_speed, edges)), dtype=float)
        if self._approach_rows is not None:  # a light with fewer than 4 approaches: zeros for the missing ones
            halt, aspeed = _scatter(halt, self._approach_rows, 4 * len(lights)), \
                _scatter(aspeed, self._approach_rows, 4 * len(lights))
        halt, aspeed = halt.reshape(len(lights), 4), aspeed.reshape(len(lights), 4)
        slow_ids = tuple(compress(ids, (speed < self._slow_speed).tolist()))
        slow_lanes = tuple(map(self._lane_id, slow_ids))
        return Snapshot(
            self._time(), ids, speed, cav_ids, np.array(c_speed, dtype=float), tuple(lanes),
            np.array(c_pos, dtype=float), tuple(leaders), np.array(l_speed, dtype=float),
            np.array(l_gap, dtype=float), tuple(followers), np.array(f_speed, dtype=float),
            np.array(f_gap, dtype=float), states, halt, aspeed, departed, arrived, collisions,
            max(self._expected() - len(ids), 0), slow_ids, slow_lanes, removed,
            self._queue_held(slow_ids, slow_lanes) if self._queue_wait and slow_ids else (),
        )

    def _queue_held(self, slow_ids: tuple[str, ...], slow_lanes: tuple[str, ...]) -> tuple[bool, ...]:
        """Per slow vehicle, whether it waits at a red light by its own signal: the next signal on its
        route lies on its lane (within 1 m past the lane's end) and shows red or yellow, or it queues
        behind such a vehicle on its lane (each gap between them below :data:`QUEUE_GAP`)."""
        veh, lanes = self._k.vehicle, self.info.lanes
        by_lane: dict[str, list[tuple[float, int]]] = {}
        for i, (vid, lane) in enumerate(zip(slow_ids, slow_lanes)):
            by_lane.setdefault(lane, []).append((self._lane_pos(vid), i))
        held = [False] * len(slow_ids)
        for lane, queue in by_lane.items():
            info = lanes.get(lane)
            ahead_pos, ahead_held = math.inf, False
            for pos, i in sorted(queue, reverse=True):  # the front of the lane first
                if ahead_held and ahead_pos - pos < QUEUE_GAP:
                    held[i] = True
                elif ahead_pos == math.inf and info is not None and not lane.startswith(":"):
                    nxt = veh.getNextTLS(slow_ids[i])
                    held[i] = bool(nxt) and nxt[0][2] <= info.length - pos + 1.0 and nxt[0][3] in "rRyYu"
                ahead_pos, ahead_held = pos, held[i]
        return tuple(held)

    def _min_gap_of(self, vid: str) -> float:
        """A vehicle's minGap (m), read once per vehicle and episode (it never changes)."""
        gap = self._gaps.get(vid)
        if gap is None:
            gap = self._gaps[vid] = self._min_gap(vid)
        return gap

    # -- on-demand reads (state(), render(), fault targets) ---------------------------------
    def vehicles(self) -> dict[str, Any]:
        """Per-vehicle lane, lane position (m), speed (m/s) and type, in ``ids`` order."""
        veh = self._k.vehicle
        ids = veh.getIDList()
        return {
            "ids": ids,
            "lane": tuple(veh.getLaneID(v) for v in ids),
            "pos": np.fromiter((veh.getLanePosition(v) for v in ids), float, len(ids)),
            "speed": np.fromiter((veh.getSpeed(v) for v in ids), float, len(ids)),
            "type": tuple(veh.getTypeID(v) for v in ids),
        }

    def positions(self) -> dict[str, Any]:
        """Vehicle ids, x/y positions (m), speeds, types, and the light states (for rendering)."""
        veh = self._k.vehicle
        ids = veh.getIDList()
        xy = np.array([veh.getPosition(v) for v in ids], float).reshape(-1, 2)
        return {"ids": ids, "xy": xy, "speed": np.array([veh.getSpeed(v) for v in ids]),
                "type": tuple(veh.getTypeID(v) for v in ids)}

    def lane_shapes(self) -> dict[str, list[tuple[float, float]]]:
        """The polyline of every lane (m), for rendering."""
        return {lane: list(self._k.lane.getShape(lane)) for lane in self._k.lane.getIDList()}

    def call(self, domain: str, method: str, *args: Any) -> Any:
        """Run one libsumo function and return its result (used sparingly: one call each)."""
        return getattr(getattr(self._k, domain), method)(*args)


def _scatter(values: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """An array of ``n`` zeros with ``values`` at ``rows``."""
    out = np.zeros(n)
    out[rows] = values
    return out


def _option(args: list[str], name: str, default: str) -> str:
    """The value after ``name`` in a SUMO command line, else ``default``."""
    return args[args.index(name) + 1] if name in args else default


def write_edge_data_request(folder: str, begin: float, end: float, emissions: bool = True) -> str:
    """Write an additional file asking SUMO for per-edge traffic totals (and, with ``emissions``,
    emission totals) over [``begin``, ``end``) s into ``folder``; return its path."""
    path = os.path.join(folder, "edgedata.add.xml")
    common = f'begin="{begin:g}" end="{end:g}" period="{end - begin:g}" withInternal="true" excludeEmpty="true"'
    rows = [f'  <edgeData id="traffic" file="{folder}/traffic.xml" {common}/>\n']
    if emissions:
        rows.insert(0, f'  <edgeData id="emissions" type="emissions" file="{folder}/emissions.xml" {common}/>\n')
    with open(path, "w") as f:
        f.write("<additional>\n" + "".join(rows) + "</additional>\n")
    return path


def _edges_in(path: str) -> list[ElementTree.Element]:
    """The <edge> rows of a SUMO edge-data file that SUMO is still writing (root not closed)."""
    if not os.path.exists(path):
        return []
    parser = ElementTree.XMLPullParser(events=("end",))
    with open(path, "rb") as f:
        parser.feed(f.read())
    return [elem for _, elem in parser.read_events() if elem.tag == "edge"]


class _Functions:
    """Look up libsumo functions, preferring the raw SWIG ones (``_libsumo.vehicle_getSpeed``)."""

    def __init__(self, libsumo: Any) -> None:
        self._lib, self._raw = libsumo, getattr(libsumo, "_libsumo", None)

    def __call__(self, domain: str, name: str, fallback: Any = None) -> Any:
        raw = getattr(self._raw, f"{domain}_{name}", None)
        return raw or fallback or getattr(getattr(self._lib, domain), name)
