"""``demand_surge``: inflow on the target entries is multiplied by ``multiplier`` for ``duration`` s:
(multiplier - 1) x the entry's inflow is inserted as extra vehicles (``human_surge.<n>``,
``cav_surge.<n>``), keeping its mix. Target: "all", "any", an entry role ("main"; "ramp" when it has
an inflow; on the grid "east_west" or "north_south") or an entry route."""

from __future__ import annotations

from mixedautonomy_env.config import FaultSpec
from mixedautonomy_env.faults.base import Commands, FaultKind, FaultScenario, close_match, register_fault
from mixedautonomy_env.kernel import AddVehicle, Snapshot


@register_fault("demand_surge")
class DemandSurge(FaultKind):
    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        rule, entries = self.spec.target, self.ctx.entries
        if rule in ("all", "any"):
            routes = list(entries)
        else:
            routes = [r for r, role in ((r, v[0]) for r, v in entries.items()) if rule in (r, role)]
        self.owed = {route: 0.0 for route in routes}  # entry route -> fractional vehicles owed
        return rule

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        ctx, demand = self.ctx, self.ctx.config.demand
        for route, owed in self.owed.items():
            role, rate, speed = ctx.entries[route]
            owed += (self.spec.multiplier - 1.0) * rate * ctx.step / 3600.0
            while owed >= 1.0:
                owed -= 1.0
                if role == "ramp":  # the on-ramp carries humans only
                    vtype = "human"
                elif ctx.rng.random() < demand.cav_share:
                    vtype = "cav"
                else:
                    vtype = "human_lc" if ctx.rng.random() < demand.human_lane_changers else "human"
                vid = f"{'cav' if vtype == 'cav' else 'human'}_surge.{ctx.serial('surge')}"
                out.calls.append(AddVehicle(vid, route, vtype, demand.depart_lane, speed))
            self.owed[route] = owed

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        if scenario.config.network.closed:
            return "a closed network has no inflow"
        entries = scenario.entries
        if not entries:  # a user network: its demand is its route file, with no entry roles
            return "this network has no entry with an inflow (demand.inflow) to multiply"
        names = sorted({"all", "any", *entries, *(role for role, _, _ in entries.values())})
        if spec.target not in names:
            return (f"target {spec.target!r} matches no entry with an inflow{close_match(spec.target, names)}; "
                    f"use one of {', '.join(names)}")
        return None

    @classmethod
    def added_vehicles(cls, spec: FaultSpec, scenario: FaultScenario) -> dict[str, str]:
        if spec.probability <= 0 or spec.multiplier <= 1:
            return {}
        out = {"human_surge": "human"}
        if scenario.config.demand.cav_share > 0 and any(role != "ramp" for role, _, _ in scenario.entries.values()):
            out["cav_surge"] = "cav"
        return out
