"""What a family owns, and the one call signature of its centralized state."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from mixedautonomy_env.config import ScenarioConfig
from mixedautonomy_env.kernel import NetworkInfo, Snapshot
from mixedautonomy_env.lights import LightController
from mixedautonomy_env.networks import NetworkSpec


@dataclass(frozen=True)
class StateInputs:
    """Everything a family's ``state()`` may read, for one call: the step's snapshot, each CAV slot's
    row in it (-1 empty), every vehicle's lane/position/speed/type (read on demand), the lights and
    the outflow over the last 10 s (veh/h)."""

    snap: Snapshot
    slot_rows: np.ndarray
    vehicles: Callable[[], dict[str, Any]]
    lights: LightController
    outflow_vph: float


class State(Protocol):
    size: int

    def __call__(self, inputs: StateInputs) -> np.ndarray: ...


class Family(Protocol):
    """One traffic family: its geometry, initial vehicles and centralized state (Flow's layout).

    Optional hooks (``families.sumo_files`` has them all; the callers look them up with ``getattr``):

    * ``build(net) -> BuiltNetwork``: the cached ``.net.xml`` built some other way than netconvert on
      :meth:`build_spec` (``families.build_network``);
    * ``demand_rows(cfg, spec) -> tuple[str, ...]``: route-file rows (routes, vehicles, trips, flows
      of the vehicle types ``human``, ``human_lc``, ``cav``) the demand adds (``demand.build_demand``;
      fault targets see their vehicle ids);
    * ``prepare(data, base) -> dict``, ``calibrate: tuple[str, ...]`` and ``derive(cfg, measured) ->
      dict``: scenario values derived from the network and measured on fault-free episodes, for the
      keys the scenario leaves out (:func:`mixedautonomy_env.calibration.complete`).
    """

    name: str
    network: type  # its geometry config dataclass (mixedautonomy_env.config)
    headline: str  # the episode metric its recovery is judged by (fault cost, study tables, learning curves)
    # its expert (mixedautonomy_env.experts.make_expert): "rule" ("max_pressure", the default, or
    # "meter") and the rule's parameters that differ from their defaults
    expert: Mapping[str, Any]

    def build_spec(self, net: Any) -> NetworkSpec:
        """The netconvert input for a geometry config."""

    def state_size(self, cfg: ScenarioConfig) -> int:
        """Length of ``state()``, from the config alone."""

    def make_state(self, cfg: ScenarioConfig, spec: NetworkSpec, info: NetworkInfo,
                   initial_ids: tuple[str, ...]) -> State:
        """The state function of one env (static data read once per network)."""

    def place(self, spec: NetworkSpec, lengths: dict[str, float], k: int, n: int) -> tuple[str, str, float]:
        """(route, edge, position in m) of the k-th of n vehicles placed at reset."""
