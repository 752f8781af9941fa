"""The env as a TorchRL env: TorchRL's ``PettingZooWrapper`` with a vectorised step.

``PettingZooWrapper`` writes every agent's observation, reward, flags and infos one tensor at a
time, about 0.3 ms per agent per step - more than SUMO's own step in most scenarios. Every agent of
a mixedautonomy env lives for the whole episode, so :class:`FastPettingZooWrapper` stacks each
group once per step instead; specs, keys, reset and done handling are PettingZooWrapper's own, and
the produced tensordicts are identical (checked in the tests).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from pettingzoo.utils.wrappers import BaseParallelWrapper
from tensordict import TensorDictBase
from tensordict.nn import set_composite_lp_aggregate
from torchrl.collectors import Collector
from torchrl.envs import PettingZooWrapper, RewardSum, TransformedEnv

import mixedautonomy_env as ma
from agents.models import FEATURES
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.wrappers import ActionHold, NumericInfoWrapper


class FastPettingZooWrapper(PettingZooWrapper):
    """``PettingZooWrapper`` for parallel envs whose agents are all alive until the episode ends."""

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.parallel or self.use_mask or any(self.has_action_mask.values()):
            return super()._step(tensordict)
        actions: dict[str, Any] = {}
        for group, agents in self.group_map.items():
            group_actions = tensordict.get((group, "action")).detach().cpu().numpy()
            actions.update(zip(agents, group_actions))
        obs, rewards, terminated, truncated, infos = self._env.step(actions)
        out = self.cached_step_output_zero.clone()
        dev = self.device
        for group, agents in self.group_map.items():
            spec = self.observation_spec[group, "observation"]
            out.set((group, "observation"), torch.as_tensor(np.stack([obs[a] for a in agents]), dtype=spec.dtype,
                                                            device=dev))
            out.set((group, "reward"), torch.tensor([[rewards[a]] for a in agents], dtype=torch.float32, device=dev))
            term = torch.tensor([[terminated[a]] for a in agents], dtype=torch.bool, device=dev)
            trunc = torch.tensor([[truncated[a]] for a in agents], dtype=torch.bool, device=dev)
            out.set((group, "terminated"), term)
            out.set((group, "truncated"), trunc)
            out.set((group, "done"), term | trunc)
            info = out.get((group, "info"), None)
            if info is not None:
                for key in list(info.keys()):
                    info.set(key, torch.tensor([infos[a][key] for a in agents], dtype=info.get(key).dtype,
                                               device=dev))
        done, term, trunc = self._aggregate_done(out, use_any=self.done_on_any)
        out.set("done", done)
        out.set("terminated", term)
        out.set("truncated", trunc)
        if self.return_state:
            out.set("state", self.observation_spec["state"].encode(self.state()))
        return out


class SeedCycle(BaseParallelWrapper):
    """Resets without a seed take the next seed of ``seeds`` in turn; an explicit seed (the collector's
    ``set_seed``, one per worker) is used as given and moves the cycle to position ``seed mod len``,
    so workers walk the pool from different places. Training cycles through a fixed pool of
    episodes, so the env's per-seed caches (the fault-free twin) are hit after the first round."""

    def __init__(self, env, seeds: tuple[int, ...]) -> None:
        super().__init__(env)
        self._seeds, self._next = tuple(seeds), 0

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = self._seeds[self._next % len(self._seeds)]
            self._next += 1
        else:
            self._next = int(seed) % len(self._seeds)
        return self.env.reset(seed=seed, options=options)


def make_env(scenario: str, overrides: dict[str, Any], fast: bool = True,
             seeds: tuple[int, ...] = (), hold: int = 1) -> TransformedEnv:
    """A scenario as a TorchRL env (numeric infos, episode returns per group); with ``hold`` > 1 one
    TorchRL step is one decision held for up to ``hold`` env steps (:class:`ActionHold`).

    It also switches on tensordict's composite log-probability aggregation in the calling process:
    the controller's log-probability is one sum over all agents, and TorchRL's collector workers
    build their copy of the policy right after calling this.
    """
    set_composite_lp_aggregate(True).set()
    wrapper = FastPettingZooWrapper if fast else PettingZooWrapper
    env = ma.parallel_env(scenario, **overrides)
    check_observation_sizes(env)
    env = SeedCycle(env, seeds) if seeds else env
    base = wrapper(env=NumericInfoWrapper(ActionHold(env, hold) if hold > 1 else env), return_state=False)
    keys = [(g, "reward") for g in base.group_map]
    return TransformedEnv(base, RewardSum(in_keys=keys, out_keys=[(g, "episode_reward") for g, _ in keys]))


def check_observation_sizes(env: ma.MixedAutonomyEnv) -> None:
    """The controller's models embed :data:`agents.models.FEATURES` values per agent kind: a
    scenario whose registered observation functions give other sizes is a ConfigError saying so."""
    for agent in env.possible_agents:
        kind = "cav" if agent.startswith("cav") else "tl"
        n = env.observation_space(agent).shape[0]
        if n != FEATURES[kind]:
            obs = env.config.observation
            raise ConfigError(f"scenario {env.config.id!r}: the {kind} observation "
                              f"{obs.cav if kind == 'cav' else obs.light!r} has {n} features; the recovery "
                              f"controller's models take the default layout ({FEATURES[kind]}). Train your own "
                              "model on it, or use observation='default' with pz-train")


class SeededCollector(Collector):
    """TorchRL's single-env ``Collector`` seeded the way a worker of the local multi-process collector
    is: ``set_seed(s)`` seeds the env with ``s`` and this process's torch and numpy with ``s``, then
    resets. ``pz-train --ray`` runs one per Ray worker (``RayCollector``), so the same seeds give the
    same batches as ``--workers`` with as many local processes (tested)."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        torch.set_num_threads(1)
        out = super().set_seed(seed, static_seed=static_seed)
        torch.manual_seed(seed)
        np.random.seed(seed)
        self.reset()
        return out

    def __repr__(self) -> str:  # Ray prefixes each log line of the actor with this
        return "SeededCollector"
