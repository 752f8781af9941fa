"""Network builders: Flow's geometry, netconvert output and the on-disk cache."""

from __future__ import annotations

import math

import pytest

from mixedautonomy_env import families
from mixedautonomy_env.config import BottleneckNetwork, FigureEightNetwork, GridNetwork, MergeNetwork


def test_figure_eight_geometry():
    spec = families.build_spec(FigureEightNetwork())
    lengths = {e["id"]: e["length"] for e in spec.edges}
    assert sum(lengths.values()) == pytest.approx(4 * 30 + 2 * 3 * math.pi * 30 / 2, abs=0.01)  # 402.7 m
    assert spec.loop == ("bottom", "top", "upper_ring", "right", "left", "lower_ring")
    priorities = {e["id"]: e.get("priority") for e in spec.edges}
    assert priorities["bottom"] > priorities["right"], "the vertical flow has right of way"


@pytest.mark.parametrize("rows, cols, edges", [(3, 3, 48), (5, 5, 120), (4, 4, 80)])
def test_grid_edges_and_approaches(rows, cols, edges):
    spec = families.build_spec(GridNetwork(rows=rows, cols=cols))
    assert len(spec.edges) == edges and len(spec.lights) == rows * cols
    assert all(len(a) == 4 for a in spec.approaches.values())
    assert len(spec.connections) == 4 * rows * cols  # straight through only
    ends = {e["id"]: e["to"] for e in spec.edges}
    for light, approach in spec.approaches.items():
        assert all(ends[edge] == light for edge in approach)


def test_bottleneck_lane_drops():
    spec = families.build_spec(BottleneckNetwork(lanes=(6, 3, 2)))
    lanes = [e["numLanes"] for e in spec.edges]
    assert lanes == [6, 6, 6, 3, 2]
    drop = [(c["fromLane"], c["toLane"]) for c in spec.connections if c["from"] == "4"]
    assert drop == [(0, 0), (1, 0), (2, 1)]


def test_netconvert_output_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("MIXEDAUTONOMY_CACHE", str(tmp_path))
    built = families.build_network(MergeNetwork())
    assert built.net_file.is_file() and str(built.net_file).startswith(str(tmp_path))
    mtime = built.net_file.stat().st_mtime_ns
    again = families.build_network(MergeNetwork())
    assert again.net_file == built.net_file and again.net_file.stat().st_mtime_ns == mtime
    other = families.build_network(MergeNetwork(pre_merge_length=300.0))
    assert other.net_file != built.net_file
