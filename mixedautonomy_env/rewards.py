"""The shared team reward, per family (paper eqs. 9-12, with Flow's constants), plus recovery terms.

Pure functions of speeds, headways, arrival and crash counts; :func:`team_reward` returns
``(reward, terms)`` where the named terms add up to the reward and go to
``infos[agent]["reward_terms"]``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from mixedautonomy_env.config import Reward

EPS = float(np.finfo(np.float32).eps)


def desired_velocity(speeds: np.ndarray, target: float) -> float:
    """Flow's desired_velocity (eqs. 11 and 12): 1 when every vehicle drives at ``target`` m/s.

    r = max(||target * 1|| - ||v - target||, 0) / ||target * 1||, and 0 with no vehicles.
    """
    speeds = np.asarray(speeds, dtype=float)
    n = len(speeds)
    if n == 0 or (speeds < -100).any():
        return 0.0
    best = target * math.sqrt(n)
    d = speeds - target
    norm = math.sqrt(float(d.dot(d)))  # np.linalg.norm's own formula for a 1-D float array
    return max(best - norm, 0.0) / (best + EPS)


def headway_penalty(speeds: np.ndarray, gaps: np.ndarray, threshold: float) -> float:
    """Sum over CAVs with a leader and v > 0 of max(threshold - gap / v, 0), in s (eq. 10)."""
    moving = (speeds > 0) & np.isfinite(gaps)
    return float(np.maximum(threshold - gaps[moving] / speeds[moving], 0.0).sum())


class OutflowWindow:
    """Arrivals over the last ``window`` s, as veh/h (eq. 9's numerator)."""

    def __init__(self, window: float, step_length: float) -> None:
        self.steps = max(1, round(window / step_length))
        self.seconds = self.steps * step_length
        self._counts: deque[int] = deque(maxlen=self.steps)
        self._total = 0  # sum of _counts, kept as arrivals enter and leave the window

    def reset(self) -> None:
        self._counts.clear()
        self._total = 0

    def add(self, arrivals: int) -> float:
        """Record this step's arrivals; return the outflow over the window in veh/h."""
        if len(self._counts) == self.steps:
            self._total -= self._counts[0]
        self._counts.append(arrivals)
        self._total += arrivals
        return self.vph()

    def vph(self) -> float:
        """The outflow over the window in veh/h, as of the last recorded step."""
        return 3600.0 * self._total / self.seconds


def relative_gap(speed: float, twin_speed: float) -> float:
    """max(twin_speed - speed, 0) / twin_speed: how far (0..1) the network mean speed is below the
    fault-free twin's; 0 when the twin stands still (nothing to fall short of)."""
    if twin_speed <= EPS:
        return 0.0
    return max(twin_speed - speed, 0.0) / twin_speed


def team_reward(cfg: Reward, speeds: np.ndarray, crashed: bool, outflow_vph: float, entry_lanes: int,
                cav_speeds: np.ndarray, cav_gaps: np.ndarray, crashes: int | None = None,
                twin_gap: float = 0.0) -> tuple[float, dict[str, float]]:
    """The reward of one env step and its named terms; the reward is the sum of the terms.

    The family's terms (the paper's reward, ``cfg.kind``):

    * ``outflow``: outflow_vph / (``outflow_per_lane`` x entry lanes) (eq. 9);
    * ``desired_velocity``: Flow's desired_velocity (eqs. 11, 12), 0 in a step with a collision when
      ``zero_on_crash``;
    * ``merge``: ``desired_velocity`` + ``headway_penalty`` = -``headway_weight`` x the CAVs' summed
      time-headway shortfall below ``headway_threshold`` (eq. 10).

    Then the recovery terms, each present only when its weight is > 0 (weight 0 gives the paper's
    reward exactly):

    * ``crash_penalty`` = -``crash_weight`` x ``crashes`` (new colliding vehicle pairs this step;
      default: 1 if ``crashed`` else 0);
    * ``twin_gap`` = -``twin_gap_weight`` x ``twin_gap``, the relative speed gap to the fault-free
      twin (:func:`relative_gap`, in [0, 1]).

    ``speeds``: all vehicles (m/s); ``crashed``: a collision happened this step; ``outflow_vph``:
    the windowed outflow; ``cav_speeds``/``cav_gaps``: controlled CAVs and their leader gaps (m).
    """
    if cfg.kind == "outflow":
        r = outflow_vph / (cfg.outflow_per_lane * entry_lanes)
        terms = {"outflow": r}
    else:
        dv = 0.0 if (crashed and cfg.zero_on_crash) else desired_velocity(speeds, cfg.target_velocity)
        terms = {"desired_velocity": dv}
        if cfg.kind == "merge":
            terms["headway_penalty"] = -cfg.headway_weight * headway_penalty(cav_speeds, cav_gaps,
                                                                             cfg.headway_threshold)
    n = int(crashed) if crashes is None else crashes
    if cfg.crash_weight > 0:
        terms["crash_penalty"] = -cfg.crash_weight * n if n else 0.0
    if cfg.twin_gap_weight > 0:
        terms["twin_gap"] = -cfg.twin_gap_weight * twin_gap if twin_gap > 0 else 0.0
    return sum(terms.values()), terms
