"""Flow's bottleneck (the Bay Bridge toll plaza): lanes narrow twice on the way to the exit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import BottleneckNetwork, ScenarioConfig
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.families.merge import place_along_main
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import NetworkSpec, edge_row, node_row, straight_links


def _bottleneck(net: BottleneckNetwork) -> NetworkSpec:
    wide, mid, narrow = net.lanes
    l1, l2, l3, l4, l5 = net.lengths
    xs = [0.0, l1, l1 + l2, l1 + l2 + l3, l1 + l2 + l3 + l4, l1 + l2 + l3 + l4 + l5]
    nodes = tuple(
        node_row(str(k + 1), x, 0, "zipper", radius=20) if k in (3, 4) else node_row(str(k + 1), x, 0)
        for k, x in enumerate(xs)
    )
    lanes = (wide, wide, wide, mid, narrow)
    edges = tuple(
        edge_row(str(k + 1), str(k + 1), str(k + 2), length, lanes[k], net.speed_limit, spreadType="center")
        for k, length in enumerate(net.lengths)
    )
    connections = straight_links("1", "2", wide) + straight_links("2", "3", wide)
    connections += [{"from": "3", "to": "4", "fromLane": i, "toLane": i * mid // wide} for i in range(wide)]
    connections += [{"from": "4", "to": "5", "fromLane": i, "toLane": i * narrow // mid} for i in range(mid)]
    routes = {"main": ("1", "2", "3", "4", "5")}
    return NetworkSpec("bottleneck", nodes, edges, tuple(connections), routes, entries={"main": "main"},
                       exits=("5",))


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

    def __call__(self, inputs: StateInputs) -> np.ndarray:
        veh, outflow_vph = inputs.vehicles(), inputs.outflow_vph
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


class Bottleneck:
    name = "bottleneck"
    network = BottleneckNetwork

    def build_spec(self, net: BottleneckNetwork) -> NetworkSpec:
        return _bottleneck(net)

    def state_size(self, cfg: ScenarioConfig) -> int:
        wide, mid, narrow = cfg.network.lanes
        per_edge = (wide, wide, wide, mid, narrow)
        return 4 * sum(n * s for n, (_, s) in zip(per_edge, BOTTLENECK_SEGMENTS)) + 1

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> BottleneckState:
        return BottleneckState.build(info)

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        return place_along_main(spec, lengths, k, n)


FAMILY = Bottleneck()
