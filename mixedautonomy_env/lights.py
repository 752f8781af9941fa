"""Traffic-light actions: programme-relative timing (the default) or Flow's keep/switch.

A light shows green for one of two directions (0 = north-south, 1 = east-west).

``control.light_action = "programme"`` (default): the light always runs its own programme (netconvert's
static cycle); an agent may only re-time it - 0 follow the programme, 1 extend the current green,
2 end it early (after a minimum green) - so the zero action is exactly the no-recovery behaviour and
yellow is always the programme's (:func:`programme_commands`).

``control.light_action = "switch"`` (Flow's grid): agents hold the lights and give keep (0) or switch
(1); a switch sets yellow on the green links for ``yellow_time`` seconds, then green for the other
direction; a switch asked for during yellow is ignored; no all-red phase, no minimum green
(:class:`LightController.command`).

Pure state, no SUMO: the env sends the returned commands to the simulation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LightLayout:
    """Which links of each light serve the north-south direction (``vertical[i][link]``)."""

    ids: tuple[str, ...]
    vertical: tuple[tuple[bool, ...], ...]

    @classmethod
    def from_links(cls, ids: tuple[str, ...], links: dict[str, tuple[tuple[str, str], ...]],
                   approaches: dict[str, tuple[str, str, str, str]]) -> LightLayout:
        """Build from SUMO's controlled links (incoming lane per link) and the approach edges."""
        vertical = []
        for tl in ids:
            west, south, east, north = approaches[tl]
            vertical.append(tuple(lane.rsplit("_", 1)[0] in (south, north) for lane, _ in links[tl]))
        return cls(ids, tuple(vertical))

    def green(self, i: int, direction: int) -> str:
        """The signal string with ``direction`` green (0 north-south, 1 east-west), the rest red."""
        return _signal(self.vertical[i], direction, "G")

    def yellow(self, i: int, from_direction: int) -> str:
        """The signal string with ``from_direction`` yellow, the rest red."""
        return _signal(self.vertical[i], from_direction, "y")

    def parse(self, i: int, state: str) -> tuple[int, bool]:
        """(direction, yellow) of a signal string; during yellow the direction is the next green."""
        vert = self.vertical[i]
        if any(c in "Gg" for c, v in zip(state, vert) if v):
            return 0, False
        if any(c in "Gg" for c, v in zip(state, vert) if not v):
            return 1, False
        if any(c in "yY" for c, v in zip(state, vert) if v):
            return 1, True
        if any(c in "yY" for c, v in zip(state, vert) if not v):
            return 0, True
        return 0, False


@functools.lru_cache(maxsize=4096)
def _signal(vertical: tuple[bool, ...], direction: int, colour: str) -> str:
    return "".join(colour if v == (direction == 0) else "r" for v in vertical)


class LightController:
    """Tracks every light's direction, yellow flag and time in state; issues Flow's keep/switch."""

    def __init__(self, layout: LightLayout, yellow_time: float) -> None:
        self.layout = layout
        self.yellow_time = yellow_time
        n = len(layout.ids)
        self.direction = np.zeros(n, dtype=np.int64)
        self.yellow = np.zeros(n, dtype=bool)
        self.timer = np.zeros(n)  # s the current (direction, yellow) has been shown
        self._shown: tuple[str, ...] = ("",) * n  # signal strings seen last step

    def initial_states(self) -> dict[str, str]:
        """Signal strings that put every light green north-south (agent control from reset)."""
        return {tl: self.layout.green(i, 0) for i, tl in enumerate(self.layout.ids)}

    def observe(self, states: tuple[str, ...], dt: float, reset: bool = False) -> None:
        """Update from the signal strings shown during the last ``dt`` s of simulation."""
        if reset:
            self._shown = ("",) * len(states)
        self.timer += dt
        for i, (state, before) in enumerate(zip(states, self._shown)):
            if state != before:
                d, y = self.layout.parse(i, state)
                if reset or d != self.direction[i] or y != self.yellow[i]:
                    self.direction[i], self.yellow[i], self.timer[i] = d, y, dt
        self._shown = states

    def command(self, switch: np.ndarray) -> dict[str, str]:
        """Signal strings for this step: finish yellows, then start the asked-for switches.

        A light whose yellow has been shown ``yellow_time`` s turns green for its new direction; a
        green light asked to switch turns yellow. A switch asked for during yellow is ignored.
        """
        out = {}
        done = self.yellow & (self.timer >= self.yellow_time - 1e-9)
        for i in np.flatnonzero(done):
            out[self.layout.ids[i]] = self.layout.green(i, int(self.direction[i]))
        for i in np.flatnonzero(np.asarray(switch, bool) & ~self.yellow):
            out[self.layout.ids[i]] = self.layout.yellow(i, int(self.direction[i]))
        return out


# -- programme-relative actions (the default): the zero action keeps the light's own programme ------
FOLLOW, EXTEND, END_GREEN = 0, 1, 2  # light actions in ``control.light_action = "programme"``


@dataclass(frozen=True)
class PhaseCommands:
    """Changes to the programmes' timing for one env step: lights whose current green must last at
    least ``extend`` s more, and lights whose green ends now (the programme's yellow follows)."""

    extend: dict[str, float]
    end: tuple[str, ...]


def programme_commands(actions: np.ndarray, lights: LightController, skip: set[int], min_green: float,
                       max_green: float, step: float) -> PhaseCommands:
    """Timing changes asked by programme-relative light actions (``FOLLOW``/``EXTEND``/``END_GREEN``).

    ``EXTEND`` keeps the current green for this step, while it has shown less than ``max_green`` s;
    ``END_GREEN`` ends it once it has shown ``min_green`` s. Yellow, its duration and the next green
    are the programme's; during yellow every action is ignored, and so is any action for a light in
    ``skip`` (a failed light). ``FOLLOW`` changes nothing, so all-zero actions run the programme exactly.
    Times in s; ``step`` is the env step length.
    """
    acts = np.asarray(actions)
    green = ~lights.yellow
    for i in skip:
        green[i] = False
    ids = lights.layout.ids
    may_extend = green & (acts == EXTEND) & (lights.timer + step <= max_green + 1e-9)
    extend = {ids[i]: step for i in np.flatnonzero(may_extend)}
    end = tuple(ids[i] for i in np.flatnonzero(green & (acts == END_GREEN) & (lights.timer >= min_green - 1e-9)))
    return PhaseCommands(extend, end)
