"""Recovery windows, time to recovery (TTR) and number of successful recoveries (NSR).

A window opens at the first detection while none is open, remembering the mean network speed over
the ``pre_fault_window`` s before. It closes at the first step at which no detector has been active
for ``hold_time`` s and the mean network speed over the last ``speed_window`` s is back to its
reference (``recovery.reference``):

* ``"twin"`` (default): at least (1 - ``tolerance``) x the mean speed of the fault-free
  :class:`Twin` over the same seconds. The twin is the same seed run with no faults, no sensor noise
  and nominal control, so the reference follows the network's own course (an over-capacity
  bottleneck slows from 19 to 4 m/s fault-free; a fixed pre-fault level is never reached again).
* ``"pre_fault"``: at least ``speed_fraction`` x the pre-fault level.

Only the speed is compared, not the outflow: arrivals over a ``speed_window`` of 5-10 s are a
handful of vehicles (merge: ~4 per 10 s), so one vehicle more or less is a 25% change and a
tolerance test on it would close windows by chance; and speed already falls wherever a fault holds
outflow back (a queue upstream of a stall or a failed light is slow). The twin's arrivals are kept
(:attr:`Twin.arrivals`) for analyses.

TTR = close - open (s); NSR = windows closed before the horizon; windows still open at the horizon
count as unrecovered; ``window_s`` is the total time inside windows (an open window counts to the
last step).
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


@dataclass(frozen=True, eq=False)
class Twin:
    """The fault-free twin of one episode: the same seed with no faults, no sensor noise and nominal
    control (``control.actions = "never"``) on the same SUMO seed, computed in reset.

    Per env step of the episode (warm-up excluded; index k is the step that ends at (k + 1) x
    step_length s): ``speed``, the network mean speed in m/s as the env computes it (mean over the
    vehicles in the network, the previous value while it is empty), ``arrivals``, the vehicles
    that left the network in that step (outflow over any window = 3600 x arrivals / window s), and
    ``count``, the vehicles in the network after it (None: not recorded, e.g. a hand-built twin;
    the delay metrics then have no value).
    """

    speed: np.ndarray  # m/s, float64, one per env step
    arrivals: np.ndarray  # int64, one per env step
    count: np.ndarray | None = None  # int64, one per env step

    def mean_speed(self, k: int, n: int) -> float:
        """Mean of ``speed`` over the ``n`` steps ending at step ``k`` (fewer at the episode start)."""
        k = min(k, len(self.speed) - 1)
        return float(np.mean(self.speed[max(0, k - n + 1): k + 1]))


class RecoveryTracker:
    """Opens and closes recovery windows from detections and the network's mean speed."""

    def __init__(self, cfg: Recovery, step_length: float) -> None:
        self.cfg = cfg
        self._dt = step_length
        self._speeds: deque[float] = deque(maxlen=max(1, round(cfg.pre_fault_window / step_length)))
        self._recent: deque[float] = deque(maxlen=max(1, round(cfg.speed_window / step_length)))
        self.reset()

    def reset(self, twin: Twin | None = None) -> None:
        """Start an episode; ``twin`` is its fault-free twin (needed for ``reference = "twin"``; without
        one the pre-fault rule applies)."""
        self.windows: list[Window] = []
        self._speeds.clear()
        self._recent.clear()
        self._last_active = -math.inf
        self._twin = twin
        self._k = -1  # index of the last step
        self._t = 0.0  # episode time of the last step, s

    @property
    def open(self) -> bool:
        return bool(self.windows) and self.windows[-1].closed is None

    @property
    def twin(self) -> Twin | None:
        return self._twin

    def step(self, t: float, mean_speed: float, cause: str | None, active: bool) -> str | None:
        """Advance to episode time ``t`` (s), one env step. ``cause`` is the kind of a detection that
        fired this step (or None), ``active`` whether any detector is active, ``mean_speed`` the
        network mean speed (m/s). Returns "opened", "closed" or None."""
        change = None
        self._k += 1
        self._t = t
        if active or cause:
            self._last_active = t
        if not self.open and cause:
            before = float(np.mean(self._speeds)) if self._speeds else mean_speed
            self.windows.append(Window(t, None, cause, before))
            change = "opened"
        self._speeds.append(mean_speed)
        self._recent.append(mean_speed)
        if self.open and change is None and t - self._last_active >= self.cfg.hold_time - 1e-9:
            recent = float(np.mean(self._recent))
            w = self.windows[-1]
            if self.cfg.reference == "twin" and self._twin is not None:
                back = recent >= (1.0 - self.cfg.tolerance) * self._twin.mean_speed(self._k, len(self._recent))
            else:
                back = recent >= self.cfg.speed_fraction * w.pre_fault_speed
            if back:
                self.windows[-1] = Window(w.opened, t, w.cause, w.pre_fault_speed)
                change = "closed"
        return change

    def summary(self) -> dict[str, float | None]:
        """ttr_s (mean over closed windows, None if none closed), nsr, unrecovered and window_s (s
        inside windows, an open one counted to the last step)."""
        ttrs = [w.ttr for w in self.windows if w.ttr is not None]
        inside = sum((self._t if w.closed is None else w.closed) - w.opened for w in self.windows)
        return {"ttr_s": float(np.mean(ttrs)) if ttrs else None, "nsr": len(ttrs),
                "unrecovered": sum(w.closed is None for w in self.windows), "window_s": float(inside)}
