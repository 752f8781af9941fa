"""mixedautonomy_env: PettingZoo environments for self-healing mixed-autonomy traffic over SUMO.

Importing the package registers every scenario with PettingZoo as ``mixedautonomy/<id>-v0``::

    import pettingzoo, mixedautonomy_env
    env = pettingzoo.make("parallel", "mixedautonomy/grid_1-v0")
    env = mixedautonomy_env.parallel_env("merge_0", horizon=200)
    env = mixedautonomy_env.from_sumo(net_file="my.net.xml", route_file="my.rou.xml", cav_share=0.1)

This package never imports torch.
"""

from mixedautonomy_env.config import ConfigError, ScenarioConfig
from mixedautonomy_env.env import MixedAutonomyEnv, env, parallel_env
from mixedautonomy_env.faults import FaultKind, fault_kinds, register_fault
from mixedautonomy_env.observations import register_observation
from mixedautonomy_env.rewards import register_reward
from mixedautonomy_env.scenarios import (
    UnknownScenarioError,
    load_scenario,
    register_all,
    registered_id,
    scenario_ids,
)
from mixedautonomy_env.single_agent import SingleAgentEnv
from mixedautonomy_env.user_network import from_sumo, sumo_scenario

__all__ = [
    "ConfigError",
    "FaultKind",
    "MixedAutonomyEnv",
    "ScenarioConfig",
    "SingleAgentEnv",
    "UnknownScenarioError",
    "env",
    "fault_kinds",
    "from_sumo",
    "list_scenarios",
    "load_scenario",
    "parallel_env",
    "register_fault",
    "register_observation",
    "register_reward",
    "registered_id",
    "scenario_ids",
    "sumo_scenario",
]
__version__ = "0.1.0"


def list_scenarios() -> tuple[str, ...]:
    """All scenario ids (seen variants of the paper's Table 1, then the unseen ones of Table 7)."""
    return scenario_ids()


register_all()
