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
