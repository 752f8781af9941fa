"""What every fault kind builds on: the :class:`FaultKind` base class, the registry, the run-time
:class:`FaultContext`, the config-time :class:`FaultScenario` and the :class:`Commands` a step gets.

A fault kind is a :class:`FaultKind` subclass registered under a name with :func:`register_fault`;
a scenario's ``[[faults]]`` entry names it in ``kind``. See the package docstring
(:mod:`mixedautonomy_env.faults`) and ``docs/faults.md`` for a worked example.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import ClassVar, TypeVar
from xml.etree import ElementTree

import numpy as np

from mixedautonomy_env.config import FaultSpec, ScenarioConfig
from mixedautonomy_env.demand import _flows, episode_seconds, family_rows, initial_vehicles
from mixedautonomy_env.families import build_spec
from mixedautonomy_env.kernel import Command, Snapshot
from mixedautonomy_env.networks import BuiltNetwork, NetworkSpec


@dataclass
class Commands:
    """What the active faults ask of the next step; each kind adds to it in ``begin``/``hold``/``finish``."""

    calls: list[Command] = field(default_factory=list)  # kernel commands for the next step (typed)
    blocked: set[str] = field(default_factory=set)  # vehicles whose agent commands are ignored
    frozen: set[int] = field(default_factory=set)  # lights (index) that neither agents nor programmes switch
    released: set[int] = field(default_factory=set)  # lights unfrozen this step (back to their programme)
    noise_sigma: float = 0.0  # m/s^2, Gaussian noise on every vehicle's applied acceleration


class FaultContext:
    """What fault kinds need of the episode at run time (one per env, shared by its faults).

    ``config``: the :class:`~mixedautonomy_env.config.ScenarioConfig` (``config.demand`` for the
    demand's fields); ``network``: its :class:`~mixedautonomy_env.networks.NetworkSpec`; ``step``:
    s per env step; ``modes``: vehicle type -> (speed mode, lane-change mode); ``lights``: light
    ids (index i = agent ``tl_i`` = ``Snapshot.light_state[i]``); ``lanes``: multi-lane edge ->
    its lane ids (:func:`multi_lanes`); ``exits``: exit edges; ``entries``: entry route -> (role,
    inflow veh/h, depart speed m/s); ``rng``: the episode's fault generator (reset every episode:
    draw from it, and only from it, so that the same seed gives the same faults).
    """

    def __init__(self, cfg: ScenarioConfig, spec: NetworkSpec, modes: dict[str, tuple[int, int]]) -> None:
        self.config, self.network, self.modes = cfg, spec, modes
        self.step = cfg.step_length
        self.lights = spec.lights
        self.lanes = multi_lanes(spec)
        self.exits = set(spec.exits)
        self.entries = entry_rates(cfg, spec)
        self.rng = np.random.default_rng(0)
        self._serials: dict[str, int] = {}

    def reset(self, rng: np.random.Generator) -> None:
        """A new episode: its generator, and every :meth:`serial` back at 0."""
        self.rng, self._serials = rng, {}

    def serial(self, name: str) -> int:
        """The next number (0, 1, ...) of this episode's sequence ``name``, for unique vehicle ids."""
        n = self._serials.get(name, 0)
        self._serials[name] = n + 1
        return n

    def pick_vehicle(self, rule: str, snap: Snapshot, sim, fits: Callable[[str], bool] | None = None,
                     edges: tuple[str, ...] = ()) -> str | None:
        """A random vehicle of ``rule`` ("any", "cav", "human" or an id) on an ordinary, non-exit road
        (one of ``edges`` when given, and for which ``fits(vid)`` holds, when given), or None."""
        cavs = set(snap.cav_ids)
        if rule == "any":
            pool = list(snap.ids)
        elif rule == "cav":
            pool = [v for v in snap.ids if v in cavs]
        elif rule == "human":
            pool = [v for v in snap.ids if v not in cavs]
        else:
            pool = [rule] if rule in snap.ids else []
        order = self.rng.permutation(len(pool)) if pool else []
        for i in order:  # the first one on an ordinary, non-exit road
            road = sim.road(pool[i])
            if (road and not road.startswith(":") and road not in self.exits and (not edges or road in edges)
                    and (fits is None or fits(pool[i]))):
                return pool[i]
        return None


