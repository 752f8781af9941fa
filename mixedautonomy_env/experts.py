"""Hand-written expert recovery controllers: the references that show a scenario has headroom.

An expert is a PettingZoo policy on the agents' own observations (no privileged state, no torch):
``expert(obs) -> actions``, so it runs anywhere a learned policy runs (``pz-eval --algo expert``,
the leaderboard, ``benchmarks/headroom.py``). It speaks the default action forms - programme-relative
lights (``control.light_action = "programme"``) and residual CAV accelerations
(``control.cav_action = "residual"``) - where the zero action is the nominal behaviour, so an expert
only departs from nominal where its rule fires.

* Lights: **max-pressure** on the approaches' halting queues (Varaiya's rule with the light's own
  incoming queues as the pressure; the outgoing links are short exits or the next light's queue,
  which the observation does not show): extend the green while its direction has at least the other
  direction's queue, end it (after the minimum green) once the red direction's queue exceeds the
  green one's by ``switch_margin`` vehicles - never while its time in state reads the observation's
  cap (``STALE_S``): that is a failed light, or one released this step, whose reading would end the
  green its programme has just resumed (this cost the grid expert 0.56 of a signal failure's delay).
* CAVs: **incident-aware slow-down** - a CAV closing fast on a slow or stopped leader brakes early and
  smoothly (so the queue upstream of a stall or crash forms without hard braking or secondary
  crashes) - **queue restart**, a CAV whose leader pulls away from a standstill starts at once
  instead of at IDM's hesitant rate - and otherwise **assertive cruising**, a constant positive
  residual that closes gaps faster than IDM (the env's safety envelope bounds it).

* Bottleneck (:class:`BottleneckExpert`, chosen by :func:`expert_for` for the bottleneck family): the
  **ramp meter** across the four lanes before the first lane drop closes while the stretch after the
  drop is congested and opens once it flows (bang-bang occupancy control, a fast-updating ALINEA),
  so the queue that a stall leaves behind the last merge drains and the merges leave Flow's capacity
  drop; the CAVs keep the rules above **without** assertive cruising - incident-aware early braking
  and queue restart (Yuan et al.'s discharge-from-congestion argument). CAV-only metering (Flow's AVs
  holding the inflow, Vinitsky et al.) won back nothing at 10-15% CAVs with lane changers (held CAVs
  are passed), hence the meter (``benchmarks/meter_emulation.py``, ``docs/suite_v5.md``).

Parameters were set by hand on seeds 0-9 (never on the evaluation seeds 1000-1049); the bottleneck's
on seeds 0-19.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedautonomy_env import families
from mixedautonomy_env.lights import END_GREEN, EXTEND, FOLLOW
from mixedautonomy_env.observations import CAV_FEATURES, GAP_SCALE, LIGHT_FEATURES, QUEUE_SCALE, SPEED_SCALE, TIME_SCALE

_CAV = {name: i for i, name in enumerate(CAV_FEATURES)}
STALE_S = 59.0  # s: a light's time in state reads at most TIME_SCALE (60 s); at the cap it is stale
_TL = {name: i for i, name in enumerate(LIGHT_FEATURES)}


@dataclass(frozen=True)
class ExpertParams:
    """Rule parameters (units in the names)."""

    min_green_s: float = 8.0  # the light may not end a green earlier (expert_for: the env's control.min_green)
    switch_margin_veh: float = 5.0  # red queue - green queue (vehicles) that ends a green
    brake_closing_mps: float = 4.0  # closing speed on the leader (m/s) that starts early braking ...
    brake_time_s: float = 4.0  # ... when the leader is within this many seconds at the closing speed
    brake_mps2: float = 1.0  # residual deceleration of early braking (m/s^2)
    restart_gap_m: float = 8.0  # a stopped CAV restarts at once when its leader is this far and moving
    restart_mps2: float = 1.0  # residual acceleration of a restart (m/s^2)
    cruise_mps2: float = 1.0  # residual acceleration otherwise (m/s^2): close gaps faster than IDM would


class Expert:
    """The expert controller of one scenario: ``expert(obs)`` gives every agent's action.

    ``obs`` is the env's observation dict; the result has one action per agent in ``obs``: an int for
    lights (``FOLLOW``/``EXTEND``/``END_GREEN``) and a float32 array of shape (1,) for CAVs (residual
    m/s^2, 0 = nominal). Stateless: the same observations give the same actions.
    """

    def __init__(self, params: ExpertParams | None = None, max_accel: float = 3.0, max_decel: float = 3.0) -> None:
        self.params = params or ExpertParams()
        self._bounds = (-max_decel, max_accel)

    def __call__(self, obs: dict[str, np.ndarray]) -> dict:
        out: dict = {}
        cavs = [a for a in obs if a.startswith("cav")]
        lights = [a for a in obs if a.startswith("tl")]
        if cavs:
            accel = self.cav_residuals(np.stack([obs[a] for a in cavs]))
            out.update((a, np.array([v], np.float32)) for a, v in zip(cavs, accel))
        if lights:
            out.update(zip(lights, self.light_actions(np.stack([obs[a] for a in lights])).tolist()))
        return out

    def light_actions(self, obs: np.ndarray) -> np.ndarray:
        """[n] programme-relative actions from [n, 11] light observations (max-pressure)."""
        p = self.params
        queue = obs[:, _TL["queue_w"]:_TL["queue_n"] + 1] * QUEUE_SCALE  # W, S, E, N halting vehicles
        ns, ew = queue[:, 1] + queue[:, 3], queue[:, 0] + queue[:, 2]
        green_ns = obs[:, _TL["direction"]] < 0.5
        mine, other = np.where(green_ns, ns, ew), np.where(green_ns, ew, ns)
        shown = obs[:, _TL["time_in_state"]] * TIME_SCALE
        act = np.full(len(obs), FOLLOW, np.int64)
        act[(mine > 0) & (mine >= other)] = EXTEND
        fresh = shown < STALE_S  # a reading at the cap is a failed light, or one released this step
        act[(other > mine + p.switch_margin_veh) & (shown >= p.min_green_s) & fresh] = END_GREEN
        act[obs[:, _TL["yellow"]] > 0.5] = FOLLOW
        return act

    def cav_residuals(self, obs: np.ndarray) -> np.ndarray:
        """[n] residual accelerations (m/s^2) from [n, 9] CAV observations; 0 for empty slots."""
        p = self.params
        v = obs[:, _CAV["speed"]] * SPEED_SCALE
        v_lead = obs[:, _CAV["leader_speed"]] * SPEED_SCALE
        gap = obs[:, _CAV["leader_gap"]] * GAP_SCALE
        has_leader = obs[:, _CAV["leader_gap"]] < 1.0
        closing = v - v_lead
        out = np.full(len(obs), p.cruise_mps2)
        brake = has_leader & (closing > p.brake_closing_mps) & (gap < closing * p.brake_time_s)
        out[brake] = -p.brake_mps2
        restart = has_leader & (v < 0.5) & (v_lead > 1.0) & (gap > p.restart_gap_m)
        out[restart] = p.restart_mps2
        out[obs[:, _CAV["present"]] < 0.5] = 0.0
        return np.clip(out, *self._bounds)


@dataclass(frozen=True)
class BottleneckParams:
    """Bottleneck CAV rule parameters (units in the names); no cruising residual."""

    brake_closing_mps: float = 4.0  # closing speed on the leader (m/s) that starts early braking ...
    brake_time_s: float = 4.0  # ... when the leader is within this many seconds at the closing speed
    brake_mps2: float = 1.0  # residual deceleration of early braking (m/s^2)
    restart_gap_m: float = 8.0  # a stopped CAV restarts at once when its leader is this far and moving
    restart_mps2: float = 1.0  # residual acceleration of a restart (m/s^2)
    meter_close_mps: float = 10.0  # the meter closes while the mean speed after the first drop is below this (m/s)
    meter_open_mps: float = 15.0  # ... and opens once it is back above this (m/s)
    meter_red_s: float = 60.0  # the longest red the meter holds at a time (s)
    meter_green_s: float = 8.0  # the shortest green before it may close again (s)


class BottleneckExpert(Expert):
    """The bottleneck family's expert: the ramp meter's bang-bang rule (:meth:`light_actions`), and
    CAVs that brake early and restart at once (Yuan et al.: discharge rises with the speed inside
    congestion, so a CAV leaves a queue as soon as its leader moves), zero residual otherwise.

    The CAVs do not hold the inflow: at 10% (15% unseen) CAVs with lane-changing humans held CAVs are
    passed; holds won back nothing on bottleneck_1 and deepened the drop on the unseen variant (seeds
    0-19). The meter's thresholds were set on bottleneck_1's seeds 0-19 (share mean 0.34); on the
    unseen 6 -> 3 -> 2 geometry the same rule loses (the meter's released queue breaks the 6 -> 3
    merge instead; seeds 0-9), which no threshold, gap or queue override tried there repaired.
    Stateless, like :class:`Expert`.
    """

    def __init__(self, params: BottleneckParams | None = None, max_accel: float = 3.0, max_decel: float = 3.0) -> None:
        self.bottleneck = params or BottleneckParams()
        b = self.bottleneck
        super().__init__(ExpertParams(brake_closing_mps=b.brake_closing_mps, brake_time_s=b.brake_time_s,
                                      brake_mps2=b.brake_mps2, restart_gap_m=b.restart_gap_m,
                                      restart_mps2=b.restart_mps2, cruise_mps2=0.0), max_accel, max_decel)

    def light_actions(self, obs: np.ndarray) -> np.ndarray:
        """[n] actions of the ramp meter(s) from [n, 11] light observations: bang-bang occupancy
        control, a fast-updating ALINEA (Papageorgiou et al. 1991; Flow's BottleneckEnv meter).

        The meter's readings (``families.bottleneck``): direction 1 = open (green), 0 = closed, and
        the mean speed on edge 4, after the first lane drop, as ``speed_e``. While that stretch is
        congested (below ``meter_close_mps``) the meter closes (``END_GREEN``, after the minimum
        green) and stays closed (``EXTEND``, up to the maximum green); once it flows again (above
        ``meter_open_mps``) the closed phase is left to end (``FOLLOW``) and the meter stays open."""
        b = self.bottleneck
        speed = obs[:, _TL["speed_e"]] * SPEED_SCALE
        is_open, shown = obs[:, _TL["direction"]] > 0.5, obs[:, _TL["time_in_state"]] * TIME_SCALE
        closed_phase = ~is_open & (obs[:, _TL["yellow"]] < 0.5)
        act = np.full(len(obs), FOLLOW, np.int64)
        act[is_open & (speed < b.meter_close_mps) & (shown >= b.meter_green_s)] = END_GREEN
        act[closed_phase & (speed < b.meter_open_mps) & (shown < b.meter_red_s)] = EXTEND
        return act


RULES = {"max_pressure": Expert, "meter": BottleneckExpert}  # a family's ``expert["rule"]`` -> its class


def make_expert(family: str, max_accel: float, max_decel: float, min_green_s: float = 8.0) -> Expert:
    """The expert of a family, as its module declares it (``Family.expert``: the rule - :class:`Expert`
    or the bottleneck's :class:`BottleneckExpert` - and its changes to :class:`ExpertParams`); action
    bounds in m/s^2, the lights' minimum green in s."""
    spec = dict(families.get(family).expert)
    rule = RULES[spec.pop("rule", "max_pressure")]
    if rule is BottleneckExpert:
        return BottleneckExpert(BottleneckParams(**spec), max_accel=max_accel, max_decel=max_decel)
    return Expert(ExpertParams(min_green_s=min_green_s, **spec), max_accel=max_accel, max_decel=max_decel)


def expert_for(env) -> Expert:
    """The expert for an env (:func:`make_expert`): its family, action bounds and lights' minimum green."""
    c = env.config.control
    return make_expert(env.config.family, c.max_accel, c.max_decel, c.min_green)
