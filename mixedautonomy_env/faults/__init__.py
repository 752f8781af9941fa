"""Fault injection: a scenario's fault schedule, played out in one episode.

Each :class:`~mixedautonomy_env.config.FaultSpec` becomes, at reset, a concrete fault drawn from
the episode's random generator: whether it happens (``probability``), when (``start`` or a uniform
draw from ``start_window``) and, when it starts, which vehicle, lane or light it hits (``target``).
:meth:`Injectors.plan` turns active faults into simulation commands for the next step. What a fault
does is its kind: a :class:`FaultKind` subclass registered under the name that ``kind`` gives, one
module each. The built-in kinds:

* ``stall`` (:mod:`.stall`): a breakdown, modelled as SUMO models one - a stop on the vehicle's lane
  where it comes to rest braking at ``decel`` m/s^2, held until ``duration`` s after the start, then
  resumed; traffic behind changes lanes around it, and nothing is ever teleported past it;
* ``hard_brake`` (:mod:`.hard_brake`): the vehicle brakes at ``decel`` m/s^2 to a standstill and
  stands until ``duration`` s after the start;
* ``aggressive_driver`` (:mod:`.aggressive_driver`): a human drives at ``speed_factor`` x the speed
  limit with SUMO's safety checks off (speed mode 0): it ignores safe gaps and can crash;
* ``lane_block`` (:mod:`.lane_block`): an incident closes one lane of a multi-lane road for
  ``duration`` s (SUMO lane permissions): traffic moves to the other lanes;
* ``signal_failure`` (:mod:`.signal_failure`): a light is stuck on the signal it shows (no
  switching, no programme);
* ``demand_surge`` (:mod:`.demand_surge`): inflow on the target entries is multiplied by
  ``multiplier``;
* ``sensor_noise`` (:mod:`.sensor_noise`): Gaussian noise (``sigma`` m/s^2) on every vehicle's
  applied acceleration.

Agents' commands never override a faulted vehicle or light. Same seed, same faults.

A new kind is one class (and its test): subclass :class:`FaultKind`, implement ``begin`` (pick the
target, emit the start commands; None when nothing suits now), optionally ``hold`` (every step),
``finish`` (restore), ``gone`` and ``check`` (scenario-time validation), and register it::

    import mixedautonomy_env as ma
    from mixedautonomy_env import FaultKind, register_fault
    from mixedautonomy_env.kernel import SetSpeed

    @register_fault("slow_cav")
    class SlowCav(FaultKind):
        def begin(self, t, snap, sim, out):
            vid = self.ctx.pick_vehicle("cav", snap, sim)
            if vid is not None:
                out.calls.append(SetSpeed(vid, self.spec.params.get("speed", 2.0)))
            return vid

        def finish(self, t, snap, sim, out, gone):
            if not gone:
                out.calls.append(SetSpeed(self.target, -1.0))

        def gone(self, snap):
            return self.target not in snap.ids

    env = ma.parallel_env("merge_1", faults=[
        {"kind": "slow_cav", "start": 60.0, "duration": 30.0, "params": {"speed": 1.0}}])

A kind's own parameters go in the fault's ``params`` table (``spec.params``, a read-only dict).
``docs/faults.md`` has the details.
"""

from mixedautonomy_env.faults import (  # noqa: F401  (the built-in kinds register themselves on import)
    aggressive_driver,
    demand_surge,
    hard_brake,
    lane_block,
    sensor_noise,
    signal_failure,
    stall,
)
from mixedautonomy_env.faults.base import (
    Commands,
    FaultContext,
    FaultKind,
    FaultScenario,
    fault_kind,
    fault_kinds,
    multi_lanes,
    register_fault,
    unregister_fault,
)
from mixedautonomy_env.faults.injectors import Injection, Injectors, target_problem
from mixedautonomy_env.faults.vehicle import VehicleFault

__all__ = [
    "Commands",
    "FaultContext",
    "FaultKind",
    "FaultScenario",
    "Injection",
    "Injectors",
    "VehicleFault",
    "fault_kind",
    "fault_kinds",
    "multi_lanes",
    "register_fault",
    "target_problem",
    "unregister_fault",
]
