"""The libsumo kernel: the one class that calls SUMO.

:class:`Kernel` drives one SUMO simulation through libsumo: start/load, stepping, the typed
:data:`Command` s that faults send, the residual and absolute CAV commands, light timing, collisions,
emissions and the per-step :class:`Snapshot` of numpy arrays that everything else (observations,
rewards, faults, metrics) is computed from. Where it runs (this process or a worker) is
:mod:`mixedautonomy_env.simulation`'s business.

Its parts, each in a module of its own and importable from here as well: the commands and the step
request (:mod:`mixedautonomy_env.commands`), the snapshot and network types with the reads that build a
snapshot (:mod:`mixedautonomy_env.snapshot`), and the IDM, the safety envelope and the residual command
(:mod:`mixedautonomy_env.car_following`). The reads and the residual command are mixins of
:class:`Kernel`: they call libsumo only through its handle.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from typing import Any
from xml.etree import ElementTree

import numpy as np

from mixedautonomy_env.car_following import _EPS as _EPS  # private, still importable here
from mixedautonomy_env.car_following import (
    ENVELOPE_MARGIN,
    IDM_STEPPING,
    CarFollowing,
    ResidualCommands,
    idm_speed,
    safe_speed,
)
from mixedautonomy_env.commands import (
    AddVehicle,
    BrakeTo,
    CloseLane,
    Command,
    HoldSignal,
    OpenLane,
    ResumeVehicle,
    SetSpeed,
    SetSpeedMode,
    StepRequest,
    StopVehicle,
)
from mixedautonomy_env.snapshot import (
    LOOKAHEAD,
    QUEUE_GAP,
    Collision,
    LaneInfo,
    NetworkInfo,
    Snapshot,
    SnapshotReads,
)
from mixedautonomy_env.snapshot import _scatter as _scatter  # private, still importable here

__all__ = [
    "ENVELOPE_MARGIN", "IDM_STEPPING", "LOOKAHEAD", "QUEUE_GAP", "AddVehicle", "BrakeTo", "CarFollowing", "CloseLane",
    "Collision", "Command", "HoldSignal", "Kernel", "LaneInfo", "NetworkInfo", "OpenLane", "ResidualCommands",
    "ResumeVehicle", "SetSpeed", "SetSpeedMode", "Snapshot", "SnapshotReads", "StepRequest", "StopVehicle",
    "idm_speed", "safe_speed", "write_edge_data_request",
]

logger = logging.getLogger(__name__)


class Kernel(SnapshotReads, ResidualCommands):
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
