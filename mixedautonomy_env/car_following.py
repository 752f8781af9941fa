"""Car following for the residual CAV commands: SUMO's IDM, the safety envelope, and the kernel's
per-substep residual command built from them.

:func:`idm_speed` is SUMO's IDM step, :func:`safe_speed` the envelope behind a leader, and
:class:`ResidualCommands` the part of :class:`~mixedautonomy_env.kernel.Kernel` that turns
:attr:`~mixedautonomy_env.commands.StepRequest.residual` into a speed command per substep (a mixin of the
kernel: it reaches libsumo only through the kernel's handle and bound getters).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mixedautonomy_env.snapshot import LOOKAHEAD


class CarFollowing(NamedTuple):
    """One vehicle type's IDM parameters (SUMO's vType attribute in brackets), for residual commands."""

    accel: float  # m/s^2, maximum acceleration [accel]
    decel: float  # m/s^2, comfortable deceleration [decel]
    emergency_decel: float  # m/s^2 [emergencyDecel]
    tau: float  # s, desired time headway [tau]
    min_gap: float  # m, standstill gap [minGap]
    delta: float = 4.0  # acceleration exponent [delta]


ENVELOPE_MARGIN = 0.5  # m, kept beyond minGap by the residual safety envelope (SUMO counts a gap below
# minGap as a collision)
IDM_STEPPING = 0.25  # s, SUMO's default idmStepping: its IDM integrates one step in round(dt / 0.25) parts
_EPS = 1e-3  # SUMO's NUMERICAL_EPS


def idm_speed(cf: CarFollowing, v: float, v0: float, dt: float, gap: float = math.inf,
              v_lead: float = 0.0) -> float:
    """SUMO's IDM speed after one step of ``dt`` s (MSCFModel_IDM::_v and finalizeSpeed), in m/s.

    ``v`` own speed, ``v0`` desired speed (the lane's allowed speed for the vehicle), ``gap`` the
    bumper-to-bumper gap to the leader (m) and ``v_lead`` its speed; ``gap`` = inf is the free road.
    a = accel * (1 - (v/v0)^delta - (s*/s)^2), s* = minGap + max(0, v*tau + v*(v - v_lead) /
    (2*sqrt(accel*decel))), integrated in round(dt / IDM_STEPPING) Euler parts (at least 1) as SUMO
    does, the gap shrinking by the closing distance of each part; braking is bounded by
    ``emergency_decel`` as in SUMO. Junctions, lights and lane ends, which SUMO's own IDM also sees,
    are not modelled.
    """
    if gap == math.inf:  # SUMO's freeSpeed: 1e6 m to a "leader" at the desired speed, no minGap
        gap, v_lead, s0 = 1e6, v0, 0.0
    else:
        s0 = cf.min_gap
    steps = max(1, int(dt / IDM_STEPPING + 0.5))
    h, two_sqrt_ab, v0 = dt / steps, 2.0 * math.sqrt(cf.accel * cf.decel), max(_EPS, v0)
    speed = v
    for _ in range(steps):
        s = max(0.0, speed * cf.tau + speed * (speed - v_lead) / two_sqrt_ab) + s0
        gap = max(_EPS, gap)
        speed = max(0.0, speed + cf.accel * (1.0 - (speed / v0) ** cf.delta - (s * s) / (gap * gap)) * h)
        gap -= max(0.0, (speed - v_lead) * h)
    return max(speed, v - cf.emergency_decel * dt, 0.0)


def safe_speed(gap: float, v_lead: float, decel: float, lead_decel: float, dt: float,
               margin: float = ENVELOPE_MARGIN) -> float:
    """The residual safety envelope: the largest next speed (m/s) from which a vehicle can still stop
    behind its leader if the leader brakes at ``lead_decel`` from now on (a Gipps/Krauss safe speed).

    ``gap`` (m) is the gap beyond the follower's minGap (what ``vehicle.getLeader`` gives), ``v_lead``
    the leader's speed (m/s), ``decel`` the follower's braking (m/s^2), ``dt`` the step (s). The
    follower drives one step at the returned speed v (reaction), then brakes at ``decel``: it covers at
    most v*dt + v^2 / (2*decel); the leader, braking in Euler steps, covers at least
    max(v_lead - lead_decel*dt, 0)^2 / (2*lead_decel). Requiring both to leave ``margin`` m:

        v = -decel*dt + sqrt((decel*dt)^2 + 2*decel*(gap - margin + max(v_lead - lead_decel*dt, 0)^2
            / (2*lead_decel)))

    and 0 where the bracket is negative. With ``lead_decel`` >= ``decel`` the gap only shrinks until
    the follower stops, so the end positions bound it all the way.
    """
    room = gap - margin + max(v_lead - lead_decel * dt, 0.0) ** 2 / (2.0 * lead_decel)
    if room <= 0.0:
        return 0.0
    bt = decel * dt
    return -bt + math.sqrt(bt * bt + 2.0 * decel * room)


class ResidualCommands:
    """The kernel's residual commands (:attr:`~mixedautonomy_env.commands.StepRequest.residual`).

    Mixed into :class:`~mixedautonomy_env.kernel.Kernel`, whose ``__init__`` and ``start`` set up the state
    (``_commanded``, ``_uncapped``, ``_predicted``, ``_conflicts``, ``_foes``) and the bound libsumo getters
    these methods use.
    """

    def _release(self, residual: dict[str, float]) -> None:
        """Give the vehicles commanded last step but not in ``residual`` their configured speed mode."""
        for vid in [v for v in self._commanded if v not in residual]:
            if vid in self._uncapped:
                self._k.vehicle.setSpeedMode(vid, self._commanded[vid][1])
            self._forget(vid)

    def _forget(self, vid: str) -> None:
        """Drop a vehicle from the residual bookkeeping (no more commands; gone, crashed or released)."""
        self._commanded.pop(vid, None)
        self._uncapped.discard(vid)
        self._predicted.pop(vid, None)

    def _command(self, residual: dict[str, float]) -> dict[str, tuple[float, CarFollowing, int]]:
        """vehicle -> (residual, IDM parameters, configured speed mode) for this step's commands."""
        out = {}
        for vid, a in residual.items():
            if vid in self._crashed:
                continue
            if vid not in self._commanded:
                vtype = self._k.vehicle.getTypeID(vid)
                self._commanded[vid] = (self._car_following_of(vtype), self._modes.get(vtype, (31, 1621))[0])
            out[vid] = (a, *self._commanded[vid])
        return out

    def _car_following_of(self, vtype: str) -> CarFollowing:
        if vtype not in self._car_following:  # not given at start: read from SUMO (delta: SUMO's default)
            t = self._k.vehicletype
            self._car_following[vtype] = CarFollowing(t.getAccel(vtype), t.getDecel(vtype), t.getEmergencyDecel(vtype),
                                                      t.getTau(vtype), t.getMinGap(vtype))
        return self._car_following[vtype]

    def _residual_speed(self, vid: str, a_res: float, cf: CarFollowing, mode: int) -> float | None:
        """The speed (m/s) to command for one substep: clip(v_idm + a_res*dt, 0, v_max), with v_idm the
        IDM speed (:func:`idm_speed`) and v_max = min(allowed speed, max(envelope, v_idm)), the envelope
        being :func:`safe_speed` behind the leader within LOOKAHEAD, which is assumed to brake at
        max(own decel, its decel): it bounds what a residual adds, never IDM itself (IDM following a
        braking leader can be below it, and SUMO drives it so without a command).

        The vehicle's safe-speed bit (1) is cleared, so that SUMO does not cap the command at its IDM
        speed, except where SUMO knows of more than the leader: there it keeps its configured mode and
        SUMO caps the command at its own safe speed, junction rules included, so a residual can only
        slow it down (a positive one gets no command, None: SUMO drives as without one, since its cap
        would drop the emergency-braking bound of its own speed). That is where

        * SUMO's own speed for the last substep (``getSpeedWithoutTraCI``) was below this IDM's for it
          (junction yielding, lane ends, stops), or
        * it is within its braking reach v^2 / (2*decel) + v*(tau + dt) + minGap m of a junction with
          foe lanes (crossings, merges, zipper lane drops, lights), or inside one: SUMO applies the
          right-of-way and red-light bits only through the safe-speed cap. Always if the configured
          mode regards right of way (8) or red lights (16); if it regards neither but foes inside the
          junction (32 not set: Flow's figure eight, mode 1) only while a foe lane there is occupied.
        """
        v, v0, dt = self._speed(vid), self._allowed(vid), self._dt
        lead, gap = self._leader(vid, LOOKAHEAD)
        if lead:
            v_lead = self._speed(lead)
            v_next = idm_speed(cf, v, v0, dt, gap + cf.min_gap, v_lead)
            v_max = min(v0, max(safe_speed(gap, v_lead, cf.decel, max(cf.decel, self._decel(lead)), dt), v_next))
        else:
            v_next, v_max = idm_speed(cf, v, v0, dt), v0
        v_cmd = min(max(v_next + a_res * dt, 0.0), v_max)
        # SUMO's own speed (at most the command's) below what this IDM and the command gave: SUMO knew more
        capped = self._without_traci(vid) < self._predicted.get(vid, math.inf) - 1e-4
        if not capped:
            lane = self._lane_id(vid)
            conflict = self._conflicts.get(lane)
            if conflict is None:
                conflict = self._conflicts[lane] = self._conflict_ahead(lane)
            ahead, foes = conflict
            capped = ahead < math.inf and (self.info.lanes[lane].length - self._lane_pos(vid) + ahead
                                           < v * v / (2.0 * cf.decel) + v * (cf.tau + dt) + cf.min_gap)
            if capped and not mode & 24:  # neither right of way nor red lights: only foes inside the junction
                capped = not mode & 32 and any(map(self._lane_count, foes))
        if capped == (vid in self._uncapped):
            if capped:
                self._uncapped.discard(vid)
                self._k.vehicle.setSpeedMode(vid, mode)
            else:
                self._uncapped.add(vid)
                self._k.vehicle.setSpeedMode(vid, mode & ~1)
        if capped and a_res > 0.0:
            self._predicted[vid] = v_next
            return None
        self._predicted[vid] = min(v_next, v_cmd)
        return v_cmd

    def _conflict_ahead(self, lane: str) -> tuple[float, tuple[str, ...]]:
        """The nearest junction lane with foes along any continuation of ``lane``: m from the end of
        ``lane`` to it (-inf if ``lane`` is one, inf if there is none within LOOKAHEAD) and its foe lanes."""
        lanes = self.info.lanes

        def foes_of(x: str) -> tuple[str, ...]:
            if x not in self._foes:
                self._foes[x] = tuple(self._k.lane.getInternalFoes(x)) if x.startswith(":") else ()
            return self._foes[x]

        if foes_of(lane):
            return -math.inf, foes_of(lane)
        best, reached, todo = (math.inf, ()), {lane: 0.0}, [lane]
        while todo:
            cur = todo.pop()
            for nxt, via in lanes[cur].links:
                node = via or nxt
                if foes_of(node):
                    best = min(best, (reached[cur], foes_of(node)))
                    continue
                d = reached[cur] + lanes[node].length
                if d < min(best[0], LOOKAHEAD, reached.get(node, math.inf)):
                    reached[node] = d
                    todo.append(node)
        return best
