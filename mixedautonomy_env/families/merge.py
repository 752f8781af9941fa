"""Flow's merge: a highway with an on-ramp; CAVs placed along the highway and entering with its inflow."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import MergeNetwork, ScenarioConfig
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import NetworkSpec, along, edge_row, node_row


def _merge(net: MergeNetwork) -> NetworkSpec:
    a = math.radians(net.merge_angle)
    pre, post, m, inflow = net.pre_merge_length, net.post_merge_length, net.merge_length, net.inflow_edge_length
    hl, ml, v = net.highway_lanes, net.merge_lanes, net.speed_limit
    nodes = (
        node_row("inflow_highway", -inflow, 0), node_row("left", 0, 0),
        node_row("center", pre, 0, radius=10), node_row("right", pre + post, 0),
        node_row("inflow_merge", pre - (m + inflow) * math.cos(a), -(m + inflow) * math.sin(a)),
        node_row("bottom", pre - m * math.cos(a), -m * math.sin(a)),
    )
    edges = (
        edge_row("inflow_highway", "inflow_highway", "left", inflow, hl, v),
        edge_row("left", "left", "center", pre, hl, v),
        edge_row("center", "center", "right", post, hl, v),
        edge_row("inflow_merge", "inflow_merge", "bottom", inflow, ml, v),
        edge_row("bottom", "bottom", "center", m, ml, v),
    )
    routes = {"highway": ("inflow_highway", "left", "center"), "ramp": ("inflow_merge", "bottom", "center")}
    return NetworkSpec("merge", nodes, edges, (), routes, entries={"main": "highway", "ramp": "ramp"},
                       exits=("center",))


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

    def __call__(self, inputs: StateInputs) -> np.ndarray:
        snap, slot_rows = inputs.snap, inputs.slot_rows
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


def place_along_main(spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
    """Evenly spaced along the main route (merge and bottleneck); the route starts where it stands."""
    main = spec.routes[spec.entries["main"]]
    e, pos = along(main, lengths, (k + 0.5) * sum(lengths[x] for x in main) / n)
    return f"from_{e}", e, pos


class Merge:
    name = "merge"
    headline = "mean_speed_kmh"  # km/h
    # restart and cruise at the whole action bound: a stall's queue discharges faster (suite v5, tuning
    # seeds 0-7: recovered share 0.22 against 0.17 with the defaults, merge_1)
    expert = {"cruise_mps2": 1.5, "restart_mps2": 1.5}
    network = MergeNetwork

    def build_spec(self, net: MergeNetwork) -> NetworkSpec:
        return _merge(net)

    def state_size(self, cfg: ScenarioConfig) -> int:
        return 5 * cfg.control.cav_slots

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> MergeState:
        return MergeState(cfg.control.cav_slots, sum(lane.length for lane in info.lanes.values()),
                          cfg.network.speed_limit)

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        return place_along_main(spec, lengths, k, n)


FAMILY = Merge()
