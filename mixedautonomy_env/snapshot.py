"""What the kernel reports: the static :class:`NetworkInfo` read once per simulation start, and the
:class:`Snapshot` of plain arrays after each step, with the reads that build it from SUMO.

:class:`SnapshotReads` is the part of :class:`~mixedautonomy_env.kernel.Kernel` that builds snapshots (a
mixin of the kernel: it reaches libsumo only through the kernel's handle and bound getters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import compress

import numpy as np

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


class SnapshotReads:
    """The kernel's snapshots after a step, full and lean.

    Mixed into :class:`~mixedautonomy_env.kernel.Kernel`, whose ``__init__`` and ``start`` set up the state
    (``info``, ``_cavs``, ``_gaps``, the approach edges, ``_slow_speed``, ``_queue_wait``) and the bound
    libsumo getters these methods use.
    """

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


def _scatter(values: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """An array of ``n`` zeros with ``values`` at ``rows``."""
    out = np.zeros(n)
    out[rows] = values
    return out
