"""Fault detection, every env step, as pure functions of the :class:`Snapshot`.

* ``crash``: SUMO's collisions (junction collisions included), one event per vehicle pair.
* ``slow_vehicle``: a vehicle below ``slow_speed`` for ``slow_time`` s, or for ``red_wait_limit`` s
  if it waits at a red or yellow light (its lane is an approach whose signals are all red or
  yellow; with ``light_wait = "queue"`` its own next signal is, or it queues behind a vehicle whose
  is: :meth:`~mixedautonomy_env.kernel.Kernel._queue_held`). Active while such a vehicle exists; an
  event when a vehicle first qualifies.
* ``throughput_drop``: outflow over the last ``throughput_window`` s below ``throughput_fraction``
  x the fault-free ``reference_outflow`` (veh/h). Active while below; an event at each onset.
* ``stuck_light``: a traffic light shows the same signal string for more than ``light_stuck_time``
  s, longer than any phase of its programme can last (netconvert's static programme on the grid:
  42 s green, 3 s yellow; with ``control.light_action = "programme"`` agents may stretch a green to
  ``control.max_green`` = 60 s, hence 70 s). Only lights that run their programme are watched: a
  light held by the agents (``light_action = "switch"`` under agent control) may legitimately keep
  its state, so its clock restarts while it is held. Catches a ``signal_failure`` within one cycle
  (90 s), where ``slow_vehicle`` waits ``red_wait_limit`` s at the red. Active while such a light
  exists; an event when a light first qualifies (again after it has changed state).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from mixedautonomy_env.config import Detectors as DetectorConfig
from mixedautonomy_env.kernel import NetworkInfo, Snapshot

DETECTIONS = ("crash", "slow_vehicle", "throughput_drop", "stuck_light")
_HELD_CACHE = 4096  # memoised (lane, light states) -> held entries kept at most


@dataclass(frozen=True)
class FaultEvent:
    """A detection: kind, time (s after the episode start), place (lane or "network"), vehicles."""

    kind: str
    time: float
    place: str
    vehicles: tuple[str, ...] = ()
    detail: str = ""


def red_links(info: NetworkInfo) -> dict[str, tuple[tuple[int, tuple[int, ...]], ...]]:
    """Incoming lane -> ((light index, its link indices), ...) for every light-controlled lane."""
    out: dict[str, dict[int, list[int]]] = {}
    for i, tl in enumerate(info.lights):
        for link, (lane, _) in enumerate(info.light_links[tl]):
            out.setdefault(lane, {}).setdefault(i, []).append(link)
    return {lane: tuple((i, tuple(links)) for i, links in lights.items()) for lane, lights in out.items()}


class FaultDetectors:
    """All detectors of one env; :meth:`step` returns this step's events and whether any is active."""

    def __init__(self, cfg: DetectorConfig, step_length: float, info: NetworkInfo) -> None:
        self.cfg = cfg
        self._dt = step_length
        self._red = red_links(info)
        self._lights = info.lights
        n = max(1, round(cfg.throughput_window / step_length))
        self._window: deque[int] = deque(maxlen=n)
        self._window_s = n * step_length
        self._held_cache: dict[tuple[str, str | tuple[str, ...]], bool] = {}  # (lane, its lights' states) -> held
        self.reset()

    def reset(self) -> None:
        self._slow_since: dict[str, tuple[bool, float]] = {}  # vehicle -> (waiting at a light, since)
        self._fired_slow: set[str] = set()
        self._crashed: set[frozenset[str]] = set()
        self._window.clear()
        self._window_sum = 0  # sum of _window
        self._dropping = False
        self._light_since: list[tuple[str, float]] = []  # per light: (state, episode time it was first seen)
        self._fired_lights: set[int] = set()

    def _held_by_light(self, lane: str, states: tuple[str, ...]) -> bool:
        """Whether every signal of ``lane``'s light links is red or yellow (memoised per lane and
        signal strings of its lights: a programme has a handful of states)."""
        lights = self._red.get(lane)
        if not lights:
            return False
        key = (lane, states[lights[0][0]] if len(lights) == 1 else tuple(states[i] for i, _ in lights))
        held = self._held_cache.get(key)
        if held is None:
            if len(self._held_cache) >= _HELD_CACHE:
                self._held_cache.clear()
            held = self._held_cache[key] = all(states[i][k] in "rRyYu" for i, links in lights for k in links)
        return held

    def step(self, t: float, snap: Snapshot, lights_held: bool = False) -> tuple[list[FaultEvent], bool]:
        """Events that fired in the step that ended at episode time ``t`` (s), and whether any
        detector is active now. ``lights_held``: the agents held the lights in this step (then no
        light counts as stuck)."""
        events: list[FaultEvent] = []
        active = False
        if self.cfg.crash:
            for c in snap.collisions:
                pair = frozenset((c.collider, c.victim))
                active = True
                if pair not in self._crashed:
                    self._crashed.add(pair)
                    events.append(FaultEvent("crash", t, f"{c.lane}@{c.pos:.1f}", (c.collider, c.victim), c.kind))
        active |= self._slow(t, snap, events)
        active |= self._throughput(t, snap, events)
        active |= self._stuck_lights(t, snap, events, lights_held)
        return events, active

    def _stuck_lights(self, t: float, snap: Snapshot, events: list[FaultEvent], held: bool) -> bool:
        """A light's clock starts when its state changes (or its agents let it go); the state was
        shown since the start of that step, so it has been shown ``t - since + dt`` s."""
        states = snap.light_state
        if not states:
            return False
        since = self._light_since
        if held or len(since) != len(states):
            self._light_since = [(s, t) for s in states]
            self._fired_lights.clear()
            return False
        limit, active = self.cfg.light_stuck_time, False
        for i, state in enumerate(states):
            shown, start = since[i]
            if state != shown:
                since[i] = (state, t)
                self._fired_lights.discard(i)
                continue
            shown_for = t - start + self._dt
            if shown_for > limit + 1e-9:
                active = True
                if i not in self._fired_lights:
                    self._fired_lights.add(i)
                    events.append(FaultEvent("stuck_light", t, self._lights[i], (),
                                             f"{state} shown for {shown_for:g} s > {limit:g} s"))
        return active

    def _slow(self, t: float, snap: Snapshot, events: list[FaultEvent]) -> bool:
        """Slow spells restart when a vehicle starts or stops waiting at a light."""
        cfg = self.cfg
        spells: dict[str, tuple[bool, float]] = {}
        held_lanes: dict[str, bool] = {}
        active = False
        previous, start, states = self._slow_since.get, t - self._dt, snap.light_state
        red_limit, slow_limit = cfg.red_wait_limit - 1e-9, cfg.slow_time - 1e-9
        own = snap.slow_held  # detectors.light_wait = "queue": the kernel's per-vehicle answer
        for k, (vid, lane) in enumerate(zip(snap.slow_ids, snap.slow_lanes)):
            if own:
                held = own[k]
            else:
                held = held_lanes.get(lane)
                if held is None:
                    held = held_lanes[lane] = self._held_by_light(lane, states)
            spell = previous(vid)
            since = start if spell is None or spell[0] != held else spell[1]
            spells[vid] = (held, since)
            slow_for = t - since
            if slow_for >= (red_limit if held else slow_limit):
                active = True
                if vid not in self._fired_slow:
                    self._fired_slow.add(vid)
                    where = "waiting at a light " if held else ""
                    events.append(FaultEvent("slow_vehicle", t, lane, (vid,),
                                             f"{where}below {cfg.slow_speed:g} m/s for {slow_for:g} s"))
        self._slow_since = spells
        self._fired_slow &= spells.keys()
        return active

    def _throughput(self, t: float, snap: Snapshot, events: list[FaultEvent]) -> bool:
        window, arrived = self._window, len(snap.arrived)
        if len(window) == window.maxlen:
            self._window_sum -= window[0]
        window.append(arrived)
        self._window_sum += arrived
        cfg = self.cfg
        if cfg.reference_outflow <= 0 or t < cfg.throughput_after or len(window) < window.maxlen:
            self._dropping = False
            return False
        outflow = 3600.0 * self._window_sum / self._window_s
        dropping = outflow < cfg.throughput_fraction * cfg.reference_outflow
        if dropping and not self._dropping:
            events.append(FaultEvent("throughput_drop", t, "network", (),
                                     f"outflow {outflow:.0f} veh/h < {cfg.throughput_fraction:g} x "
                                     f"{cfg.reference_outflow:g} veh/h"))
        self._dropping = dropping
        return dropping
