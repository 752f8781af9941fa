"""Network builders: Flow's four geometries as SUMO nodes, edges and connections.

Each family has one builder that returns a :class:`NetworkSpec` (plain XML rows plus routes). The
spec is turned into a ``.net.xml`` by ``netconvert`` from the ``eclipse-sumo`` wheel, with Flow's
options (``--no-internal-links false --no-turnarounds true``), and cached on disk under a hash of the
geometry, the builder version and the SUMO version, so each network is built once per machine.

A cache entry is a folder, built in a temporary folder and renamed into place only when complete, with a
``manifest.json`` of the SHA-256 of its ``net.net.xml``. Every use checks that hash: an entry that is
incomplete, truncated, emptied or edited is discarded and rebuilt (a warning is logged).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from mixedautonomy_env.config import (
    BottleneckNetwork,
    FigureEightNetwork,
    GridNetwork,
    MergeNetwork,
    Network,
)

logger = logging.getLogger(__name__)

BUILDER_VERSION = 2  # bump when a builder's output changes (2: cache entries carry a manifest)
MANIFEST = "manifest.json"  # in each cache entry: {"files": {name: sha256}, ...}


@dataclass(frozen=True)
class NetworkSpec:
    """A network as netconvert input plus what demand and observations need to know.

    ``routes`` maps a route id to its edge list; ``entries`` are the routes that inflows use;
    ``loop`` is the closed cycle of edges (figure eight only); ``approaches`` lists, per traffic
    light node, its incoming edges in the order west, south, east, north.
    """

    family: str
    nodes: tuple[dict, ...]
    edges: tuple[dict, ...]
    connections: tuple[dict, ...]
    routes: dict[str, tuple[str, ...]]
    entries: dict[str, str] = field(default_factory=dict)  # role -> route id
    loop: tuple[str, ...] = ()
    lights: tuple[str, ...] = ()
    approaches: dict[str, tuple[str, str, str, str]] = field(default_factory=dict)
    exits: tuple[str, ...] = ()  # edges where vehicles leave the network
    netconvert_options: tuple[str, ...] = ()  # extra netconvert options (the grid's light programme)


@dataclass(frozen=True)
class BuiltNetwork:
    """A built network on disk."""

    spec: NetworkSpec
    net_file: Path
    key: str  # cache key (hash of geometry, builder and SUMO versions)


def build_spec(net: Network) -> NetworkSpec:
    """Return the netconvert input for a family's geometry config."""
    if isinstance(net, FigureEightNetwork):
        return _figure_eight(net)
    if isinstance(net, MergeNetwork):
        return _merge(net)
    if isinstance(net, GridNetwork):
        return _grid(net)
    if isinstance(net, BottleneckNetwork):
        return _bottleneck(net)
    raise TypeError(f"no network builder for {type(net).__name__}")


def _node(id_: str, x: float, y: float, type_: str = "priority", **extra) -> dict:
    return {"id": id_, "x": round(x, 4), "y": round(y, 4), "type": type_, **extra}


def _edge(id_: str, src: str, dst: str, length: float, lanes: int, speed: float, **extra) -> dict:
    return {"id": id_, "from": src, "to": dst, "length": round(length, 4), "numLanes": lanes,
            "speed": speed, **extra}


def _straight(src: str, dst: str, lanes: int) -> list[dict]:
    return [{"from": src, "to": dst, "fromLane": i, "toLane": i} for i in range(lanes)]


