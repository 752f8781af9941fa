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
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from mixedautonomy_env.config import (
    Network,
)

logger = logging.getLogger(__name__)

BUILDER_VERSION = 3  # bump when a builder's output changes (2: cache entries carry a manifest; 3: programmes)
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
    programmes: dict[str, tuple[tuple[float, str], ...]] = field(default_factory=dict)  # light -> its
    # static programme as (duration s, signal string) phases, replacing netconvert's (the bottleneck's meter)
    # the entry roles whose routes carry demand.inflow (humans and CAVs), in flow order; a "ramp" entry
    # carries demand.ramp_inflow instead
    inflow_roles: tuple[str, ...] = ("main",)
    # entry route -> the role a demand_surge targets it by, where that is not its entry role (the grid's
    # directions: "east_west", "north_south")
    surge_roles: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class BuiltNetwork:
    """A built network on disk."""

    spec: NetworkSpec
    net_file: Path
    key: str  # cache key (hash of geometry, builder and SUMO versions)


def node_row(id_: str, x: float, y: float, type_: str = "priority", **extra) -> dict:
    return {"id": id_, "x": round(x, 4), "y": round(y, 4), "type": type_, **extra}


def edge_row(id_: str, src: str, dst: str, length: float, lanes: int, speed: float, **extra) -> dict:
    return {"id": id_, "from": src, "to": dst, "length": round(length, 4), "numLanes": lanes,
            "speed": speed, **extra}


def straight_links(src: str, dst: str, lanes: int) -> list[dict]:
    return [{"from": src, "to": dst, "fromLane": i, "toLane": i} for i in range(lanes)]


def along(edges: tuple[str, ...], lengths: dict[str, float], x: float) -> tuple[str, float]:
    """The (edge, position) at distance ``x`` along a sequence of edges, clear of edge ends."""
    for e in edges:
        if x < lengths[e]:
            return e, min(max(x, 0.0), max(lengths[e] - 1.0, 0.0))
        x -= lengths[e]
    return edges[-1], lengths[edges[-1]] - 1.0


def linspace(a: float, b: float, n: int) -> list[float]:
    return [a + (b - a) * k / (n - 1) for k in range(n)]


def shape(points: list[tuple[float, float]]) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _xml(tag: str, rows: tuple[dict, ...] | list[dict]) -> str:
    body = "\n".join(
        f"  <{tag[:-1]} " + " ".join(f"{k}={quoteattr(str(v))}" for k, v in row.items()) + "/>"
        for row in rows
    )
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<{tag}>\n{body}\n</{tag}>\n'


def _programmes_xml(programmes: dict[str, tuple[tuple[float, str], ...]]) -> str:
    body = "".join(f'  <tlLogic id={quoteattr(tl)} type="static" programID="0" offset="0">\n'
                   + "".join(f'    <phase duration="{d:g}" state={quoteattr(state)}/>\n' for d, state in phases)
                   + "  </tlLogic>\n" for tl, phases in programmes.items())
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<tlLogics>\n{body}</tlLogics>\n'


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


def build_from_spec(spec: NetworkSpec, net: Network) -> BuiltNetwork:
    """Build (or fetch from the cache) the ``.net.xml`` of ``spec``, the netconvert input of the
    geometry config ``net`` (:func:`mixedautonomy_env.families.build_network` pairs them)."""
    key = cache_key(spec.family, dataclasses.asdict(net), BUILDER_VERSION, sumo_version())
    folder = cache_root() / "networks" / f"{spec.family}-{key}"
    return BuiltNetwork(spec, cached_entry(folder, lambda tmp: _netconvert(spec, tmp), spec.family), key)


def cached_entry(folder: Path, make: Callable[[Path], None], what: str) -> Path:
    """The ``net.net.xml`` of the intact network cache entry ``folder``; when it is missing or damaged
    (:func:`cache_problem`), ``make(tmp)`` writes ``net.net.xml`` into a fresh temporary folder, which
    gets its manifest and is renamed into place (``what`` names the network in messages)."""
    problem = cache_problem(folder)
    if problem:
        if folder.exists():
            logger.warning("network cache entry %s is damaged (%s); rebuilding it", folder, problem)
            _discard(folder)
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
        try:
            make(tmp)
            if not (tmp / "net.net.xml").is_file():
                raise RuntimeError(f"building the {what} network wrote no net.net.xml")
            manifest = {"files": {"net.net.xml": _sha256(tmp / "net.net.xml")}, "sumo": sumo_version(),
                        "builder": BUILDER_VERSION}
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
            logger.info("built %s network in %s", what, folder)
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
    return folder / "net.net.xml"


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


def _netconvert(spec: NetworkSpec, tmp: Path) -> None:
    """Run netconvert on ``spec`` in the folder ``tmp``: it writes ``tmp/net.net.xml``."""
    import sumo

    (tmp / "net.nod.xml").write_text(_xml("nodes", spec.nodes))
    (tmp / "net.edg.xml").write_text(_xml("edges", spec.edges))
    (tmp / "net.con.xml").write_text(_xml("connections", spec.connections))
    programmes = ()
    if spec.programmes:
        (tmp / "net.tll.xml").write_text(_programmes_xml(spec.programmes))
        programmes = ("--tllogic-files", "net.tll.xml")
    cmd = [
        os.path.join(sumo.SUMO_HOME, "bin", "netconvert"),
        "--node-files", "net.nod.xml", "--edge-files", "net.edg.xml",
        "--connection-files", "net.con.xml", "--output-file", "net.net.xml",
        "--no-internal-links", "false", "--no-turnarounds", "true", "--no-warnings", "true",
        *spec.netconvert_options, *programmes,
    ]
    done = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
    if done.returncode != 0 or not (tmp / "net.net.xml").exists():
        raise RuntimeError(f"netconvert failed for the {spec.family} network:\n{done.stderr.strip()}")