class FaultScenario:
    """What a kind's :meth:`FaultKind.check` may look at: the scenario ``config`` and its
    ``network`` (:class:`~mixedautonomy_env.networks.NetworkSpec`), plus, computed on first use,
    ``lanes`` (:func:`multi_lanes`), ``entries`` (entry route -> (role, inflow, depart speed)),
    ``edge_ids`` (the non-exit edges) and ``vehicles`` (what vehicle ids the demand can produce)."""

    def __init__(self, cfg: ScenarioConfig) -> None:
        self.config = cfg
        self.network = build_spec(cfg.network)

    @cached_property
    def lanes(self) -> dict[str, list[str]]:
        return multi_lanes(self.network)

    @cached_property
    def entries(self) -> dict[str, tuple[str, float, float]]:
        return entry_rates(self.config, self.network)

    @cached_property
    def edge_ids(self) -> list[str]:
        return sorted(e["id"] for e in self.network.edges if e["id"] not in self.network.exits)

    @cached_property
    def vehicles(self) -> dict[str, object]:
        """What vehicles the demand can produce: ``human``/``cav``/``any`` flags, the exact initial ids
        (``initial``: id -> type), the flows (``flows``: id prefix -> (type, vehicle count)) and the
        prefixes of vehicles faults insert (``added``: prefix -> type; unbounded)."""
        cfg, spec = self.config, self.network
        net = BuiltNetwork(spec, Path(), "")
        initial = {v.id: v.type for v in initial_vehicles(cfg, net)}
        flows: dict[str, tuple[str, int]] = {}  # flow id -> (vehicle type, most vehicles it can insert)
        end = episode_seconds(cfg) + 1.0
        for row in _flows(cfg, net, end):  # the rows of the route file, so ids never drift from demand.py
            el = ElementTree.fromstring(row)
            flows[el.get("id")] = (el.get("type"), math.ceil(float(el.get("vehsPerHour")) * end / 3600.0) + 1)
        initial.update(_family_vehicles(cfg, spec, end, flows))
        added: dict[str, str] = {}
        for f in cfg.faults:
            if f.kind in _KINDS:
                added.update(_KINDS[f.kind].added_vehicles(f, self))
        types = {*initial.values(), *(vt for vt, _ in flows.values()), *added.values()}
        return {"human": bool(types - {"cav"}), "cav": "cav" in types, "any": bool(types), "initial": initial,
                "flows": flows, "added": added}


def _family_vehicles(cfg: ScenarioConfig, spec: NetworkSpec, end: float, flows: dict[str, tuple[str, int]]
                     ) -> dict[str, str]:
    """Id -> type of the vehicles and trips of the family's own demand rows (a user network's route
    file); its flows go into ``flows`` (id -> (type, most vehicles it can insert by ``end`` s))."""
    single: dict[str, str] = {}
    for row in family_rows(cfg, spec):
        el = ElementTree.fromstring(row)
        if el.tag in ("vehicle", "trip"):
            single[el.get("id")] = el.get("type")
        elif el.tag == "flow":
            flows[el.get("id")] = (el.get("type"), _flow_count(el, end))
    return single


def _flow_count(el: ElementTree.Element, end: float) -> int:
    """At most how many vehicles a route file's ``<flow>`` inserts before ``end`` s (an upper bound)."""
    if el.get("number") is not None:
        return int(el.get("number"))
    begin = float(el.get("begin", 0.0))
    span = max(min(float(el.get("end", end)), end) - begin, 0.0)
    period = el.get("period", "")
    if el.get("vehsPerHour") or el.get("perHour"):
        rate = float(el.get("vehsPerHour") or el.get("perHour")) / 3600.0
    elif period.startswith("exp("):
        rate = float(period[4:-1])
    elif period:
        rate = 1.0 / float(period)
    else:
        rate = float(el.get("probability", 1.0))  # per second at most
    return math.ceil(rate * span * 2) + 1  # random periods: twice the mean is a loose bound


