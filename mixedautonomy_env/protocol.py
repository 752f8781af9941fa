"""The evaluation protocol shared by ``pz-eval``, the leaderboard and the headroom benchmark.

An evaluation episode runs the scenario's default fault schedule plus the paper's sensor noise
(sigma 0.01 m/s^2) with the act-only-on-faults gate; the no-recovery reference runs the same with
``control.actions = "never"``. A policy is a callable ``policy(obs) -> actions`` (or None);
:func:`run_episode` is the one rollout loop (pz-eval, the learning curves, headroom and the
leaderboard's scoring, which asks ``policy(obs, infos)`` for the agents' ``present`` flags).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import mixedautonomy_env as ma
from mixedautonomy_env.config import config_to_dict
from mixedautonomy_env.wrappers import ActionHold

PAPER_NOISE = 0.01  # m/s^2, the paper's evaluation sensor noise

Policy = Callable[[dict], dict]


class ActionRejectedError(ValueError):
    """The env refused a policy's actions (its checks of action forms, agents and bounds); the
    message is the env's."""


def evaluation_overrides(scenario: str | ma.ScenarioConfig, noise: float = PAPER_NOISE,
                         actions: str = "on_faults") -> dict[str, Any]:
    """Env overrides of an evaluation episode of a scenario id (or config, e.g. ``env.config`` of
    :func:`~mixedautonomy_env.from_sumo`): its default faults (+ sensor noise if ``noise`` > 0,
    m/s^2) and the gate ``actions`` ("on_faults" for a controller, "never" for the no-recovery
    reference)."""
    cfg = scenario if isinstance(scenario, ma.ScenarioConfig) else ma.load_scenario(scenario)
    faults = config_to_dict(cfg)["faults"]
    if noise > 0:
        faults.append({"kind": "sensor_noise", "duration": math.inf, "sigma": noise})
    return {"faults": faults, "control": {"actions": actions}}


def run_episode(env: ma.MixedAutonomyEnv, policy: Policy | Callable[[dict, dict], dict] | None, seed: int,
                frames: list | None = None, hold: int = 1, with_infos: bool = False) -> dict[str, Any]:
    """One episode from ``reset(seed)``; returns its metrics (the env's episode summary). The policy is
    asked only while a recovery window is open (the gate would ignore its actions otherwise), and
    with ``hold`` > 1 once per ``hold`` env steps, its actions held in between
    (:class:`~mixedautonomy_env.wrappers.ActionHold`: a policy trained with that decision interval).
    ``with_infos``: the policy is called as ``policy(obs, infos)``. ``frames`` collects rgb frames
    (``render_mode="rgb_array"``), about 150 per episode."""
    stepper = ActionHold(env, hold) if hold != 1 else env
    obs, infos = stepper.reset(seed=seed)
    every, step = max(1, env.config.horizon // (150 * hold)), 0
    while env.agents:
        active = policy is not None and next(iter(infos.values()))["fault_active"]
        actions = (policy(obs, infos) if with_infos else policy(obs)) if active else {}
        try:
            obs, _, _, _, infos = stepper.step(actions)
        except (ValueError, TypeError) as exc:
            if not actions:  # no actions to blame: the env's own error
                raise
            raise ActionRejectedError(str(exc)) from exc
        if frames is not None and step % every == 0:
            frames.append(env.render())  # the header labels the window, rings mark the faults (render.py)
        step += 1
    return dict(env.last_episode)
