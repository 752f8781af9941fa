"""Playing a scenario's fault schedule out in one episode (:class:`Injectors`), and checking it when
the scenario loads (:func:`target_problem`). What each fault does is its kind's class
(:class:`~mixedautonomy_env.faults.base.FaultKind`), looked up in the registry."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import FaultSpec, ScenarioConfig
from mixedautonomy_env.faults.base import (
    Commands,
    FaultContext,
    FaultKind,
    FaultScenario,
    close_match,
    fault_kind,
    fault_kinds,
    unknown_kind,
)
from mixedautonomy_env.kernel import Snapshot
from mixedautonomy_env.networks import NetworkSpec


@dataclass(frozen=True)
class Injection:
    """One injected fault as it happened: kind, start and end (s after the episode start), target."""

    kind: str
    start: float
    end: float
    target: str
    detail: str = ""


class Injectors:
    """Runs a scenario's fault schedule."""

    def __init__(self, cfg: ScenarioConfig, spec: NetworkSpec, modes: dict[str, tuple[int, int]]) -> None:
        self.specs = cfg.faults
        self._kinds = {s.kind: fault_kind(s.kind) for s in self.specs}  # an unregistered kind: KeyError now
        self.context = FaultContext(cfg, spec, modes)
        self.log: list[Injection] = []
        self._pending: list[tuple[float, FaultSpec]] = []
        self._active: list[FaultKind] = []

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's faults (which happen, and when) from ``rng``."""
        self.context.reset(rng)
        self.log, self._active = [], []
        pending = []
        for spec in self.specs:
            happens = rng.random() < spec.probability
            start = rng.uniform(*spec.start_window) if spec.start_window else spec.start
            if happens:
                pending.append((float(start), spec))
        self._pending = sorted(pending, key=lambda p: p[0])

    def next_start(self) -> float | None:
        """Episode time (s) of the next fault still to start, None if none is left."""
        return self._pending[0][0] if self._pending else None

    def plan(self, t: float, snap: Snapshot, sim) -> Commands:
        """Commands for the step that starts at episode time ``t`` (s); ``sim`` answers the rare
        queries needed to pick a target (its lane, type, speed limit)."""
        out = Commands()
        while self._pending and self._pending[0][0] <= t + 1e-9:
            _, spec = self._pending.pop(0)
            fault = self._kinds[spec.kind](spec, self.context)
            fault.start, fault.end = t, t + spec.duration
            target = fault.begin(t, snap, sim, out)
            if target is not None:  # else nothing suitable now: the fault does not happen
                fault.target = target
                self.log.append(Injection(spec.kind, t, fault.end, target, "start"))
                self._active.append(fault)
        still = []
        for fault in self._active:
            gone = fault.gone(snap)
            if t >= fault.end - 1e-9 or gone:
                fault.finish(t, snap, sim, out, gone)
                self.log.append(Injection(fault.spec.kind, fault.start, t, fault.target,
                                          "left the network" if gone else "end"))
            else:
                fault.hold(t, snap, sim, out)
                still.append(fault)
        self._active = still
        return out


def target_problem(cfg: ScenarioConfig) -> str | None:
    """Why a fault of ``cfg``'s schedule cannot work in the scenario, else None: an unregistered
    ``kind``, ``edges`` that are not non-exit edges of the network (or given to a kind that does not
    use them), or what the kind's :meth:`~mixedautonomy_env.faults.base.FaultKind.check` finds
    (a ``target`` that can match nothing, a network without what the kind needs, bad ``params``).

    The legitimate targets of the built-in kinds:

    * ``stall``, ``hard_brake``: "any", "human", "cav" (when the scenario has such vehicles) or a
      vehicle id the demand can produce (see :class:`~mixedautonomy_env.faults.vehicle.VehicleFault`).
    * ``aggressive_driver``: always a human: "any" or "human".
    * ``signal_failure``: "any", "any_light" or "tl_<i>" for one of the scenario's lights.
    * ``demand_surge``: "all", "any", an entry role ("main"; "ramp" when it has an inflow; on the grid
      "east_west" or "north_south") or an entry route.
    * ``sensor_noise``: every vehicle: "any" or "all".
    * ``lane_block``: "any" or a lane id of a non-exit edge with two or more lanes (of ``edges`` when
      given); a network without such an edge (figure eight, merge, grid: one lane) has none.
    """
    known = fault_kinds()
    for i, f in enumerate(cfg.faults):
        if f.kind not in known:
            return unknown_kind(f.kind, f"faults[{i}].kind")
    scenario = FaultScenario(cfg)
    users = [k for k in known if fault_kind(k).uses_edges]
    for i, f in enumerate(cfg.faults):
        kind = fault_kind(f.kind)
        wrong = [e for e in f.edges if e not in scenario.edge_ids]
        if wrong:
            return (f"faults[{i}] ({f.kind}): edges {wrong!r} {'is' if len(wrong) == 1 else 'are'} not a non-exit "
                    f"edge of this network{close_match(wrong[0], scenario.edge_ids)}; use some of "
                    f"{scenario.edge_ids}")
        if f.edges and not kind.uses_edges:
            names = " and ".join([", ".join(users[:-1]), users[-1]]) if len(users) > 1 else "".join(users) or "no kind"
            return f"faults[{i}] ({f.kind}): edges applies to {names} only"
        problem = kind.check(f, scenario)
        if problem:
            return f"faults[{i}] ({f.kind}): {problem}"
    return None
