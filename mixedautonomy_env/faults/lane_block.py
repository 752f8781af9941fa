"""``lane_block``: an incident closes one lane of a multi-lane road for ``duration`` s (SUMO lane
permissions): traffic moves to the other lanes, and a vehicle on it at its end waits for it to
reopen. Target: "any" (a random lane of a multi-lane edge, of ``edges`` when given) or a lane id of
a non-exit edge with two or more lanes; a network without such an edge (figure eight, merge, grid:
one lane) has none."""

from __future__ import annotations

from mixedautonomy_env.config import FaultSpec
from mixedautonomy_env.faults.base import Commands, FaultKind, FaultScenario, close_match, register_fault
from mixedautonomy_env.kernel import CloseLane, OpenLane, Snapshot


@register_fault("lane_block")
class LaneBlock(FaultKind):
    uses_edges = True

    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        spec = self.spec
        if spec.target != "any":
            lane = spec.target
        else:
            pool = [lane for edge, lanes in self.ctx.lanes.items() if not spec.edges or edge in spec.edges
                    for lane in lanes]
            lane = pool[int(self.ctx.rng.integers(len(pool)))]
        out.calls.append(CloseLane(lane))
        return lane

    def finish(self, t: float, snap: Snapshot, sim, out: Commands, gone: bool) -> None:
        out.calls.append(OpenLane(self.target))

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        lanes = scenario.lanes
        pool = [lane for e, ls in lanes.items() if not spec.edges or e in spec.edges for lane in ls]
        if not pool:
            return (f"no multi-lane edge{' among edges' if spec.edges else ''} in this network to close a lane of "
                    f"(multi-lane edges: {sorted(lanes) or 'none'})")
        if spec.target != "any" and spec.target not in pool:
            return (f"target {spec.target!r} is not a lane of a multi-lane edge{close_match(spec.target, pool)}; "
                    f"use 'any' or one of {', '.join(pool[:8])}")
        return None
