"""``stall``: a breakdown, modelled as SUMO models one - a stop on the vehicle's lane where it comes
to rest braking at ``decel`` m/s^2, held until ``duration`` s after the start, then resumed. Traffic
behind sees a stopped vehicle: SUMO's lane changers move out of its lane on multi-lane roads, and the
scenario's ``sumo.time_to_teleport`` (-1, off, in every family) means no vehicle is ever teleported
past it. Only a vehicle whose stopping point lies on its current lane is picked."""

from __future__ import annotations

from mixedautonomy_env.faults.base import Commands, register_fault
from mixedautonomy_env.faults.vehicle import VehicleFault
from mixedautonomy_env.kernel import BrakeTo, Command, ResumeVehicle, Snapshot, StopVehicle


@register_fault("stall")
class Stall(VehicleFault):
    def pick(self, snap: Snapshot, sim) -> str | None:
        decel = self.spec.decel
        return self.ctx.pick_vehicle(self.spec.target, snap, sim,
                                     lambda vid: sim.stop_distance(vid, decel) is not None, self.spec.edges)

    def strike(self, vid: str, t: float, snap: Snapshot, sim, out: Commands) -> list[Command]:
        # brake at `decel` (SUMO's own approach to a stop brakes at the driver's decel) onto the stop
        decel = self.spec.decel
        v = float(snap.speed[snap.ids.index(vid)])
        out.calls += [BrakeTo(vid, 0.0, max(v / decel, self.ctx.step)),
                      StopVehicle(vid, sim.stop_distance(vid, decel), self.spec.duration)]
        return [ResumeVehicle(vid)]
