"""A single-agent Gymnasium view of one scenario: one CAV or one traffic light learns, the rest are nominal.

For single-agent libraries (Stable-Baselines3 and the like), :class:`SingleAgentEnv` exposes one
agent of a :class:`~mixedautonomy_env.env.MixedAutonomyEnv` as a ``gymnasium.Env``::

    from mixedautonomy_env import SingleAgentEnv
    env = SingleAgentEnv("merge_1", agent="cav_0", horizon=200)   # or SingleAgentEnv("grid_0"): tl_0
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Contract (every step is one step of the parallel env, ``step_length`` s of simulated time):

* Spaces: ``observation_space`` and ``action_space`` are the parallel env's spaces of the chosen
  agent. A CAV observes 9 values in [0, 1] (float32, the last is ``present``) and acts with an
  acceleration in m/s^2, shape (1,), in [-max_decel, max_accel] (out-of-range values are clipped by
  the env); a light observes 11 values in [0, 1] and acts with ``Discrete(3)`` (0 follow the
  programme, 1 extend the green, 2 end it) or, with ``control.light_action = "switch"``,
  ``Discrete(2)`` (0 keep, 1 switch). See :mod:`mixedautonomy_env.env` for the details.
* Other agents: every ``step`` sends an action dict holding the chosen agent only, so every other
  agent is left out of it and keeps its nominal behaviour (SUMO's car following, the light's own
  programme). The chosen agent's nominal action is 0.0 for a CAV under ``control.cav_action =
  "residual"`` (the default: no command at all) and 0 for a light; with those actions the episode
  is exactly the parallel env's episode with empty action dicts.
* Reward: the chosen agent's reward from the parallel env, i.e. the shared team reward of the step
  (dimensionless, per env step; its named terms are in ``info["reward_terms"]``).
* Info: a copy of the parallel env's info of the chosen agent: ``present`` (the CAV slot holds a
  vehicle; always True for a light), ``fault_active`` (a recovery window is open),
  ``under_control`` (actions are applied this step; with ``control.actions = "on_faults"`` only
  while a window is open), ``faults`` (this step's detections), ``reward_terms`` and, on the last
  step, ``episode`` (the episode summary).
* Empty CAV slots: CAV slots are fixed and exist for the whole episode. While the chosen slot holds
  no vehicle (before its CAV enters, after it leaves, until the next CAV takes the slot) the agent
  observes the env's masked observation, all zeros (``present`` = 0, ``info["present"]`` False),
  its action is ignored and it still receives the team reward. A CAV leaving the network does
  **not** end the episode.
* Episode end: ``terminated`` is always False (the env never terminates an agent); ``truncated`` is
  True on the step that ends the parallel env's episode (at the scenario's horizon, or soon after
  recovery with ``episode.end = "after_recovery"``). Then call :meth:`reset`; stepping a finished
  episode raises ``RuntimeError``.
* Seeding: ``reset(seed=s)`` resets the parallel env with seed ``s``, so the same seed and the same
  actions give the same trajectory, and ``reset()`` without a seed continues the parallel env's own
  generator (deterministic after a seeded reset). ``np_random`` is seeded alongside for the
  Gymnasium API only; the simulation does not draw from it.

Gymnasium ids are not registered; wrap the class yourself (e.g. ``gymnasium.make`` with an entry
point) if you need them. Stable-Baselines3 recommends actions in [-1, 1]; use
``gymnasium.wrappers.RescaleAction`` for the CAVs' acceleration box if your algorithm wants that.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from mixedautonomy_env.actions import agent_range
from mixedautonomy_env.config import ScenarioConfig
from mixedautonomy_env.env import parallel_env


class SingleAgentEnv(gymnasium.Env):
    """One agent of a mixed-autonomy scenario as a ``gymnasium.Env``; every other agent is nominal.

    ``scenario`` is a scenario id (``"merge_1"``, ``"mixedautonomy/grid_0-v0"``), a
    :class:`~mixedautonomy_env.config.ScenarioConfig`, or an already built parallel env of this
    package (e.g. wrapped in :class:`~mixedautonomy_env.wrappers.ActionHold`). From an id or a config
    the parallel env is built with ``render_mode`` and ``overrides`` (validated scenario overrides such
    as ``horizon=200``); a given env is used as it is (then ``render_mode`` and ``overrides`` must be
    left out) and this adapter owns it: :meth:`close` closes it.

    ``agent`` names the learning agent, one of the scenario's ``possible_agents``
    (``cav_0..cav_{n-1}``, then ``tl_0..tl_{m-1}``); the default is the first CAV, ``cav_0``, or the
    first light, ``tl_0``, when the scenario has no CAV slots (the grid). Any other name is a
    ``ValueError`` naming the valid agents. See the module docstring for the step contract.
    """

    def __init__(self, scenario: str | ScenarioConfig | ParallelEnv, agent: str | None = None,
                 render_mode: str | None = None, **overrides: Any) -> None:
        if isinstance(scenario, ParallelEnv):
            if overrides or render_mode is not None:
                raise ValueError("SingleAgentEnv: render_mode and scenario overrides apply only when it builds the "
                                 "parallel env from a scenario id or config; pass them to parallel_env() instead")
            env, owned = scenario, False
        else:
            env, owned = parallel_env(scenario, render_mode=render_mode, **overrides), True
        agents = list(env.possible_agents)
        chosen = agents[0] if agent is None and agents else agent
        if chosen not in agents:
            if owned:
                env.close()
            name = getattr(getattr(env, "config", None), "id", None) or type(env).__name__
            if agent is None:
                raise ValueError(f"scenario {name!r} has no agents to control")
            raise ValueError(f"agent {agent!r} is not an agent of scenario {name!r}; its agents are "
                             f"{agent_range(agents)} (default {agents[0] if agents else None!r})")
        self.parallel_env = env
        self.agent: str = chosen
        self.observation_space = env.observation_space(chosen)
        self.action_space = env.action_space(chosen)
        self.render_mode = getattr(env, "render_mode", None)
        meta = getattr(env, "metadata", {}) or {}
        self.metadata = {"render_modes": list(meta.get("render_modes", [])), "render_fps": meta.get("render_fps", 10)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a parallel-env episode (``seed`` as in its ``reset``); the chosen agent's (obs, info)."""
        obs, infos = self.parallel_env.reset(seed=seed, options=options)  # validates seed first
        super().reset(seed=None if seed is None else int(seed))
        return self._obs(obs), self._info(infos)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` to the chosen agent only (the others are left out: nominal); one env step."""
        obs, rewards, terminations, truncations, infos = self.parallel_env.step({self.agent: action})
        agent = self.agent
        return (self._obs(obs), float(rewards[agent]), bool(terminations[agent]), bool(truncations[agent]),
                self._info(infos))

    def render(self) -> Any:
        """The parallel env's ``render()`` (an RGB array with ``render_mode="rgb_array"``, else None)."""
        return self.parallel_env.render()

    def close(self) -> None:
        """Close the parallel env (its SUMO simulation); safe to call twice."""
        self.parallel_env.close()

    def _obs(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.array(obs[self.agent], dtype=self.observation_space.dtype, copy=True)

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        # a copy, nested dicts included (the env shares reward_terms and the episode summary between agents)
        return {k: dict(v) if isinstance(v, dict) else v for k, v in infos[self.agent].items()}

    def __str__(self) -> str:
        name = getattr(getattr(self.parallel_env, "config", None), "id", type(self.parallel_env).__name__)
        return f"SingleAgentEnv({name!r}, agent={self.agent!r})"

    __repr__ = __str__
