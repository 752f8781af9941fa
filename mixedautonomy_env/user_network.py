"""Your own SUMO network as an environment: :func:`from_sumo` (and its config, :func:`sumo_scenario`).

::

    import mixedautonomy_env as ma
    env = ma.from_sumo(net_file="city.net.xml", route_file="city.rou.xml", cav_share=0.1)

The scenario is family ``"sumo"`` (:mod:`mixedautonomy_env.families.sumo_files`): every traffic light
of the net file is a light agent (``tl_i`` = the i-th tls id in sorted order), ``control.cav_slots`` CAV
agents drive the route file's vehicles that are CAVs, the default fault schedule suits the network
and the detector thresholds are measured on fault-free episodes the first time (cached).
docs/from_sumo.md is the tutorial.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mixedautonomy_env.config import ScenarioConfig
from mixedautonomy_env.env import MixedAutonomyEnv
from mixedautonomy_env.families import sumo_files
from mixedautonomy_env.scenarios import compose_scenario


def sumo_scenario(net_file: str | os.PathLike, route_file: str | os.PathLike, cav_share: float = 0.0,
                  scenario_id: str | None = None, **overrides: Any) -> ScenarioConfig:
    """The validated scenario config of a ``.net.xml`` and a route file (paths absolute or relative to
    the working folder), ``cav_share`` (within [0, 1]) of the route file's vehicles being CAVs.

    ``overrides`` are any scenario keys, nested or dotted as for :func:`~mixedautonomy_env.parallel_env`
    (``horizon=300``, ``faults=[]``, ``control={"cav_slots": 4}``, ``**{"detectors.slow_time": 20.0}``);
    the keys they leave out that the family derives (horizon, CAV slots, target velocity, fault
    schedule, detector thresholds) are derived. ``scenario_id``: the config's ``id`` (default
    ``sumo_<net file stem>``). Raises :class:`~mixedautonomy_env.ConfigError` naming what is wrong
    (a missing or unreadable file, a network with no edges, a route file with no vehicles, a
    ``cav_share`` outside [0, 1], any invalid override) and how to fix it."""
    variant = sumo_files.FAMILY.variant(net_file, route_file, cav_share, scenario_id)
    return compose_scenario(variant, overrides, base=Path.cwd(), source=f"from_sumo({str(net_file)!r})")


def from_sumo(net_file: str | os.PathLike, route_file: str | os.PathLike, cav_share: float = 0.0,
              render_mode: str | None = None, scenario_id: str | None = None, **overrides: Any) -> MixedAutonomyEnv:
    """A PettingZoo parallel env on your own SUMO network (:func:`sumo_scenario` for the arguments);
    ``render_mode`` None or ``"rgb_array"``. The first call on a new network, route file or config
    runs a few fault-free episodes to calibrate the detectors (cached; see
    :mod:`mixedautonomy_env.calibration`)."""
    cfg = sumo_scenario(net_file, route_file, cav_share, scenario_id, **overrides)
    return MixedAutonomyEnv(cfg, render_mode=render_mode)
