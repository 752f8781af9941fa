"""Flow's figure eight: one ring road crossing itself, all vehicles placed at reset and looped."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import FigureEightNetwork, ScenarioConfig
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import NetworkSpec, along, edge_row, linspace, node_row, shape, straight_links


def _figure_eight(net: FigureEightNetwork) -> NetworkSpec:
    r, n, v = net.radius, net.lanes, net.speed_limit
    ring = 3 * math.pi * r / 2
    upper = [(r * (1 - math.cos(t)), r * (1 + math.sin(t)))
             for t in linspace(0, 3 * math.pi / 2, net.resolution)]
    lower = [(-r + r * math.cos(t), -r + r * math.sin(t))
             for t in linspace(math.pi / 2, 2 * math.pi, net.resolution)]
    nodes = (
        node_row("center", 0, 0, radius=(2.9 + 3.3 * n) / 2),
        node_row("right", r, 0), node_row("top", 0, r), node_row("left", -r, 0), node_row("bottom", 0, -r),
    )
    edges = (
        edge_row("bottom", "bottom", "center", r, n, v, priority=78),
        edge_row("top", "center", "top", r, n, v, priority=78),
        edge_row("right", "right", "center", r, n, v, priority=46),
        edge_row("left", "center", "left", r, n, v, priority=46),
        edge_row("upper_ring", "top", "right", ring, n, v, shape=shape(upper)),
        edge_row("lower_ring", "left", "bottom", ring, n, v, shape=shape(lower)),
    )
    loop = ("bottom", "top", "upper_ring", "right", "left", "lower_ring")
    routes = {f"loop_{e}": loop[i:] + loop[:i] for i, e in enumerate(loop)}
    connections = tuple(straight_links("bottom", "top", n) + straight_links("right", "left", n))
    return NetworkSpec("figure_eight", nodes, edges, connections, routes, loop=loop)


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

    def __call__(self, inputs: StateInputs) -> np.ndarray:
        veh = inputs.vehicles()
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


class FigureEight:
    name = "figure_eight"
    headline = "mean_speed_kmh"  # km/h
    # restart and cruise at the whole action bound: the distance a stall cost is driven back on the ring
    # (suite v5, tuning seeds 0-7: 0.47 against 0.30 with the defaults, figure_eight_1)
    expert = {"cruise_mps2": 3.0, "restart_mps2": 3.0}
    network = FigureEightNetwork

    def build_spec(self, net: FigureEightNetwork) -> NetworkSpec:
        return _figure_eight(net)

    def state_size(self, cfg: ScenarioConfig) -> int:
        return 2 * (cfg.demand.humans + cfg.demand.cavs)

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> FigureEightState:
        offsets, length = loop_offsets(spec.loop, info)
        return FigureEightState(initial_ids, offsets, length, cfg.network.speed_limit)

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        """Evenly spaced around the loop (Flow's uniform placement)."""
        e, pos = along(spec.loop, lengths, k * sum(lengths[x] for x in spec.loop) / n)
        return f"loop_{e}", e, pos


FAMILY = FigureEight()
