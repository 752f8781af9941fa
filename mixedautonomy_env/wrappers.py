"""PettingZoo wrappers around :class:`~mixedautonomy_env.env.MixedAutonomyEnv`.

``ActionHold`` holds each action for several env steps (a policy's decision interval).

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


class ActionHold(BaseParallelWrapper):
    """One ``step`` holds the given actions for up to ``every`` env steps (a decision interval of
    ``every`` x the step length): it ends early when the episode ends or when ``fault_active`` flips
    (a recovery window opens or closes), so every decision starts at the first step of a window and
    the actions of one ``step`` are either all applied (under recovery control) or all ignored.

    Rewards are the sums over the held steps; obs and infos are the last step's, with ``faults``
    (the events) of all held steps and ``reward_terms`` summed. ``every = 1`` is the env itself.
    The env's own steps, metrics and episode summary are unchanged: only how often actions change.
    """

    def __init__(self, env, every: int) -> None:
        super().__init__(env)
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ValueError(f"ActionHold(every=...) must be an integer >= 1 (env steps per decision), got {every!r}")
        self.every = every
        self.state_space = getattr(env, "state_space", None)
        self._active = False

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._active = _fault_active(infos)
        return obs, infos

    def step(self, actions):
        start, rewards, events, terms = self._active, {}, [], {}
        for _ in range(self.every):
            obs, step_rewards, terminations, truncations, infos = self.env.step(actions)
            for agent, r in step_rewards.items():
                rewards[agent] = rewards.get(agent, 0.0) + r
            first = next(iter(infos.values()), {})
            events += first.get("faults", ())
            for k, v in first.get("reward_terms", {}).items():
                terms[k] = terms.get(k, 0.0) + v
            self._active = _fault_active(infos)
            if not self.env.agents or self._active != start:
                break
        for info in infos.values():
            if "faults" in info:
                info["faults"] = tuple(events)
            if "reward_terms" in info:
                info["reward_terms"] = dict(terms)
        return obs, rewards, terminations, truncations, infos


def _fault_active(infos: dict[str, dict[str, Any]]) -> bool:
    return bool(next(iter(infos.values()), {}).get("fault_active", False))
