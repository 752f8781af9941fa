"""PettingZoo wrappers around :class:`~mixedautonomy_env.env.MixedAutonomyEnv`.

``NumericInfoWrapper`` keeps only the fixed, numeric per-agent info keys. TorchRL's
``PettingZooWrapper`` turns every info value into a tensor with the keys seen at reset, so the env's
richer infos (fault events, reward terms, the episode summary) must be left out for it::

    from torchrl.envs import PettingZooWrapper
    env = PettingZooWrapper(env=NumericInfoWrapper(parallel_env("merge_0")), return_state=True)
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.wrappers import BaseParallelWrapper

NUMERIC_INFO_KEYS = ("present", "fault_active", "under_control")


class NumericInfoWrapper(BaseParallelWrapper):
    """Per-agent infos reduced to the numeric keys ``keys`` (default: ``NUMERIC_INFO_KEYS``)."""

    def __init__(self, env, keys: tuple[str, ...] = NUMERIC_INFO_KEYS) -> None:
        super().__init__(env)
        self.keys = tuple(keys)
        self.state_space = env.state_space

    def _numeric(self, infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        return {agent: {k: info[k] for k in self.keys} for agent, info in infos.items()}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._numeric(infos)

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        return obs, rewards, terminations, truncations, self._numeric(infos)
