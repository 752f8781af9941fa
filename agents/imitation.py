"""An imitation start: the actor learns the family's expert (behaviour cloning) before PPO begins.

PPO's exploration finds a recovery that one agent can make by a single well-timed action. It does
not find one that needs a held sequence: the bottleneck's ramp meter is worth something only when it
is closed while the stretch after the first lane drop is congested and held closed for tens of
seconds; per-step noise closes it for a step at random, which costs, so every run learned to leave
it open (``docs/learning/study_v5.md``). With ``imitation_episodes`` > 0 the trainer first runs the
family's expert (:func:`mixedautonomy_env.experts.expert_for`, on the agents' own observations) on
that many training episodes - the run's own seed pool, never a validation or evaluation seed -
records each step of a recovery window (the observations and the expert's actions), and fits the
actor to them; PPO then starts from that policy instead of from nominal.

The fit (:func:`imitate`) is supervised:

* lights: cross-entropy of the light head's logits against the expert's action, over present lights,
  class-balanced within each minibatch (each action the expert took there weighs as much in total
  as any other: the meter's expert ends a green on 0.2% of its decisions, which an unweighted fit
  never learned to do - 99.7% accurate and the meter never closed);
* CAVs: the squared error of the deterministic residual (tanh of the location times the half range,
  m/s^2) against the expert's, over present CAVs, divided by the half range squared.

The CAV head's spread and the team spread keep their initial values (their parameters get no
gradient from either loss), so PPO explores around the cloned policy as it would around nominal.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

import mixedautonomy_env as ma
from agents.models import RecoveryActor, presence
from agents.policy import observations_to_tensors
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.wrappers import ActionHold

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Demonstrations:
    """The expert's decisions inside recovery windows: ``cav`` [N, Nc, 9] and ``tl`` [N, Nt, 11]
    observations (the env's agents in order; Nc or Nt may be 0), the expert's residuals ``accel``
    [N, Nc] (m/s^2; 0 on empty CAV slots) and light actions ``light`` [N, Nt]."""

    cav: torch.Tensor
    tl: torch.Tensor
    accel: torch.Tensor
    light: torch.Tensor
    episodes: int

    def __len__(self) -> int:
        return self.cav.shape[0]


def record_expert(scenario: str, overrides: dict, seeds: Iterable[int], hold: int = 1) -> Demonstrations:
    """Run the expert of ``scenario``'s family on one episode per seed (env ``overrides``, e.g. the
    trainer's :func:`agents.train.training_overrides`) and record every decision it makes while a
    recovery window is open - the steps whose actions the env's gate applies. With ``hold`` > 1 one
    decision per ``hold`` env steps, as training holds it (:class:`ActionHold`). No window in any
    episode is a :class:`ConfigError` saying so."""
    env = ma.parallel_env(scenario, **overrides)
    expert = expert_for(env)
    n_cav = sum(a.startswith("cav") for a in env.possible_agents)
    n_tl = len(env.possible_agents) - n_cav
    stepper = ActionHold(env, hold) if hold > 1 else env
    rows: list[tuple[np.ndarray, ...]] = []
    episodes = 0
    try:
        for seed in seeds:
            obs, infos = stepper.reset(seed=int(seed))
            episodes += 1
            while env.agents:
                active = next(iter(infos.values()))["fault_active"]
                actions = expert(obs) if active else {}
                if active:
                    rows.append(_decision(obs, actions, n_cav, n_tl))
                obs, _, _, _, infos = stepper.step(actions)
    finally:
        env.close()
    if not rows:
        raise ConfigError(f"{scenario}: the expert made no decision in {episodes} episodes (no recovery window "
                          "opened); raise imitation_episodes, or set it to 0 to train without the imitation start")
    cav, tl, accel, light = (torch.from_numpy(np.stack(x)) for x in zip(*rows))
    return Demonstrations(cav.float(), tl.float(), accel, light, episodes)


def _decision(obs: dict, actions: dict, n_cav: int, n_tl: int) -> tuple[np.ndarray, ...]:
    """One decision as arrays: CAV and light observations in agent order (the policy's own
    :func:`~agents.policy.observations_to_tensors`, without its padding rows), the expert's
    residuals (0 on empty slots, as the expert gives) and light actions."""
    cav, tl = observations_to_tensors(obs, n_cav, n_tl)
    accel = np.array([float(actions[f"cav_{i}"][0]) for i in range(n_cav)], np.float32)
    light = np.array([int(actions[f"tl_{i}"]) for i in range(n_tl)], np.int64)
    return cav[0, :n_cav].numpy(), tl[0, :n_tl].numpy(), accel, light


def imitation_loss(actor: RecoveryActor, cav: torch.Tensor, tl: torch.Tensor, accel: torch.Tensor,
                   light: torch.Tensor, reach: float) -> tuple[torch.Tensor, dict[str, float]]:
    """The behaviour-cloning loss of one minibatch (module docstring) and its diagnostics:
    ``light_accuracy`` (share of present lights whose argmax is the expert's action; nan without
    lights) and ``cav_rmse`` (m/s^2, present CAVs; nan without CAVs). ``reach``: the half range of
    the CAV residual (the trainer's symmetric bound, m/s^2)."""
    loc, _, logits = actor(cav, tl)
    loss = loc.new_zeros(())
    stats = {"light_accuracy": float("nan"), "cav_rmse": float("nan")}
    lights = presence("tl", tl)
    if tl.shape[1] and lights.any():
        target = light[lights]
        counts = torch.bincount(target, minlength=logits.shape[-1]).to(logits.dtype)
        weight = counts.sum() / (counts.clamp(min=1) * (counts > 0).sum())  # each class in the minibatch alike
        loss = loss + nn.functional.cross_entropy(logits[lights], target, weight=weight)
        stats["light_accuracy"] = float((logits[lights].detach().argmax(-1) == light[lights]).float().mean())
    cavs = presence("cav", cav)
    if cav.shape[1] and cavs.any():
        err = (torch.tanh(loc[..., 0]) * reach - accel)[cavs]
        loss = loss + err.pow(2).mean() / reach ** 2
        stats["cav_rmse"] = float(err.detach().pow(2).mean().sqrt())
    return loss, stats


def imitate(actor: RecoveryActor, demos: Demonstrations, reach: float, epochs: int, lr: float,
            minibatch: int = 256, seed: int = 0) -> dict[str, float]:
    """Fit ``actor`` to ``demos`` by :func:`imitation_loss` (Adam at ``lr``, ``epochs`` passes of
    shuffled minibatches, the order drawn from ``seed``); returns the fit on all demonstrations
    after the last epoch (``light_accuracy``, ``cav_rmse``, ``loss``), ``samples`` and ``time_s``."""
    start = time.perf_counter()
    optim = torch.optim.Adam(actor.parameters(), lr=lr, eps=1e-5)
    gen = torch.Generator().manual_seed(seed)
    n = len(demos)
    for _ in range(epochs):
        for idx in torch.randperm(n, generator=gen).split(minibatch):
            loss, _ = imitation_loss(actor, demos.cav[idx], demos.tl[idx], demos.accel[idx], demos.light[idx], reach)
            optim.zero_grad()
            loss.backward()
            optim.step()
    with torch.no_grad():
        loss, stats = imitation_loss(actor, demos.cav, demos.tl, demos.accel, demos.light, reach)
    out = {**stats, "loss": float(loss), "samples": n, "episodes": demos.episodes,
           "time_s": time.perf_counter() - start}
    logger.info("imitation start: %d expert decisions from %d episodes, light accuracy %.3f, CAV rmse %.3f m/s^2",
                n, demos.episodes, out["light_accuracy"], out["cav_rmse"])
    return out