def _figure_eight(net: FigureEightNetwork) -> NetworkSpec:
    r, n, v = net.radius, net.lanes, net.speed_limit
    ring = 3 * math.pi * r / 2
    upper = [(r * (1 - math.cos(t)), r * (1 + math.sin(t)))
             for t in _linspace(0, 3 * math.pi / 2, net.resolution)]
    lower = [(-r + r * math.cos(t), -r + r * math.sin(t))
             for t in _linspace(math.pi / 2, 2 * math.pi, net.resolution)]
    nodes = (
        _node("center", 0, 0, radius=(2.9 + 3.3 * n) / 2),
        _node("right", r, 0), _node("top", 0, r), _node("left", -r, 0), _node("bottom", 0, -r),
    )
    edges = (
        _edge("bottom", "bottom", "center", r, n, v, priority=78),
        _edge("top", "center", "top", r, n, v, priority=78),
        _edge("right", "right", "center", r, n, v, priority=46),
        _edge("left", "center", "left", r, n, v, priority=46),
        _edge("upper_ring", "top", "right", ring, n, v, shape=_shape(upper)),
        _edge("lower_ring", "left", "bottom", ring, n, v, shape=_shape(lower)),
    )
    loop = ("bottom", "top", "upper_ring", "right", "left", "lower_ring")
    routes = {f"loop_{e}": loop[i:] + loop[:i] for i, e in enumerate(loop)}
    connections = tuple(_straight("bottom", "top", n) + _straight("right", "left", n))
    return NetworkSpec("figure_eight", nodes, edges, connections, routes, loop=loop)


def _merge(net: MergeNetwork) -> NetworkSpec:
    a = math.radians(net.merge_angle)
    pre, post, m, inflow = net.pre_merge_length, net.post_merge_length, net.merge_length, net.inflow_edge_length
    hl, ml, v = net.highway_lanes, net.merge_lanes, net.speed_limit
    nodes = (
        _node("inflow_highway", -inflow, 0), _node("left", 0, 0),
        _node("center", pre, 0, radius=10), _node("right", pre + post, 0),
        _node("inflow_merge", pre - (m + inflow) * math.cos(a), -(m + inflow) * math.sin(a)),
        _node("bottom", pre - m * math.cos(a), -m * math.sin(a)),
    )
    edges = (
        _edge("inflow_highway", "inflow_highway", "left", inflow, hl, v),
        _edge("left", "left", "center", pre, hl, v),
        _edge("center", "center", "right", post, hl, v),
        _edge("inflow_merge", "inflow_merge", "bottom", inflow, ml, v),
        _edge("bottom", "bottom", "center", m, ml, v),
    )
    routes = {"highway": ("inflow_highway", "left", "center"), "ramp": ("inflow_merge", "bottom", "center")}
    return NetworkSpec("merge", nodes, edges, (), routes, entries={"main": "highway", "ramp": "ramp"},
                       exits=("center",))


