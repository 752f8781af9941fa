"""Parsing and checking the agents' actions (the env's input boundary).

:class:`ActionParser` turns a PettingZoo action dict into what one env step applies: accelerations
(m/s^2) per CAV vehicle id and one integer per light. Names must be exactly the env's agent names;
wrong shapes or dtypes, NaN/inf and unknown agents raise ``ValueError``/``TypeError`` naming the
agent, before anything is applied.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

_INTS = (int, np.int64, np.int32)
_UNKNOWN = (None, -1)
_LIGHT_MEANING = {2: "0 (keep) or 1 (switch)", 3: "0 (follow the programme), 1 (extend green) or 2 (end green)"}


class ActionParser:
    """The action contract of one env: its agent names, CAV bounds and light action count.

    ``residual``: CAV actions are residuals, where exactly 0.0 means "no command" (the CAV is left
    out of the result); otherwise every present CAV's value is kept. Values beyond
    [-max_decel, max_accel] are clipped to the bounds.
    """

    def __init__(self, agents: Sequence[str], n_cav: int, bounds: tuple[float, float], n_light: int,
                 residual: bool) -> None:
        self.agents = list(agents)
        self._index = {a: (i < n_cav, i if i < n_cav else i - n_cav) for i, a in enumerate(self.agents)}
        self._n_tl = len(self.agents) - n_cav
        self._lo, self._hi = bounds
        self.n_light = n_light
        self._residual = residual

    def parse(self, actions: Mapping[str, Any], slots: Sequence[str | None]) -> tuple[dict[str, float], np.ndarray]:
        """(vehicle id -> acceleration m/s^2, light actions [n_lights] int64); ``slots[i]`` is the
        vehicle in CAV slot i (None: empty, its action is ignored)."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict of agent -> action, got {type(actions).__name__}")
        accel: dict[str, float] = {}
        light = np.zeros(self._n_tl, dtype=np.int64)
        lo, hi, n_light, index = self._lo, self._hi, self.n_light, self._index
        for agent, action in actions.items():
            cav, i = index.get(agent, _UNKNOWN)
            if cav:
                if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
                    a = float(action[0])  # fast path for the common case
                    if not math.isfinite(a):
                        raise ValueError(f"action for {agent} is {a}; accelerations must be finite (m/s^2)")
                else:
                    a = accel_value(agent, action)
                if slots[i] is not None and (a != 0.0 or not self._residual):  # residual 0: no command
                    accel[slots[i]] = min(max(a, lo), hi)
            elif cav is False:
                ok = type(action) in _INTS and 0 <= action < n_light
                light[i] = action if ok else light_value(agent, action, n_light)
            else:
                raise ValueError(f"action for unknown agent {agent!r}; this scenario's agents are "
                                 f"{agent_range(self.agents)}")
        return accel, light


def agent_range(agents: Sequence[str]) -> str:
    """A short description of agent names: "cav_0..cav_12, tl_0..tl_8"."""
    kinds: dict[str, int] = {}
    for a in agents:
        kind = a.split("_")[0]
        kinds[kind] = kinds.get(kind, 0) + 1
    return ", ".join(f"{k}_0..{k}_{n - 1}" for k, n in kinds.items()) or "none"


def accel_value(agent: str, action: Any) -> float:
    """One finite acceleration (m/s^2) from a CAV action of shape (1,) or a scalar."""
    if isinstance(action, np.ndarray):
        if action.shape not in ((1,), ()):
            raise ValueError(f"action for {agent} must have shape (1,), got {action.shape}")
        if action.dtype.kind not in "fiu":
            raise TypeError(f"action for {agent} must be a real number array, got dtype {action.dtype}")
        value = float(action.reshape(-1)[0])
    elif isinstance(action, (int, float, np.floating, np.integer)) and not isinstance(action, (bool, np.bool_)):
        value = float(action)
    elif isinstance(action, (list, tuple)) and len(action) == 1:
        return accel_value(agent, np.asarray(action))
    else:
        raise TypeError(
            f"action for {agent} must be a float array of shape (1,), got {type(action).__name__} {action!r}")
    if not math.isfinite(value):
        raise ValueError(f"action for {agent} is {value}; accelerations must be finite numbers (m/s^2)")
    return value


def light_value(agent: str, action: Any, n: int) -> int:
    """A light action 0..n-1 from an integer, or an integer array of shape () or (1,)."""
    if isinstance(action, np.ndarray):
        if action.shape not in ((), (1,)) or action.dtype.kind not in "iu":
            raise TypeError(f"action for {agent} must be an integer {_LIGHT_MEANING[n]}, got array "
                            f"{action.dtype} {action.shape}")
        action = action.reshape(-1)[0]
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        raise TypeError(f"action for {agent} must be an integer {_LIGHT_MEANING[n]}, got {action!r}")
    if not 0 <= action < n:
        raise ValueError(f"action for {agent} must be {_LIGHT_MEANING[n]}, got {action}")
    return int(action)
