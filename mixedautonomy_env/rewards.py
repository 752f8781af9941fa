"""The shared team reward, per family (paper eqs. 9-12, with Flow's constants), plus recovery terms.

Pure functions of speeds, headways, arrival and crash counts; :func:`team_reward` returns
``(reward, terms)`` where the named terms add up to the reward and go to
``infos[agent]["reward_terms"]``.

A reward kind (``reward.kind`` of a scenario) is a registered function from :class:`RewardInputs`
to its named terms; the built-ins are ``desired_velocity``, ``merge`` and ``outflow``. Your own::

    from mixedautonomy_env.rewards import register_reward

    @register_reward("slow_is_bad")
    def slow_is_bad(x):  # x: RewardInputs
        return {"mean_speed": float(x.speeds.mean()) / 30.0 if len(x.speeds) else 0.0}

    env = mixedautonomy_env.parallel_env("merge_1", reward={"kind": "slow_is_bad"})

The recovery terms (``crash_penalty``, ``twin_gap``) are added to any kind's terms by
:func:`team_reward`, as their weights say.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mixedautonomy_env.config import Reward

if TYPE_CHECKING:
    from mixedautonomy_env.kernel import Snapshot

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


@dataclass(frozen=True)
class RewardInputs:
    """What a reward kind sees in one env step (all speeds m/s, gaps m).

    ``speeds``: every vehicle in the network; ``crashed``: a collision happened this step;
    ``outflow_vph``: arrivals over the last ``cfg.outflow_window`` s, veh/h; ``entry_lanes``: lanes
    of the main entry; ``cav_speeds``/``cav_gaps``: the controlled CAVs and their leader gaps (inf
    with no leader); ``cfg``: the scenario's :class:`~mixedautonomy_env.config.Reward` table;
    ``snapshot``: the step's full :class:`~mixedautonomy_env.kernel.Snapshot` (None outside an env).
    """

    cfg: Reward
    speeds: np.ndarray
    crashed: bool
    outflow_vph: float
    entry_lanes: int
    cav_speeds: np.ndarray
    cav_gaps: np.ndarray
    snapshot: Snapshot | None = None


RewardKind = Callable[[RewardInputs], dict[str, float]]
_KINDS: dict[str, RewardKind] = {}


def register_reward(name: str) -> Callable[[RewardKind], RewardKind]:
    """Decorator: register ``fn(inputs: RewardInputs) -> {term: value}`` as reward kind ``name``
    (the reward is the sum of the terms). A name already registered is a ValueError."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a reward kind's name must be a non-empty string, got {name!r}")

    def add(fn: RewardKind) -> RewardKind:
        if name in _KINDS:
            raise ValueError(f"reward kind {name!r} is already registered ({_KINDS[name].__qualname__}); "
                             "pick another name or unregister_reward it first")
        if not callable(fn):
            raise TypeError(f"reward kind {name!r} must be callable, got {type(fn).__name__}")
        _KINDS[name] = fn
        return fn

    return add


def unregister_reward(name: str) -> None:
    """Remove reward kind ``name`` (KeyError if it is not registered)."""
    del _KINDS[name]


def reward_kinds() -> tuple[str, ...]:
    """The registered reward kinds, sorted."""
    return tuple(sorted(_KINDS))


def reward_kind(name: str) -> RewardKind:
    """The function of reward kind ``name``; a KeyError naming the registered kinds otherwise."""
    try:
        return _KINDS[name]
    except KeyError:
        raise KeyError(f"reward kind {name!r} is not registered; registered: {', '.join(reward_kinds())} "
                       "(add one with mixedautonomy_env.rewards.register_reward)") from None


@register_reward("outflow")
def _outflow(x: RewardInputs) -> dict[str, float]:
    """Eq. 9: outflow_vph / (``outflow_per_lane`` x entry lanes)."""
    return {"outflow": x.outflow_vph / (x.cfg.outflow_per_lane * x.entry_lanes)}


@register_reward("desired_velocity")
def _desired_velocity(x: RewardInputs) -> dict[str, float]:
    """Eqs. 11, 12: Flow's desired_velocity, 0 in a step with a collision when ``zero_on_crash``."""
    crashed = x.crashed and x.cfg.zero_on_crash
    return {"desired_velocity": 0.0 if crashed else desired_velocity(x.speeds, x.cfg.target_velocity)}


@register_reward("merge")
def _merge(x: RewardInputs) -> dict[str, float]:
    """Eq. 10: desired_velocity plus -``headway_weight`` x the CAVs' summed time-headway shortfall."""
    terms = _desired_velocity(x)
    terms["headway_penalty"] = -x.cfg.headway_weight * headway_penalty(x.cav_speeds, x.cav_gaps,
                                                                      x.cfg.headway_threshold)
    return terms


def team_reward(cfg: Reward, speeds: np.ndarray, crashed: bool, outflow_vph: float, entry_lanes: int,
                cav_speeds: np.ndarray, cav_gaps: np.ndarray, crashes: int | None = None,
                twin_gap: float = 0.0, snapshot: Snapshot | None = None) -> tuple[float, dict[str, float]]:
    """The reward of one env step and its named terms; the reward is the sum of the terms.

    First the terms of the reward kind ``cfg.kind`` (:func:`register_reward`); the built-ins, the
    paper's rewards:

    * ``outflow``: outflow_vph / (``outflow_per_lane`` x entry lanes) (eq. 9);
    * ``desired_velocity``: Flow's desired_velocity (eqs. 11, 12), 0 in a step with a collision when
      ``zero_on_crash``;
    * ``merge``: ``desired_velocity`` + ``headway_penalty`` = -``headway_weight`` x the CAVs' summed
      time-headway shortfall below ``headway_threshold`` (eq. 10).

    Then the recovery terms, each present only when its weight is > 0 (weight 0 gives the kind's
    reward exactly):

    * ``crash_penalty`` = -``crash_weight`` x ``crashes`` (new colliding vehicle pairs this step;
      default: 1 if ``crashed`` else 0);
    * ``twin_gap`` = -``twin_gap_weight`` x ``twin_gap``, the relative speed gap to the fault-free
      twin (:func:`relative_gap`, in [0, 1]).

    The arguments are :class:`RewardInputs`'s fields.
    """
    inputs = RewardInputs(cfg, np.asarray(speeds, dtype=float), crashed, outflow_vph, entry_lanes,
                          cav_speeds, cav_gaps, snapshot)
    terms = dict(reward_kind(cfg.kind)(inputs))
    n = int(crashed) if crashes is None else crashes
    if cfg.crash_weight > 0:
        terms["crash_penalty"] = -cfg.crash_weight * n if n else 0.0
    if cfg.twin_gap_weight > 0:
        terms["twin_gap"] = -cfg.twin_gap_weight * twin_gap if twin_gap > 0 else 0.0
    return sum(terms.values()), terms