class FaultKind:
    """One kind of fault. :class:`~mixedautonomy_env.faults.Injectors` makes one instance per fault of
    the schedule when its start comes, with the :class:`~mixedautonomy_env.config.FaultSpec`
    (``self.spec``; kind parameters in its fields and in ``spec.params``) and the env's
    :class:`FaultContext` (``self.ctx``), and then calls, at each env step of episode time ``t`` (s)
    with the last :class:`~mixedautonomy_env.kernel.Snapshot` ``snap`` and the simulation ``sim``
    (for the rare queries: ``road``, ``vehicle_type``, ``allowed_speed``, ``stop_distance``,
    ``call``):

    * :meth:`begin` once: pick the target, add the start commands to ``out``; return the target's
      name (for the injection log), or None when nothing suitable exists now (the fault does not
      happen);
    * :meth:`hold` every later step while active (and the start step itself);
    * :meth:`finish` once, at ``start + duration`` or when :meth:`gone` says the target left the
      network: add the restore commands.

    What a fault marks goes into ``out`` (:class:`Commands`): ``out.calls`` (kernel commands),
    ``out.blocked`` (vehicles agents may not command), ``out.frozen``/``out.released`` (light
    indices held / handed back to their programme), ``out.noise_sigma``. Randomness comes from
    ``self.ctx.rng`` only. ``self.start``, ``self.end`` (s) and ``self.target`` are set by the
    injectors. :meth:`check` validates a fault of this kind against a scenario when it loads.
    """

    name: ClassVar[str] = ""  # the registered name (set by register_fault)
    uses_edges: ClassVar[bool] = False  # honours FaultSpec.edges (else giving edges is a ConfigError)

    def __init__(self, spec: FaultSpec, ctx: FaultContext) -> None:
        self.spec, self.ctx = spec, ctx
        self.start, self.end, self.target = 0.0, spec.duration, ""

    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        raise NotImplementedError

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        """Commands of every step while the fault is active (default: none)."""

    def finish(self, t: float, snap: Snapshot, sim, out: Commands, gone: bool) -> None:
        """Restore commands at the end (``gone``: the target left the network; default: none)."""

    def gone(self, snap: Snapshot) -> bool:
        """Whether the target has left the network, ending the fault early (default: never)."""
        return False

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        """Why ``spec`` cannot work in ``scenario`` (its target matches nothing, the network lacks
        what it needs, a parameter is out of range), or None. The message follows
        "faults[i] (kind): ", e.g. "target 'x' matches no vehicle; use 'any'"."""
        return None

    @classmethod
    def added_vehicles(cls, spec: FaultSpec, scenario: FaultScenario) -> dict[str, str]:
        """Id prefix -> vehicle type of the vehicles ``spec`` may insert (``<prefix>.<n>``), so that
        vehicle faults can name them as targets (default: none)."""
        return {}


# -- the registry -----------------------------------------------------------------------------------
K = TypeVar("K", bound=type[FaultKind])
_KINDS: dict[str, type[FaultKind]] = {}  # registration order: the built-ins first
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def register_fault(name: str) -> Callable[[K], K]:
    """Class decorator: register a :class:`FaultKind` subclass as fault kind ``name`` (letters,
    digits, underscores), which a scenario's ``faults`` then use as ``kind = name``. A name already
    registered is a ValueError (:func:`unregister_fault` it first)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"a fault kind's name must be letters, digits and underscores, got {name!r}")

    def add(cls: K) -> K:
        if not (isinstance(cls, type) and issubclass(cls, FaultKind)):
            raise TypeError(f"fault kind {name!r} must be a FaultKind subclass, got {cls!r}")
        if name in _KINDS:
            raise ValueError(f"fault kind {name!r} is already registered ({_KINDS[name].__qualname__}); "
                             "pick another name or unregister_fault it first")
        cls.name = name
        _KINDS[name] = cls
        return cls

    return add


def unregister_fault(name: str) -> None:
    """Remove fault kind ``name`` (KeyError if it is not registered)."""
    del _KINDS[name]


def fault_kinds() -> tuple[str, ...]:
    """The registered fault kinds, in registration order (the built-ins first)."""
    return tuple(_KINDS)


def fault_kind(name: str) -> type[FaultKind]:
    """The class of fault kind ``name``; a KeyError naming the registered kinds otherwise."""
    try:
        return _KINDS[name]
    except KeyError:
        raise KeyError(unknown_kind(name)) from None


def unknown_kind(name: str, key: str = "kind") -> str:
    """The message for an unregistered kind: the registered ones, a close match, how to add one."""
    return (f"{key} must be one of {list(_KINDS)}, got {name!r}{close_match(name, _KINDS)}; a new kind is a "
            "FaultKind subclass registered with @mixedautonomy_env.register_fault(name) (docs/faults.md)")


# -- shared helpers ---------------------------------------------------------------------------------
def multi_lanes(spec: NetworkSpec) -> dict[str, list[str]]:
    """Lane ids of every non-exit edge with two or more lanes (where a lane_block leaves a way past)."""
    return {e["id"]: [f"{e['id']}_{i}" for i in range(int(e["numLanes"]))] for e in spec.edges
            if int(e["numLanes"]) >= 2 and e["id"] not in spec.exits}


def entry_rates(cfg: ScenarioConfig, spec: NetworkSpec) -> dict[str, tuple[str, float, float]]:
    """Entry route -> (role, inflow veh/h, depart speed m/s) of an open network."""
    d = cfg.demand
    inflow = [role for role in spec.entries if role in spec.inflow_roles]  # the entries' order
    out = {spec.entries[role]: (spec.surge_roles.get(spec.entries[role], role), d.inflow, d.depart_speed)
           for role in inflow}
    if "ramp" in spec.entries and d.ramp_inflow > 0:
        out[spec.entries["ramp"]] = ("ramp", d.ramp_inflow, d.ramp_depart_speed)
    return out


def close_match(target: str, options: Iterable[str]) -> str:
    """A hint naming the closest of ``options`` to ``target`` (" (did you mean 'x'?)"), or "" if none is close."""
    near = difflib.get_close_matches(target, list(options), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""