def _grid(net: GridNetwork) -> NetworkSpec:
    R, C, L, n, v = net.rows, net.cols, net.inner_length, net.lanes, net.speed_limit
    short, long_ = net.entry_length, net.exit_length

    def center(i: int, j: int) -> str:
        return f"center{i * C + j}"

    top_y, right_x = (R - 1) * L, (C - 1) * L
    nodes = [_node(center(i, j), j * L, i * L, "traffic_light", radius=2.9 + 3.3 * n)
             for i in range(R) for j in range(C)]
    for j in range(C):
        x = j * L
        nodes += [_node(f"bot_col_short{j}", x, -short), _node(f"bot_col_long{j}", x, -long_),
                  _node(f"top_col_short{j}", x, top_y + short), _node(f"top_col_long{j}", x, top_y + long_)]
    for i in range(R):
        y = i * L
        nodes += [_node(f"left_row_short{i}", -short, y), _node(f"left_row_long{i}", -long_, y),
                  _node(f"right_row_short{i}", right_x + short, y), _node(f"right_row_long{i}", right_x + long_, y)]

    edges, routes = [], {}
    for i in range(R):  # eastbound "bot{i}_{j}" and westbound "top{i}_{j}", j = 0..C
        east = [f"bot{i}_{j}" for j in range(C + 1)]
        west = [f"top{i}_{j}" for j in range(C, -1, -1)]
        edges.append(_edge(east[0], f"left_row_short{i}", center(i, 0), short, n, v, priority=78))
        edges.append(_edge(east[-1], center(i, C - 1), f"right_row_long{i}", long_, n, v, priority=78))
        edges.append(_edge(f"top{i}_{C}", f"right_row_short{i}", center(i, C - 1), short, n, v, priority=78))
        edges.append(_edge(f"top{i}_0", center(i, 0), f"left_row_long{i}", long_, n, v, priority=78))
        for j in range(C - 1):
            edges.append(_edge(f"bot{i}_{j + 1}", center(i, j), center(i, j + 1), L, n, v, priority=78))
            edges.append(_edge(f"top{i}_{j + 1}", center(i, j + 1), center(i, j), L, n, v, priority=78))
        routes[f"route_{east[0]}"] = tuple(east)
        routes[f"route_{west[0]}"] = tuple(west)
    for j in range(C):  # northbound "right{i}_{j}" and southbound "left{i}_{j}", i = 0..R
        north = [f"right{i}_{j}" for i in range(R + 1)]
        south = [f"left{i}_{j}" for i in range(R, -1, -1)]
        edges.append(_edge(north[0], f"bot_col_short{j}", center(0, j), short, n, v, priority=78))
        edges.append(_edge(north[-1], center(R - 1, j), f"top_col_long{j}", long_, n, v, priority=78))
        edges.append(_edge(f"left{R}_{j}", f"top_col_short{j}", center(R - 1, j), short, n, v, priority=78))
        edges.append(_edge(f"left0_{j}", center(0, j), f"bot_col_long{j}", long_, n, v, priority=78))
        for i in range(R - 1):
            edges.append(_edge(f"right{i + 1}_{j}", center(i, j), center(i + 1, j), L, n, v, priority=78))
            edges.append(_edge(f"left{i + 1}_{j}", center(i + 1, j), center(i, j), L, n, v, priority=78))
        routes[f"route_{north[0]}"] = tuple(north)
        routes[f"route_{south[0]}"] = tuple(south)

    connections, approaches = [], {}
    for i in range(R):
        for j in range(C):
            west, south = f"bot{i}_{j}", f"right{i}_{j}"
            east, north = f"top{i}_{j + 1}", f"left{i + 1}_{j}"
            approaches[center(i, j)] = (west, south, east, north)
            connections += _straight(west, f"bot{i}_{j + 1}", n) + _straight(south, f"right{i + 1}_{j}", n)
            connections += _straight(east, f"top{i}_{j}", n) + _straight(north, f"left{i}_{j}", n)
    lights = tuple(center(i, j) for i in range(R) for j in range(C))
    exits = tuple(r[-1] for r in routes.values())
    tls = ("--tls.yellow.time", f"{net.tls_yellow:g}", "--tls.cycle.time", f"{net.tls_cycle:g}")
    return NetworkSpec("grid", tuple(nodes), tuple(edges), tuple(connections), routes,
                       entries={k: k for k in routes}, lights=lights, approaches=approaches, exits=exits,
                       netconvert_options=tls)


