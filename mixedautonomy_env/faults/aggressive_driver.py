"""``aggressive_driver``: a human drives at ``speed_factor`` x the speed limit with SUMO's safety
checks off (speed mode 0): it ignores safe gaps and can crash. The target is always a human ("any"
or "human")."""

from __future__ import annotations

from mixedautonomy_env.faults.base import Commands, register_fault
from mixedautonomy_env.faults.vehicle import VehicleFault
from mixedautonomy_env.kernel import Command, SetSpeed, SetSpeedMode, Snapshot

AGGRESSIVE_SPEED_MODE = 0  # SUMO: no safe-speed, acceleration, deceleration or right-of-way checks


@register_fault("aggressive_driver")
class AggressiveDriver(VehicleFault):
    rules = ("any", "human")
    by_id = False

    def pick(self, snap: Snapshot, sim) -> str | None:
        return self.ctx.pick_vehicle("human", snap, sim, None, self.spec.edges)

    def strike(self, vid: str, t: float, snap: Snapshot, sim, out: Commands) -> list[Command]:
        speed_mode = self.ctx.modes.get(sim.vehicle_type(vid), (31, 0))[0]
        limit = sim.allowed_speed(vid)
        out.calls += [SetSpeedMode(vid, AGGRESSIVE_SPEED_MODE), SetSpeed(vid, limit * self.spec.speed_factor)]
        return [SetSpeed(vid, -1.0), SetSpeedMode(vid, speed_mode)]
