"""Scenario configuration, the network tables: one frozen geometry dataclass per family (the
``[network]`` table of a scenario), the :data:`Network` union and the family -> type table
:data:`NETWORK_TYPES` that :func:`~mixedautonomy_env.config.build_config` reads ``[network]`` with.

Part of the configuration's bottom layer (re-exported by :mod:`mixedautonomy_env.config`): imports
nothing of the package.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass


@dataclass(frozen=True)
class FigureEightNetwork:
    """Flow's figure eight: two 3/4 rings joined by a crossing. Closed network."""

    radius: float = 30.0  # m, ring radius
    lanes: int = 1
    speed_limit: float = 30.0  # m/s
    resolution: int = 40  # shape points per ring

    has_lights = False  # traffic lights (light agents) in the network
    closed = True  # no inflow: the vehicles placed at reset drive for the whole episode


@dataclass(frozen=True)
class MergeNetwork:
    """Flow's merge: a one-lane highway with an on-ramp joining at 45 degrees."""

    inflow_edge_length: float = 100.0  # m, first highway edge and first ramp edge
    pre_merge_length: float = 500.0  # m, highway before the merge
    post_merge_length: float = 100.0  # m, highway after the merge
    merge_length: float = 100.0  # m, ramp edge that joins the highway
    highway_lanes: int = 1
    merge_lanes: int = 1
    speed_limit: float = 30.0  # m/s
    merge_angle: float = 45.0  # degrees

    has_lights = False
    closed = False


@dataclass(frozen=True)
class GridNetwork:
    """Flow's traffic-light grid: rows x cols lights, straight-through traffic only."""

    rows: int = 3
    cols: int = 3
    inner_length: float = 300.0  # m, between neighbouring lights
    entry_length: float = 300.0  # m, entry edges (Flow's short_length)
    exit_length: float = 100.0  # m, exit edges (Flow's long_length)
    lanes: int = 1
    speed_limit: float = 35.0  # m/s
    # the lights' static programme (netconvert): yellow = Flow's switch_time (netconvert would derive
    # 7 s from the 35 m/s limit), greens fill the cycle: 2 x (42 s green + 3 s yellow) = 90 s
    tls_yellow: float = 3.0  # s
    tls_cycle: float = 90.0  # s

    has_lights = True
    closed = False


@dataclass(frozen=True)
class BottleneckNetwork:
    """Flow's Bay Bridge bottleneck: lanes narrow twice (4S -> 2S -> S in Flow).

    ``meter_gap`` > 0 adds a ramp meter: a traffic light across every lane of edge 3, that many m
    before the first lane drop (edge 3 ends there; a short edge ``3_meter`` runs on to the drop). Its
    programme is green for good, so with no agent acting it changes nothing; the light agent may
    close it (``families.bottleneck``). 0: no meter (Flow's benchmarks: ``disable_ramp_metering``).
    """

    lanes: tuple[int, int, int] = (4, 2, 1)  # lanes on edges 1-3, on edge 4, on edge 5
    lengths: tuple[float, float, float, float, float] = (100.0, 310.0, 140.0, 280.0, 155.0)  # m
    speed_limit: float = 23.0  # m/s
    meter_gap: float = 0.0  # m before the end of edge 3; 0 = no meter

    closed = False

    @property
    def has_lights(self) -> bool:
        return self.meter_gap > 0


@dataclass(frozen=True)
class SumoNetwork:
    """Your own SUMO network (``mixedautonomy_env.from_sumo``; ``families.sumo_files``): a ``.net.xml``
    and the route file (vehicles, trips, flows) that drives on it, as they are. Paths are absolute once
    the scenario is loaded (a scenario TOML may give them relative to its own folder)."""

    net_file: str = ""  # path of the .net.xml (netconvert / netgenerate / netedit output)
    route_file: str = ""  # path of the route file (.rou.xml: routes, vehicles, trips, flows)

    closed = False

    @property
    def has_lights(self) -> bool:
        """Whether the net file defines a traffic light (a ``<tlLogic``), read once per file version."""
        return _mentions(self.net_file, "<tlLogic")


def _mentions(path: str, text: str) -> bool:
    """Whether the file ``path`` contains ``text`` (False for a missing file), cached per file version."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return _mentions_cached(path, st.st_mtime_ns, st.st_size, text)


@functools.lru_cache(maxsize=64)
def _mentions_cached(path: str, mtime_ns: int, size: int, text: str) -> bool:
    needle = text.encode()
    with open(path, "rb") as f:
        tail = b""
        while chunk := f.read(1 << 20):
            if needle in tail + chunk:
                return True
            tail = chunk[-len(needle):]
    return False


Network = FigureEightNetwork | MergeNetwork | GridNetwork | BottleneckNetwork | SumoNetwork
NETWORK_TYPES: dict[str, type] = {
    "figure_eight": FigureEightNetwork,
    "merge": MergeNetwork,
    "grid": GridNetwork,
    "bottleneck": BottleneckNetwork,
    "sumo": SumoNetwork,
}
