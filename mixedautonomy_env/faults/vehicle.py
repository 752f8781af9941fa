"""The base of faults that strike one vehicle (stall, hard_brake, aggressive_driver): the target is
picked among the vehicles present when the fault starts, agents may not command it while the fault
lasts, and the fault ends early when it leaves the network."""

from __future__ import annotations

import re
from typing import ClassVar

from mixedautonomy_env.config import FaultSpec
from mixedautonomy_env.faults.base import Commands, FaultKind, FaultScenario, close_match
from mixedautonomy_env.kernel import Command, Snapshot

_VEHICLE_ID = re.compile(r"^(?P<prefix>[A-Za-z0-9_]+)\.(?P<n>0|[1-9][0-9]*)$")  # "<flow or init>.<n>"


class VehicleFault(FaultKind):
    """A fault on one vehicle. Subclasses implement :meth:`strike` (the start commands; return the
    restore commands); ``rules`` are the target rules a fault may give, ``by_id`` whether a vehicle id
    may be given too.

    Legitimate targets: a rule of ``rules`` when the scenario has such vehicles, or (``by_id``) a
    vehicle id the demand can produce: ``human_init.<k>`` / ``cav_init.<k>`` (placed at reset),
    ``<flow>.<n>`` of an inflow (e.g. ``human_main.3``, ``cav_main.0``, ``human_ramp.1``,
    ``human_route_bot0_0.2``; n below the flow's vehicle count) and the ids of vehicles other faults
    insert (``human_surge.<n>`` / ``cav_surge.<n>`` of a demand_surge). Agent names (``cav_0``) are
    not vehicle ids.
    """

    uses_edges = True
    rules: ClassVar[tuple[str, ...]] = ("any", "human", "cav")
    by_id: ClassVar[bool] = True

    def __init__(self, spec: FaultSpec, ctx) -> None:
        super().__init__(spec, ctx)
        self.restore: list[Command] = []

    def pick(self, snap: Snapshot, sim) -> str | None:
        """The struck vehicle: a random one of the target rule on the fault's edges, or None."""
        return self.ctx.pick_vehicle(self.spec.target, snap, sim, None, self.spec.edges)

    def strike(self, vid: str, t: float, snap: Snapshot, sim, out: Commands) -> list[Command]:
        raise NotImplementedError

    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        vid = self.pick(snap, sim)
        if vid is None:
            return None  # no suitable vehicle now: the fault does not happen
        self.restore = self.strike(vid, t, snap, sim, out)
        out.blocked.add(vid)
        return vid

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        out.blocked.add(self.target)

    def finish(self, t: float, snap: Snapshot, sim, out: Commands, gone: bool) -> None:
        if not gone:
            out.calls += self.restore

    def gone(self, snap: Snapshot) -> bool:
        return self.target not in snap.ids

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        t, vehicles = spec.target, scenario.vehicles
        if t in cls.rules:
            return f"target {t!r} matches no vehicle: this scenario has no {t} vehicles" if not vehicles[t] else None
        if cls.by_id and _known_vehicle(t, vehicles):
            return None
        names = ", ".join(repr(r) for r in cls.rules)
        ids = f" or a vehicle id such as {_examples(vehicles)}" if cls.by_id else ""
        hint = " (agent names are not vehicle ids)" if re.fullmatch(r"(cav|tl)_\d+", t) else ""
        return f"target {t!r} matches no vehicle{hint}{close_match(t, cls.rules)}; use {names}{ids}"


def _known_vehicle(target: str, vehicles: dict) -> bool:
    if target in vehicles["initial"]:
        return True
    m = _VEHICLE_ID.match(target)
    if not m:
        return False
    prefix, n = m["prefix"], int(m["n"])
    if prefix in vehicles["flows"]:
        return n < vehicles["flows"][prefix][1]
    return prefix in vehicles["added"]


def _examples(vehicles: dict) -> str:
    out = list(vehicles["initial"])[:1] + [f"{flow}.0" for flow in list(vehicles["flows"])[:2]]
    return ", ".join(out) or "human_init.0"
