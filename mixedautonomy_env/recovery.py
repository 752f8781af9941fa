"""Recovery windows, time to recovery (TTR) and number of successful recoveries (NSR).

A window opens at the first detection while none is open, remembering the mean network speed over
the ``pre_fault_window`` s before. It closes once no detector has been active for ``hold_time`` s
and the mean speed over the last ``speed_window`` s is back to ``speed_fraction`` x that level.
TTR = close - open (s); NSR = windows closed before the horizon; windows still open at the horizon
count as unrecovered.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from mixedautonomy_env.config import Recovery


@dataclass(frozen=True)
class Window:
    """One recovery window (times in s after the episode start; ``closed`` is None while open)."""

    opened: float
    closed: float | None
    cause: str  # the kind of the detection that opened it
    pre_fault_speed: float  # m/s

    @property
    def ttr(self) -> float | None:
        return None if self.closed is None else self.closed - self.opened


class RecoveryTracker:
    """Opens and closes recovery windows from detections and the network's mean speed."""

    def __init__(self, cfg: Recovery, step_length: float) -> None:
        self.cfg = cfg
        self._speeds: deque[float] = deque(maxlen=max(1, round(cfg.pre_fault_window / step_length)))
        self._recent = max(1, round(cfg.speed_window / step_length))
        self.reset()

    def reset(self) -> None:
        self.windows: list[Window] = []
        self._speeds.clear()
        self._last_active = -math.inf

    @property
    def open(self) -> bool:
        return bool(self.windows) and self.windows[-1].closed is None

    def step(self, t: float, mean_speed: float, cause: str | None, active: bool) -> str | None:
        """Advance to episode time ``t`` (s). ``cause`` is the kind of a detection that fired this
        step (or None), ``active`` whether any detector is active. Returns "opened", "closed" or None."""
        change = None
        if active or cause:
            self._last_active = t
        if not self.open and cause:
            before = float(np.mean(self._speeds)) if self._speeds else mean_speed
            self.windows.append(Window(t, None, cause, before))
            change = "opened"
        self._speeds.append(mean_speed)
        if self.open and change is None and t - self._last_active >= self.cfg.hold_time - 1e-9:
            recent = float(np.mean(list(self._speeds)[-self._recent:]))
            w = self.windows[-1]
            if recent >= self.cfg.speed_fraction * w.pre_fault_speed:
                self.windows[-1] = Window(w.opened, t, w.cause, w.pre_fault_speed)
                change = "closed"
        return change

    def summary(self) -> dict[str, float]:
        """ttr_s (mean over closed windows, NaN if none), nsr and unrecovered."""
        ttrs = [w.ttr for w in self.windows if w.ttr is not None]
        return {"ttr_s": float(np.mean(ttrs)) if ttrs else math.nan, "nsr": len(ttrs),
                "unrecovered": sum(w.closed is None for w in self.windows)}
