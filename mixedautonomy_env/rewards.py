"""The shared team reward, per family (paper eqs. 9-12, with Flow's constants).

Pure functions of speeds, headways and arrival counts; each returns ``(reward, terms)`` where the
named terms add up to the reward and go to ``infos[agent]["reward_terms"]``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from mixedautonomy_env.config import Reward

EPS = float(np.finfo(np.float32).eps)


def desired_velocity(speeds: np.ndarray, target: float) -> float:
    """Flow's desired_velocity (eqs. 11 and 12): 1 when every vehicle drives at ``target`` m/s.

    r = max(||target * 1|| - ||v - target||, 0) / ||target * 1||, and 0 with no vehicles.
    """
    n = len(speeds)
    if n == 0 or np.any(speeds < -100):
        return 0.0
    best = target * np.sqrt(n)
    return float(max(best - np.linalg.norm(speeds - target), 0.0) / (best + EPS))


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

    def reset(self) -> None:
        self._counts.clear()

    def add(self, arrivals: int) -> float:
        """Record this step's arrivals; return the outflow over the window in veh/h."""
        self._counts.append(arrivals)
        return self.vph()

    def vph(self) -> float:
        """The outflow over the window in veh/h, as of the last recorded step."""
        return 3600.0 * sum(self._counts) / self.seconds


def team_reward(cfg: Reward, speeds: np.ndarray, crashed: bool, outflow_vph: float, entry_lanes: int,
                cav_speeds: np.ndarray, cav_gaps: np.ndarray) -> tuple[float, dict[str, float]]:
    """The reward of one env step and its named terms.

    ``speeds``: all vehicles (m/s); ``crashed``: a collision happened this step; ``outflow_vph``:
    the windowed outflow; ``cav_speeds``/``cav_gaps``: controlled CAVs and their leader gaps (m).
    """
    if cfg.kind == "outflow":
        r = outflow_vph / (cfg.outflow_per_lane * entry_lanes)
        return r, {"outflow": r}
    dv = 0.0 if (crashed and cfg.zero_on_crash) else desired_velocity(speeds, cfg.target_velocity)
    if cfg.kind == "desired_velocity":
        return dv, {"desired_velocity": dv}
    penalty = -cfg.headway_weight * headway_penalty(cav_speeds, cav_gaps, cfg.headway_threshold)
    return dv + penalty, {"desired_velocity": dv, "headway_penalty": penalty}
