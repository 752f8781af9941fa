"""Flow's traffic-light grid: rows x cols lights, straight-through traffic from every entry."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import GridNetwork, ScenarioConfig
from mixedautonomy_env.families.base import StateInputs
from mixedautonomy_env.kernel import NetworkInfo
from mixedautonomy_env.networks import NetworkSpec, edge_row, node_row, straight_links


def _grid(net: GridNetwork) -> NetworkSpec:
    R, C, L, n, v = net.rows, net.cols, net.inner_length, net.lanes, net.speed_limit
    short, long_ = net.entry_length, net.exit_length

    def center(i: int, j: int) -> str:
        return f"center{i * C + j}"

    top_y, right_x = (R - 1) * L, (C - 1) * L
    nodes = [node_row(center(i, j), j * L, i * L, "traffic_light", radius=2.9 + 3.3 * n)
             for i in range(R) for j in range(C)]
    for j in range(C):
        x = j * L
        nodes += [node_row(f"bot_col_short{j}", x, -short), node_row(f"bot_col_long{j}", x, -long_),
                  node_row(f"top_col_short{j}", x, top_y + short), node_row(f"top_col_long{j}", x, top_y + long_)]
    for i in range(R):
        y = i * L
        nodes += [node_row(f"left_row_short{i}", -short, y), node_row(f"left_row_long{i}", -long_, y),
                  node_row(f"right_row_short{i}", right_x + short, y),
                  node_row(f"right_row_long{i}", right_x + long_, y)]

    edges, routes = [], {}
    for i in range(R):  # eastbound "bot{i}_{j}" and westbound "top{i}_{j}", j = 0..C
        east = [f"bot{i}_{j}" for j in range(C + 1)]
        west = [f"top{i}_{j}" for j in range(C, -1, -1)]
        edges.append(edge_row(east[0], f"left_row_short{i}", center(i, 0), short, n, v, priority=78))
        edges.append(edge_row(east[-1], center(i, C - 1), f"right_row_long{i}", long_, n, v, priority=78))
        edges.append(edge_row(f"top{i}_{C}", f"right_row_short{i}", center(i, C - 1), short, n, v, priority=78))
        edges.append(edge_row(f"top{i}_0", center(i, 0), f"left_row_long{i}", long_, n, v, priority=78))
        for j in range(C - 1):
            edges.append(edge_row(f"bot{i}_{j + 1}", center(i, j), center(i, j + 1), L, n, v, priority=78))
            edges.append(edge_row(f"top{i}_{j + 1}", center(i, j + 1), center(i, j), L, n, v, priority=78))
        routes[f"route_{east[0]}"] = tuple(east)
        routes[f"route_{west[0]}"] = tuple(west)
    for j in range(C):  # northbound "right{i}_{j}" and southbound "left{i}_{j}", i = 0..R
        north = [f"right{i}_{j}" for i in range(R + 1)]
        south = [f"left{i}_{j}" for i in range(R, -1, -1)]
        edges.append(edge_row(north[0], f"bot_col_short{j}", center(0, j), short, n, v, priority=78))
        edges.append(edge_row(north[-1], center(R - 1, j), f"top_col_long{j}", long_, n, v, priority=78))
        edges.append(edge_row(f"left{R}_{j}", f"top_col_short{j}", center(R - 1, j), short, n, v, priority=78))
        edges.append(edge_row(f"left0_{j}", center(0, j), f"bot_col_long{j}", long_, n, v, priority=78))
        for i in range(R - 1):
            edges.append(edge_row(f"right{i + 1}_{j}", center(i, j), center(i + 1, j), L, n, v, priority=78))
            edges.append(edge_row(f"left{i + 1}_{j}", center(i + 1, j), center(i, j), L, n, v, priority=78))
        routes[f"route_{north[0]}"] = tuple(north)
        routes[f"route_{south[0]}"] = tuple(south)

    connections, approaches = [], {}
    for i in range(R):
        for j in range(C):
            west, south = f"bot{i}_{j}", f"right{i}_{j}"
            east, north = f"top{i}_{j + 1}", f"left{i + 1}_{j}"
            approaches[center(i, j)] = (west, south, east, north)
            connections += straight_links(west, f"bot{i}_{j + 1}", n) + straight_links(south, f"right{i + 1}_{j}", n)
            connections += straight_links(east, f"top{i}_{j}", n) + straight_links(north, f"left{i}_{j}", n)
    lights = tuple(center(i, j) for i in range(R) for j in range(C))
    exits = tuple(r[-1] for r in routes.values())
    tls = ("--tls.yellow.time", f"{net.tls_yellow:g}", "--tls.cycle.time", f"{net.tls_cycle:g}")
    return NetworkSpec("grid", tuple(nodes), tuple(edges), tuple(connections), routes,
                       entries={k: k for k in routes}, lights=lights, approaches=approaches, exits=exits,
                       netconvert_options=tls, inflow_roles=tuple(sorted(routes)),
                       surge_roles={k: "east_west" if k.startswith(("route_bot", "route_top")) else "north_south"
                                    for k in routes})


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

    def __call__(self, inputs: StateInputs) -> np.ndarray:
        veh, lights = inputs.vehicles(), inputs.lights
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


class Grid:
    name = "grid"
    headline = "mean_speed_kmh"  # km/h
    expert = {"rule": "max_pressure"}  # its lights, with the default parameters
    network = GridNetwork

    def build_spec(self, net: GridNetwork) -> NetworkSpec:
        return _grid(net)

    def state_size(self, cfg: ScenarioConfig) -> int:
        rows, cols = cfg.network.rows, cfg.network.cols
        edges = 2 * rows * (cols + 1) + 2 * cols * (rows + 1)
        return 3 * 4 * 2 * rows * cols + 2 * edges + 3 * rows * cols

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> GridState:
        lengths = {lane.edge: lane.length for lane in info.lanes.values()}
        return GridState(tuple(spec.approaches[tl] for tl in spec.lights), info.edges, lengths)

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        """One per entry edge in turn, 6 m from the start, then 10 m further back per round."""
        names = sorted(spec.routes)
        route = names[k % len(names)]
        return route, spec.routes[route][0], 6.0 + 10.0 * (k // len(names))


FAMILY = Grid()
