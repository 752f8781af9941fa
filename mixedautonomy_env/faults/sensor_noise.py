"""``sensor_noise``: Gaussian noise (``sigma`` m/s^2) on every vehicle's applied acceleration
(CAVs and humans) for ``duration`` s. Target: "any" or "all"."""

from __future__ import annotations

from mixedautonomy_env.config import FaultSpec
from mixedautonomy_env.faults.base import Commands, FaultKind, FaultScenario, register_fault
from mixedautonomy_env.kernel import Snapshot


@register_fault("sensor_noise")
class SensorNoise(FaultKind):
    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        self.hold(t, snap, sim, out)
        return "all vehicles"

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        out.noise_sigma = max(out.noise_sigma, self.spec.sigma)

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        if spec.target not in ("any", "all"):
            return f"target {spec.target!r}: sensor noise acts on every vehicle; use 'any' or 'all'"
        return None
