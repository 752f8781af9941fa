"""Flow's bottleneck (the Bay Bridge toll plaza): lanes narrow twice on the way to the exit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import BottleneckNetwork, ScenarioConfig
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.families.merge import place_along_main
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import NetworkSpec, edge_row, node_row, straight_links

METER = "meter"  # the ramp meter's node and light id (network.meter_gap > 0)
METER_EDGE = "3_meter"  # the short edge from the meter to the first lane drop
METER_OPEN_S = 1e6  # s: the meter's programme stays green (open) for longer than any episode
METER_YELLOW_S, METER_RED_S = 3.0, 2.0  # s: the programme's yellow and red after an agent ends the green


def _bottleneck(net: BottleneckNetwork) -> NetworkSpec:
    wide, mid, narrow = net.lanes
    l1, l2, l3, l4, l5 = net.lengths
    xs = [0.0, l1, l1 + l2, l1 + l2 + l3, l1 + l2 + l3 + l4, l1 + l2 + l3 + l4 + l5]
    nodes = [
        node_row(str(k + 1), x, 0, "zipper", radius=20) if k in (3, 4) else node_row(str(k + 1), x, 0)
        for k, x in enumerate(xs)
    ]
    lanes = (wide, wide, wide, mid, narrow)
    lengths = list(net.lengths)
    metered = net.meter_gap > 0
    if metered:
        lengths[2] = l3 - net.meter_gap
        nodes.append(node_row(METER, xs[3] - net.meter_gap, 0, "traffic_light"))
    edges = [
        edge_row(str(k + 1), str(k + 1), METER if metered and k == 2 else str(k + 2), length, lanes[k],
                 net.speed_limit, spreadType="center")
        for k, length in enumerate(lengths)
    ]
    drop_from = METER_EDGE if metered else "3"
    connections = straight_links("1", "2", wide) + straight_links("2", "3", wide)
    if metered:
        edges.append(edge_row(METER_EDGE, METER, "4", net.meter_gap, wide, net.speed_limit, spreadType="center"))
        connections += straight_links("3", METER_EDGE, wide)
    connections += [{"from": drop_from, "to": "4", "fromLane": i, "toLane": i * mid // wide} for i in range(wide)]
    connections += [{"from": "4", "to": "5", "fromLane": i, "toLane": i * narrow // mid} for i in range(mid)]
    main = ("1", "2", "3", METER_EDGE, "4", "5") if metered else ("1", "2", "3", "4", "5")
    meter = {} if not metered else {
        "lights": (METER,),
        # the meter's four readings (observations' W, S, E, N): its own queue (edge 3), the road
        # behind it (2), the stretch after the first drop (4) and the exit (5); its links come from 3
        "approaches": {METER: ("3", "2", "4", "5")},
        "programmes": {METER: ((METER_OPEN_S, "G" * wide), (METER_YELLOW_S, "y" * wide), (METER_RED_S, "r" * wide))},
    }
    return NetworkSpec("bottleneck", tuple(nodes), tuple(edges), tuple(connections), {"main": main},
                       entries={"main": "main"}, exits=("5",), **meter)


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
    headline = "outflow_vph"  # veh/h: Flow's bottleneck reward and benchmark
    expert = {"rule": "meter"}  # the ramp meter's rule and CAVs without cruising (experts.BottleneckExpert)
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