def _bottleneck(net: BottleneckNetwork) -> NetworkSpec:
    wide, mid, narrow = net.lanes
    l1, l2, l3, l4, l5 = net.lengths
    xs = [0.0, l1, l1 + l2, l1 + l2 + l3, l1 + l2 + l3 + l4, l1 + l2 + l3 + l4 + l5]
    nodes = tuple(
        _node(str(k + 1), x, 0, "zipper", radius=20) if k in (3, 4) else _node(str(k + 1), x, 0)
        for k, x in enumerate(xs)
    )
    lanes = (wide, wide, wide, mid, narrow)
    edges = tuple(
        _edge(str(k + 1), str(k + 1), str(k + 2), length, lanes[k], net.speed_limit, spreadType="center")
        for k, length in enumerate(net.lengths)
    )
    connections = _straight("1", "2", wide) + _straight("2", "3", wide)
    connections += [{"from": "3", "to": "4", "fromLane": i, "toLane": i * mid // wide} for i in range(wide)]
    connections += [{"from": "4", "to": "5", "fromLane": i, "toLane": i * narrow // mid} for i in range(mid)]
    routes = {"main": ("1", "2", "3", "4", "5")}
    return NetworkSpec("bottleneck", nodes, edges, tuple(connections), routes, entries={"main": "main"},
                       exits=("5",))


def _linspace(a: float, b: float, n: int) -> list[float]:
    return [a + (b - a) * k / (n - 1) for k in range(n)]


def _shape(points: list[tuple[float, float]]) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _xml(tag: str, rows: tuple[dict, ...] | list[dict]) -> str:
    body = "\n".join(
        f"  <{tag[:-1]} " + " ".join(f"{k}={quoteattr(str(v))}" for k, v in row.items()) + "/>"
        for row in rows
    )
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<{tag}>\n{body}\n</{tag}>\n'


def sumo_version() -> str:
    """The version string of the bundled SUMO (e.g. '1.28.0')."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:
        return "unknown"


def cache_root() -> Path:
    """Where built networks and route files are cached: ``$MIXEDAUTONOMY_CACHE`` or ~/.cache."""
    env = os.environ.get("MIXEDAUTONOMY_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mixedautonomy"


def cache_key(*parts: object) -> str:
    """A short stable hash of JSON-serialisable parts."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def build_network(net: Network) -> BuiltNetwork:
    """Build (or fetch from the cache) the ``.net.xml`` for a geometry config."""
    spec = build_spec(net)
    key = cache_key(spec.family, dataclasses.asdict(net), BUILDER_VERSION, sumo_version())
    folder = cache_root() / "networks" / f"{spec.family}-{key}"
    net_file = folder / "net.net.xml"
    problem = cache_problem(folder)
    if problem:
        if folder.exists():
            logger.warning("network cache entry %s is damaged (%s); rebuilding it", folder, problem)
            _discard(folder)
        _netconvert(spec, folder)
    return BuiltNetwork(spec, net_file, key)


def cache_problem(folder: Path) -> str | None:
    """Why the network cache entry ``folder`` cannot be used (missing, no manifest, a file missing or
    not matching its recorded SHA-256), or None when it is intact."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
        files = manifest["files"]
    except FileNotFoundError:
        return "no entry" if not folder.exists() else f"no {MANIFEST} (an incomplete build)"
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"unreadable {MANIFEST} ({exc})"
    if not isinstance(files, dict) or "net.net.xml" not in files:
        return f"{MANIFEST} lists no net.net.xml"
    for name, digest in files.items():
        try:
            actual = _sha256(folder / name)
        except OSError:
            return f"{name} is missing"
        if actual != digest:
            return f"{name} does not match its recorded SHA-256"
    return None


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _discard(folder: Path) -> None:
    """Move a damaged entry out of the way atomically, then delete it (another process may do the same)."""
    trash = folder.with_name(f"{folder.name}.damaged.{os.getpid()}.{time.time_ns()}")
    try:
        os.rename(folder, trash)
    except FileNotFoundError:
        return
    shutil.rmtree(trash, ignore_errors=True)


def _netconvert(spec: NetworkSpec, folder: Path) -> None:
    import sumo

    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    try:
        (tmp / "net.nod.xml").write_text(_xml("nodes", spec.nodes))
        (tmp / "net.edg.xml").write_text(_xml("edges", spec.edges))
        (tmp / "net.con.xml").write_text(_xml("connections", spec.connections))
        cmd = [
            os.path.join(sumo.SUMO_HOME, "bin", "netconvert"),
            "--node-files", "net.nod.xml", "--edge-files", "net.edg.xml",
            "--connection-files", "net.con.xml", "--output-file", "net.net.xml",
            "--no-internal-links", "false", "--no-turnarounds", "true", "--no-warnings", "true",
            *spec.netconvert_options,
        ]
        done = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
        if done.returncode != 0 or not (tmp / "net.net.xml").exists():
            raise RuntimeError(f"netconvert failed for the {spec.family} network:\n{done.stderr.strip()}")
        manifest = {"files": {"net.net.xml": _sha256(tmp / "net.net.xml")}, "sumo": sumo_version(),
                    "builder": BUILDER_VERSION}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        logger.info("built %s network in %s", spec.family, folder)
        try:
            os.rename(tmp, folder)
        except OSError:  # another process built it first
            problem = cache_problem(folder)
            if problem:
                raise RuntimeError(f"cannot replace the network cache entry {folder} ({problem}); "
                                   f"delete it and retry") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
