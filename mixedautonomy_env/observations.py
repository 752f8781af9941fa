"""Observations and centralized states, as pure functions of a :class:`Snapshot`.

Every CAV agent, in every family, sees the same 9 values and every light the same 11, all scaled to
[0, 1] with constants shared by all scenarios, so one policy can run on any variant:

CAV (``CAV_FEATURES``): own speed, leader speed, leader gap, follower speed, follower gap, speed limit,
distance to the end of the lane (the next junction, merge or lane drop), lane position across the
road (0 = rightmost), present. An empty slot is all zeros.

Light (``LIGHT_FEATURES``): green direction (0 north-south, 1 east-west; during yellow the coming
one), seconds in the current state, yellow flag, then halting vehicles and mean speed on the west,
south, east and north approaches.

``state()`` follows Flow's centralized layout per family (see the ``*_state`` functions).

These two layouts are the registered observations named "default"; a scenario can pick another
registered one per agent kind (``observation={"cav": ..., "light": ...}``, see
:func:`register_observation`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium
import numpy as np

from mixedautonomy_env.kernel import LOOKAHEAD, NetworkInfo, Snapshot
from mixedautonomy_env.lights import LightController

CAV_FEATURES = ("speed", "leader_speed", "leader_gap", "follower_speed", "follower_gap",
                "speed_limit", "dist_to_junction", "lane", "present")
LIGHT_FEATURES = ("direction", "time_in_state", "yellow", "queue_w", "queue_s", "queue_e", "queue_n",
                  "speed_w", "speed_s", "speed_e", "speed_n")

SPEED_SCALE = 35.0  # m/s, the largest speed limit of any scenario
GAP_SCALE = LOOKAHEAD  # m
DIST_SCALE = 500.0  # m
TIME_SCALE = 60.0  # s
QUEUE_SCALE = 40.0  # vehicles


@dataclass(frozen=True)
class LaneTable:
    """Per-lane observation constants, read once per network: ``values[index[lane]]`` is the lane's
    (speed limit / SPEED_SCALE, length in m, lane position across the road in 0..1)."""

    index: dict[str, int]
    values: np.ndarray  # [lanes, 3] float64

    def __getitem__(self, lane: str) -> tuple[float, float, float]:
        return tuple(self.values[self.index[lane]].tolist())


def lane_features(net: NetworkInfo) -> LaneTable:
    """Per lane: speed limit (scaled), length (m) and lane position across the road (0..1)."""
    rows = [(info.max_speed / SPEED_SCALE, info.length, info.index / max(info.edge_lanes - 1, 1))
            for info in net.lanes.values()]
    return LaneTable({lane: i for i, lane in enumerate(net.lanes)}, np.array(rows, dtype=float).reshape(-1, 3))


_NEIGHBOUR_CAP = np.array([np.inf, np.inf, GAP_SCALE, np.inf, GAP_SCALE])[:, None]  # gaps capped at GAP_SCALE
_NEIGHBOUR_SCALE = np.array([SPEED_SCALE, SPEED_SCALE, GAP_SCALE, SPEED_SCALE, GAP_SCALE])[:, None]


def cav_observations(snap: Snapshot, slot_rows: np.ndarray, lanes: LaneTable) -> np.ndarray:
    """[n_slots, 9] float32 observations; ``slot_rows[i]`` is slot i's row in the snapshot's CAV
    arrays, or -1 for an empty slot (all zeros).

    Computed in float64 as a few column blocks over the used slots (one numpy call per block, not
    per feature or per CAV), then cast to float32 and clipped to [0, 1].
    """
    out = np.zeros((len(slot_rows), len(CAV_FEATURES)), dtype=np.float32)
    used = slot_rows >= 0
    rows = slot_rows[used]
    if not len(rows):
        return out
    index, cav_lane = lanes.index, snap.cav_lane
    lane = lanes.values[[index[cav_lane[r]] for r in rows.tolist()]]
    neighbours = np.array((snap.cav_speed, snap.cav_leader_speed, snap.cav_leader_gap,
                           snap.cav_follower_speed, snap.cav_follower_gap))[:, rows]
    block = np.empty((len(CAV_FEATURES), len(rows)))
    block[:5] = np.minimum(neighbours, _NEIGHBOUR_CAP) / _NEIGHBOUR_SCALE
    block[5] = lane[:, 0]
    block[6] = (lane[:, 1] - snap.cav_lane_pos[rows]) / DIST_SCALE
    block[7] = lane[:, 2]
    block[8] = 1.0
    out[used] = block.T
    return out.clip(0.0, 1.0, out=out)


def light_observations(snap: Snapshot, lights: LightController) -> np.ndarray:
    """[n_lights, 11] float32 observations."""
    n = len(lights.layout.ids)
    out = np.empty((n, len(LIGHT_FEATURES)), dtype=np.float32)
    out[:, 0] = lights.direction
    out[:, 1] = lights.timer / TIME_SCALE
    out[:, 2] = lights.yellow
    out[:, 3:7] = snap.approach_halting / QUEUE_SCALE
    out[:, 7:11] = snap.approach_speed / SPEED_SCALE
    return out.clip(0.0, 1.0, out=out)


# -- registered observation functions --------------------------------------------------------------
@dataclass(frozen=True)
class ObservationInputs:
    """What an observation function sees after an env step.

    ``snapshot``: the step's :class:`~mixedautonomy_env.kernel.Snapshot`; ``slot_rows[i]``: CAV slot
    i's row in the snapshot's CAV arrays, -1 for an empty slot; ``lanes``: the network's
    :class:`LaneTable`; ``lights``: the :class:`~mixedautonomy_env.lights.LightController` (None
    without lights); ``config``: the :class:`~mixedautonomy_env.config.ScenarioConfig`.
    """

    snapshot: Snapshot
    slot_rows: np.ndarray
    lanes: LaneTable
    lights: LightController | None
    config: object


@dataclass(frozen=True)
class ObservationKind:
    """A registered observation function for one agent kind ("cav" or "light").

    ``fn(inputs)`` returns one row per agent of that kind - [cav slots, len(features)] or
    [lights, len(features)] - with every value in [``low``, ``high``]; the env casts it to float32
    and refuses a wrong shape. The agents' observation space is Box(low, high, (len(features),)).
    """

    agent: str
    name: str
    features: tuple[str, ...]
    fn: Callable[[ObservationInputs], np.ndarray]
    low: float = 0.0
    high: float = 1.0

    def space(self) -> gymnasium.spaces.Box:
        """The observation space of one agent of this kind."""
        return gymnasium.spaces.Box(self.low, self.high, (len(self.features),), np.float32)

    def __call__(self, inputs: ObservationInputs, n: int) -> np.ndarray:
        """``fn(inputs)`` as float32, checked to be [n, len(features)]."""
        out = np.asarray(self.fn(inputs), dtype=np.float32)
        if out.shape != (n, len(self.features)):
            raise ValueError(f"observation function {self.name!r} ({self.agent}) returned shape {out.shape}, "
                             f"expected {(n, len(self.features))} (one row per {self.agent} agent, one column per "
                             "feature)")
        return out


AGENT_KINDS = ("cav", "light")
_KINDS: dict[tuple[str, str], ObservationKind] = {}


def register_observation(name: str, agent: str, features: Sequence[str], low: float = 0.0, high: float = 1.0
                         ) -> Callable[[Callable[[ObservationInputs], np.ndarray]], Callable]:
    """Decorator: register ``fn(inputs: ObservationInputs) -> array`` as the observation ``name`` of
    ``agent`` ("cav" or "light") agents, one column per name in ``features``; a scenario picks it
    with ``observation={"cav": name}`` (or ``"light"``). A name already registered for that agent
    kind is a ValueError. Example::

        @register_observation("speed_only", "cav", ["speed"])
        def speed_only(x):
            out = np.zeros((len(x.slot_rows), 1))
            used = x.slot_rows >= 0
            out[used, 0] = x.snapshot.cav_speed[x.slot_rows[used]] / SPEED_SCALE
            return out
    """
    if agent not in AGENT_KINDS:
        raise ValueError(f"agent must be one of {AGENT_KINDS}, got {agent!r}")
    features = tuple(features)
    if not isinstance(name, str) or not name or not features or not all(isinstance(f, str) for f in features):
        raise ValueError("an observation needs a non-empty name and a non-empty list of feature names")
    if not low < high:
        raise ValueError(f"low must be below high, got {low} and {high}")

    def add(fn: Callable[[ObservationInputs], np.ndarray]) -> Callable:
        if (agent, name) in _KINDS:
            raise ValueError(f"{agent} observation {name!r} is already registered; pick another name or "
                             "unregister_observation it first")
        _KINDS[agent, name] = ObservationKind(agent, name, features, fn, float(low), float(high))
        return fn

    return add


def unregister_observation(name: str, agent: str) -> None:
    """Remove ``agent``'s observation ``name`` (KeyError if it is not registered)."""
    del _KINDS[agent, name]


def observation_kinds(agent: str) -> tuple[str, ...]:
    """The observation names registered for ``agent`` ("cav" or "light"), sorted."""
    return tuple(sorted(name for kind, name in _KINDS if kind == agent))


def observation_kind(agent: str, name: str) -> ObservationKind:
    """``agent``'s registered observation ``name``; a KeyError naming the registered ones otherwise."""
    try:
        return _KINDS[agent, name]
    except KeyError:
        raise KeyError(f"{agent} observation {name!r} is not registered; registered: "
                       f"{', '.join(observation_kinds(agent))} (add one with "
                       "mixedautonomy_env.observations.register_observation)") from None


register_observation("default", "cav", CAV_FEATURES)(lambda x: cav_observations(x.snapshot, x.slot_rows, x.lanes))
register_observation("default", "light", LIGHT_FEATURES)(lambda x: light_observations(x.snapshot, x.lights))
