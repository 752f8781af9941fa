"""``signal_failure``: a light is stuck on the signal it shows (no switching, no programme) for
``duration`` s; then it goes back to its programme. Target: "any", "any_light" or "tl_<i>"."""

from __future__ import annotations

import re

from mixedautonomy_env.config import FaultSpec
from mixedautonomy_env.faults.base import Commands, FaultKind, FaultScenario, close_match, register_fault
from mixedautonomy_env.kernel import HoldSignal, Snapshot

_LIGHT_ID = re.compile(r"^tl_(0|[1-9][0-9]*)$")


@register_fault("signal_failure")
class SignalFailure(FaultKind):
    light = -1  # index of the stuck light

    def begin(self, t: float, snap: Snapshot, sim, out: Commands) -> str | None:
        rule, lights = self.spec.target, self.ctx.lights
        if rule.startswith("tl_") and rule[3:].isdigit() and int(rule[3:]) < len(lights):
            self.light = int(rule[3:])
        else:
            self.light = int(self.ctx.rng.integers(len(lights)))
        out.calls.append(HoldSignal(lights[self.light], snap.light_state[self.light]))
        out.frozen.add(self.light)
        return lights[self.light]

    def hold(self, t: float, snap: Snapshot, sim, out: Commands) -> None:
        out.frozen.add(self.light)

    def finish(self, t: float, snap: Snapshot, sim, out: Commands, gone: bool) -> None:
        out.released.add(self.light)

    @classmethod
    def check(cls, spec: FaultSpec, scenario: FaultScenario) -> str | None:
        if not scenario.config.network.has_lights:
            return "this scenario has no traffic lights"
        t, n = spec.target, len(scenario.network.lights)
        if t in ("any", "any_light") or (_LIGHT_ID.match(t) and int(t[3:]) < n):
            return None
        return f"target {t!r} matches no traffic light{close_match(t, ('any_light',))}; use 'any_light' or one of " \
               f"tl_0..tl_{n - 1}"
