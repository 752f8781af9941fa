"""Observations and centralized states, as pure functions of a :class:`Snapshot`.

Every CAV agent, in every family, sees the same 9 values and every light the same 11, all scaled to
[0, 1] with constants shared by all scenarios, so one policy can run on any variant:

CAV (``CAV_FEATURES``): own speed, leader speed, leader gap, follower speed, follower gap, speed limit,
distance to the end of the lane (the next junction, merge or lane drop), lane position across the
road (0 = rightmost), present. An empty slot is all zeros.

Light (``LIGHT_FEATURES``): green direction (0 north-south, 1 east-west; during yellow the coming
one), seconds in the current state, yellow flag, then halting vehicles and mean speed on the west,
south, east and north approaches.

``state()`` follows Flow's centralized layout per family (see the ``*_state`` functions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.kernel import LOOKAHEAD, NetworkInfo, Snapshot
from mixedautonomy_env.lights import LightController

CAV_FEATURES = ("speed", "leader_speed", "leader_gap", "follower_speed", "follower_gap",
                "speed_limit", "dist_to_junction", "lane", "present")
LIGHT_FEATURES = ("direction", "time_in_state", "yellow", "queue_w", "queue_s", "queue_e", "queue_n",
                  "speed_w", "speed_s", "speed_e", "speed_n")

SPEED_SCALE = 35.0  # m/s, the largest speed limit of any scenario
GAP_SCALE = LOOKAHEAD  # m
DIST_SCALE = 500.0  # m
TIME_SCALE = 60.0  # s
QUEUE_SCALE = 40.0  # vehicles


def lane_features(net: NetworkInfo) -> dict[str, tuple[float, float, float]]:
    """Per lane: speed limit (scaled), length (m) and lane position across the road (0..1)."""
    return {lane: (info.max_speed / SPEED_SCALE, info.length, info.index / max(info.edge_lanes - 1, 1))
            for lane, info in net.lanes.items()}


def cav_observations(snap: Snapshot, slot_rows: np.ndarray, lanes: dict[str, tuple[float, float, float]]
                     ) -> np.ndarray:
    """[n_slots, 9] float32 observations; ``slot_rows[i]`` is slot i's row in the snapshot's CAV
    arrays, or -1 for an empty slot (all zeros)."""
    out = np.zeros((len(slot_rows), len(CAV_FEATURES)), dtype=np.float32)
    used = np.flatnonzero(slot_rows >= 0)
    if not len(used):
        return out
    rows = slot_rows[used]
    lane = np.array([lanes[snap.cav_lane[r]] for r in rows]).reshape(-1, 3)
    out[used, 0] = snap.cav_speed[rows] / SPEED_SCALE
    out[used, 1] = snap.cav_leader_speed[rows] / SPEED_SCALE
    out[used, 2] = np.minimum(snap.cav_leader_gap[rows], GAP_SCALE) / GAP_SCALE
    out[used, 3] = snap.cav_follower_speed[rows] / SPEED_SCALE
    out[used, 4] = np.minimum(snap.cav_follower_gap[rows], GAP_SCALE) / GAP_SCALE
    out[used, 5] = lane[:, 0]
    out[used, 6] = (lane[:, 1] - snap.cav_lane_pos[rows]) / DIST_SCALE
    out[used, 7] = lane[:, 2]
    out[used, 8] = 1.0
    return np.clip(out, 0.0, 1.0, out=out)


def light_observations(snap: Snapshot, lights: LightController) -> np.ndarray:
    """[n_lights, 11] float32 observations."""
    n = len(lights.layout.ids)
    out = np.empty((n, len(LIGHT_FEATURES)), dtype=np.float32)
    out[:, 0] = lights.direction
    out[:, 1] = lights.timer / TIME_SCALE
    out[:, 2] = lights.yellow
    out[:, 3:7] = snap.approach_halting / QUEUE_SCALE
    out[:, 7:11] = snap.approach_speed / SPEED_SCALE
    return np.clip(out, 0.0, 1.0, out=out)


# -- centralized states (Flow's layouts) ----------------------------------------------------
@dataclass(frozen=True)
class FigureEightState:
    """Flow's AccelEnv state: all speeds / max speed, then all positions / loop length (2N).

    Vehicles keep the order in which they were placed; a vehicle that left (after a crash) is 0.
    """

    vehicle_ids: tuple[str, ...]
    offsets: dict[str, float]  # lane -> 1-D position of its start along the loop, m
    length: float  # m, loop length with junction lanes
    max_speed: float

    @property
    def size(self) -> int:
        return 2 * len(self.vehicle_ids)

    def __call__(self, veh: dict) -> np.ndarray:
        n = len(self.vehicle_ids)
        out = np.zeros(2 * n, dtype=np.float32)
        where = {vid: i for i, vid in enumerate(veh["ids"])}
        for k, vid in enumerate(self.vehicle_ids):
            i = where.get(vid)
            if i is None:
                continue
            out[k] = veh["speed"][i] / self.max_speed
            out[n + k] = (self.offsets.get(veh["lane"][i], 0.0) + veh["pos"][i]) / self.length
        return np.clip(out, 0.0, 1.0, out=out)


def loop_offsets(loop: tuple[str, ...], net: NetworkInfo) -> tuple[dict[str, float], float]:
    """1-D start position (m) of every lane along a closed loop of edges (lane 0, junction lanes
    included), and the loop length."""
    offsets, x = {}, 0.0
    for edge, nxt in zip(loop, loop[1:] + loop[:1]):
        lane = f"{edge}_0"
        offsets[lane] = x
        x += net.lanes[lane].length
        target = f"{nxt}_0"
        via = next((v for to, v in net.lanes[lane].links if to == target), "")
        while via and via not in offsets:
            offsets[via] = x
            x += net.lanes[via].length
            via = next((v for to, v in net.lanes[via].links if to == target), "")
    return offsets, x


@dataclass(frozen=True)
class MergeState:
    """Flow's MergePOEnv state, 5 values per CAV slot (zero when empty):

    speed / max speed, (leader speed - speed) / max speed, leader gap / network length,
    (speed - follower speed) / max speed, follower gap / network length. No leader: leader speed =
    max speed and gap = length; no follower: speed 0 and gap = length. Neighbours farther than
    LOOKAHEAD (200 m) count as none.
    """

    slots: int
    length: float  # m, all lanes of the network including junction lanes
    max_speed: float

    @property
    def size(self) -> int:
        return 5 * self.slots

    def __call__(self, snap: Snapshot, slot_rows: np.ndarray) -> np.ndarray:
        out = np.zeros((self.slots, 5), dtype=np.float32)
        used = np.flatnonzero(slot_rows >= 0)
        rows = slot_rows[used]
        v = snap.cav_speed[rows]
        lead_gap, fol_gap = snap.cav_leader_gap[rows], snap.cav_follower_gap[rows]
        has_lead, has_fol = np.isfinite(lead_gap), np.isfinite(fol_gap)
        v_lead = np.where(has_lead, snap.cav_leader_speed[rows], self.max_speed)
        v_fol = np.where(has_fol, snap.cav_follower_speed[rows], 0.0)
        out[used, 0] = v / self.max_speed
        out[used, 1] = (v_lead - v) / self.max_speed
        out[used, 2] = np.where(has_lead, lead_gap, self.length) / self.length
        out[used, 3] = (v - v_fol) / self.max_speed
        out[used, 4] = np.where(has_fol, fol_gap, self.length) / self.length
        return out.reshape(-1)


BOTTLENECK_SEGMENTS = (("1", 1), ("2", 3), ("3", 3), ("4", 3), ("5", 1))  # Flow's observed segments


@dataclass(frozen=True)
class BottleneckState:
    """Flow's bottleneck state: per (edge, segment, lane) human count / 20, CAV count / 20, mean
    human speed / 50, mean CAV speed / 50 (four blocks, edge then segment then lane), then the
    outflow over the last 10 s (veh/h) / 2000. Vehicles on junction lanes are not counted.
    """

    cells: dict[str, tuple[int, float, int, int]]  # lane -> (first cell, segment length, lanes, segments)
    n_cells: int

    @classmethod
    def build(cls, net: NetworkInfo) -> BottleneckState:
        cells, first = {}, 0
        for edge, segments in BOTTLENECK_SEGMENTS:
            n_lanes = net.lanes[f"{edge}_0"].edge_lanes
            length = net.lanes[f"{edge}_0"].length
            for lane in range(n_lanes):
                cells[f"{edge}_{lane}"] = (first, length / segments, n_lanes, segments)
            first += n_lanes * segments
        return cls(cells, first)

    @property
    def size(self) -> int:
        return 4 * self.n_cells + 1

    def __call__(self, veh: dict, outflow_vph: float) -> np.ndarray:
        count = np.zeros((2, self.n_cells))
        speed = np.zeros((2, self.n_cells))
        for lane, pos, v, vtype in zip(veh["lane"], veh["pos"], veh["speed"], veh["type"]):
            cell = self.cells.get(lane)
            if cell is None:
                continue
            first, seg_len, n_lanes, segments = cell
            seg = min(int(pos // seg_len), segments - 1)
            c = first + seg * n_lanes + int(lane.rsplit("_", 1)[1])
            kind = 1 if vtype == "cav" else 0
            count[kind, c] += 1
            speed[kind, c] += v
        mean = np.divide(speed, count, out=np.zeros_like(speed), where=count > 0)
        out = np.concatenate([count[0] / 20, count[1] / 20, mean[0] / 50, mean[1] / 50, [outflow_vph / 2000]])
        return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class GridState:
    """Flow's traffic-light grid state (339 values for 3x3, 915 for 5x5):

    1. for each light and each approach (west, south, east, north), the 2 vehicles nearest the
       light: speeds / 35, distances to the light / 300, approach edge index / (edges - 1);
       three blocks, zero padded;
    2. for every edge: density 5 * vehicles / edge length, then mean speed / 35;
    3. per light: time in state / 60, direction, yellow flag.
    """

    approaches: tuple[tuple[str, str, str, str], ...]  # per light
    edges: tuple[str, ...]
    edge_length: dict[str, float]
    max_speed: float = 35.0
    max_dist: float = 300.0
    observed: int = 2

    @property
    def size(self) -> int:
        n = len(self.approaches)
        return 3 * 4 * self.observed * n + 2 * len(self.edges) + 3 * n

    def __call__(self, veh: dict, lights: LightController) -> np.ndarray:
        by_edge: dict[str, list[tuple[float, float]]] = {e: [] for e in self.edges}
        for lane, pos, v in zip(veh["lane"], veh["pos"], veh["speed"]):
            edge = lane.rsplit("_", 1)[0]
            if edge in by_edge:
                by_edge[edge].append((self.edge_length[edge] - pos, v))
        k = self.observed
        n_app = 4 * len(self.approaches)
        speeds, dists, edge_ids = np.zeros((n_app, k)), np.zeros((n_app, k)), np.zeros((n_app, k))
        index = {e: i for i, e in enumerate(self.edges)}
        for a, edge in enumerate(e for appr in self.approaches for e in appr):
            nearest = sorted(by_edge[edge])[:k]
            for j, (d, v) in enumerate(nearest):
                speeds[a, j], dists[a, j] = v / self.max_speed, d / self.max_dist
                edge_ids[a, j] = index[edge] / max(len(self.edges) - 1, 1)
        density = np.array([5 * len(by_edge[e]) / self.edge_length[e] for e in self.edges])
        mean_speed = np.array([np.mean([v for _, v in by_edge[e]]) / self.max_speed if by_edge[e] else 0.0
                               for e in self.edges])
        out = np.concatenate([speeds.ravel(), dists.ravel(), edge_ids.ravel(), density, mean_speed,
                              lights.timer / 60.0, lights.direction, lights.yellow])
        return np.clip(out, 0.0, 1.0).astype(np.float32)
