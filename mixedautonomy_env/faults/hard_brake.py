"""``hard_brake``: the vehicle brakes at ``decel`` m/s^2 to a standstill and stands until
``duration`` s after the start."""

from __future__ import annotations

from mixedautonomy_env.faults.base import Commands, register_fault
from mixedautonomy_env.faults.vehicle import VehicleFault
from mixedautonomy_env.kernel import BrakeTo, Command, SetSpeed, Snapshot


@register_fault("hard_brake")
class HardBrake(VehicleFault):
    hold_from: float | None = None  # when the braking vehicle has stopped (then it is held at 0)

    def strike(self, vid: str, t: float, snap: Snapshot, sim, out: Commands) -> list[Command]:
        v = float(snap.speed[snap.ids.index(vid)])
        out.calls.append(BrakeTo(vid, 0.0, max(v / self.spec.decel, self.ctx.step)))
        self.hold_from = t + v / self.spec.decel
        return [SetSpeed(vid, -1.0)]

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        super().hold(t, snap, sim, out)
        if self.hold_from is not None and t >= self.hold_from - 1e-9:  # stopped: now stand
            out.calls.append(SetSpeed(self.target, 0.0))
            self.hold_from = None
