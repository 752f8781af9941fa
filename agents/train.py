"""pz-train: train the recovery controller (``ppo-attn``) or its baseline (``ppo``) with TorchRL.

    pz-train --algo ppo-attn --scenario merge_1 [--frames N] [--seed S] [--workers N] [--out DIR]
             [--config FILE] [--device cpu|cuda] [--quiet] [--ray auto|HOST:PORT]

A TorchRL ``Collector`` (``--workers`` > 1: one env per process; ``--ray``: TorchRL's ``RayCollector``
with one env per Ray worker, the learner in this process, the same batches) gathers batches from the env under
its act-only-on-faults gate; GAE runs over whole trajectories; the critic is fit on every step and
the actor (``ClipPPOLoss`` without a critic, per-head entropy, KL early stopping) only on the steps
under recovery control; ``advantage = "per_agent"`` gives each agent its own value, advantage and
ratio instead (:mod:`agents.advantages`). The policy starts at nominal (``agents.config`` lists
every choice), or with ``imitation_episodes`` from a fit to the family's expert
(:mod:`agents.imitation`, written to ``imitation.json``). Each batch's row in ``log.csv`` has the
approximate KL, clip fraction, entropy per head and agent, explained variance, controlled share,
the actor's learning rate and the pre-clip gradient norms.
The run folder gets ``config.json`` (the resolved configs, gamma and lambda included), ``log.csv``
(TensorBoard events too when installed), ``checkpoints/`` (written atomically, so a crash leaves
the last one usable), ``policy.pt2`` (``torch.export``), ``curves.png`` (the logged quantities
against frames) and ``eval.jsonl`` (the final evaluation on fixed seeds).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import logging
import shutil
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import set_composite_lp_aggregate
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import mixedautonomy_env as ma
from agents.advantages import agent_log_probs, agent_value_loss, clipped_surrogate, normalize_advantage, write_agent_gae
from agents.checkpoint import CheckpointError, checkpoint_state, load_checkpoint, save_checkpoint
from agents.cli import RUN_FILES, RUN_OUTPUTS, parse_train_args
from agents.config import TrainConfig, discounts, family_defaults, family_defaults_path, load_train_config
from agents.policy import build_modules
from agents.torchrl_env import SeededCollector, make_env
from agents.validation import Validation
from mixedautonomy_env.config import ConfigError, config_to_dict
from mixedautonomy_env.scaleout import ScaleOutError, connect

logger = logging.getLogger(__name__)


def resolve_device(name: str) -> torch.device:
    """``cuda`` when asked and available (else a warning and the CPU), ``cpu`` otherwise."""
    if name.startswith("cuda"):
        if torch.cuda.is_available():
            return torch.device(name)
        logger.warning("--device %s asked for but CUDA is not available: using the CPU", name)
    return torch.device("cpu")


LOG_STATS = ("control", "actor_steps", "critic_steps", "actor_updates", "kl_stop_epoch", "kl", "clip_fraction",
             "entropy_cav", "entropy_tl", "explained_variance", "loss_objective", "loss_entropy", "loss_critic",
             "grad_norm_actor", "grad_norm_critic", "clipped_actor", "clipped_critic", "value_mean", "value_std",
             "lr")


class Batch(NamedTuple):
    """One collected batch, flat, after GAE: the actor's steps, the critic's (all) and the control share."""

    actor: TensorDictBase
    critic: TensorDictBase
    control: float


def _entropy_key(name) -> tuple[str, ...]:
    return (*name[:-1], name[-1] + "_entropy")


def head_entropy(dist, samples: int = 1) -> torch.Tensor:
    """Entropy of one head per step, summed over its present agents ([B, N] agents -> [B]): exact for
    the lights' categorical, Monte Carlo (reparameterised, ``samples`` draws) for the CAVs' TanhNormal."""
    if isinstance(dist, Categorical):
        return dist.entropy().sum(-1)
    value = dist.rsample((samples,))
    return -dist.log_prob(value).mean(0).sum(-1)


class RecoveryPPOLoss(ClipPPOLoss):
    """TorchRL's ``ClipPPOLoss`` on the actor alone, with one entropy coefficient per head.

    It is built without a critic, so it never estimates advantages itself: they must be in the
    input (GAE writes them over whole trajectories before the update; a missing ``advantage`` is an
    error, not a silent per-minibatch recomputation). The entropy is per head (``("cav",
    "action_entropy")``, ``("tl", "action_entropy")``: each the joint entropy of its present agents)
    so that ``entropy_coeff`` can be a mapping with a coefficient per head.
    """

    def _get_entropy(self, dist, adv_shape: torch.Size):
        heads = {_entropy_key(name): head_entropy(d, self.samples_mc_entropy).reshape(adv_shape)
                 for name, d in dist.dists.items()}
        return TensorDict(heads, batch_size=adv_shape).unsqueeze(-1)


def training_overrides(cfg: TrainConfig) -> dict:
    """Env overrides of training episodes: the gate, no emission totals (no metric needs them), and
    with ``episodes = "windows"`` episodes that start when the first window opens and end 20 s after
    a window closes; ``crash_weight`` (if set) replaces the family's crash weight of the reward."""
    out = {"control": {"actions": "on_faults" if cfg.act_only_on_faults else "always"},
           "sumo": {"emissions": False}}
    if cfg.crash_weight is not None:
        out["reward"] = {"crash_weight": cfg.crash_weight}
    if cfg.episodes == "windows":
        out["episode"] = {"start": "at_window", "end": "after_recovery", "margin": 20.0}
    return out


class Trainer:
    """One training run of one scenario."""

    def __init__(self, cfg: TrainConfig, scenario: str, seed: int, out: Path, workers: int = 1,
                 device: str = "cpu", quiet: bool = False, ray: str | None = None) -> None:
        set_composite_lp_aggregate(True).set()  # one joint log-probability over all agents
        warnings.filterwarnings("ignore", message="You are using a composite distribution, yet your log-prob")
        self.seed, self.out, self.workers, self.quiet, self.ray = seed, out, workers, quiet, ray
        self.device = resolve_device(device)
        self.scenario = ma.load_scenario(scenario)
        self.overrides = training_overrides(cfg)
        self.first_seed = 100_000 + 1000 * seed  # training seeds: disjoint from validation and evaluation
        self.seeds = tuple(range(self.first_seed, self.first_seed + cfg.seed_pool))
        probe = make_env(scenario, self.overrides, hold=cfg.hold)
        self.groups = tuple(probe.group_map)
        probe.close()
        # symmetric bounds (the env clips to [-max_decel, max_accel]), so that location 0 is residual 0
        reach = max(self.scenario.control.max_decel, self.scenario.control.max_accel)
        self.bounds = (-reach, reach)
        torch.manual_seed(seed)
        np.random.seed(seed)
        lights = 3 if self.scenario.control.light_action == "programme" else 2
        gamma, lmbda = discounts(cfg, self.scenario.family, self.scenario.step_length * cfg.hold)
        model = dataclasses.replace(cfg.model, light_actions=lights, team=cfg.team_spread > 0 and "cav" in self.groups)
        self.cfg = cfg = dataclasses.replace(cfg, gamma=gamma, lmbda=lmbda, model=model)
        self.per_agent = cfg.advantage == "per_agent"  # one value, advantage and ratio per agent
        self.actor, self.critic = build_modules(cfg.model, self.groups, self.bounds, init_spread=cfg.init_spread,
                                                init_follow=cfg.init_follow, team_spread=cfg.team_spread,
                                                agent_values=self.per_agent)
        self.actor.to(self.device)
        self.critic.to(self.device)
        coeffs = {"cav": cfg.entropy_cav, "tl": cfg.entropy_tl}
        self.action_keys = [(g, "action") for g in self.groups]
        self.loss = RecoveryPPOLoss(self.actor, None, clip_epsilon=cfg.clip_epsilon, functional=False,
                                    entropy_coeff={_entropy_key(k): coeffs[k[0]] for k in self.action_keys},
                                    normalize_advantage=True)
        self.loss.set_keys(sample_log_prob="sample_log_prob", advantage="advantage",
                           action=self.action_keys if len(self.action_keys) > 1 else self.action_keys[0])
        if not self.per_agent:
            self.gae = GAE(gamma=gamma, lmbda=lmbda, value_network=self.critic, average_gae=False,
                           deactivate_vmap=True)
            self.gae.set_keys(reward="team_reward", value="state_value", done="done", terminated="terminated")
        self.optim = torch.optim.Adam([{"params": list(self.actor.parameters()), "lr": cfg.lr},
                                       {"params": list(self.critic.parameters()), "lr": cfg.critic_lr}],
                                      eps=cfg.adam_eps)
        self.frames = 0

    def collector(self, batches_done: int = 0) -> Collector:
        """The batch collector of this run (local processes, or Ray actors with ``ray``), seeded; after
        ``batches_done`` batches (a resumed run) it collects the rest, seeded with ``seed + batches_done``."""
        make = functools.partial(make_env, self.scenario.id, self.overrides, seeds=self.seeds, hold=self.cfg.hold)
        per_batch = min(self.cfg.frames_per_batch, self.cfg.frames)
        total = -(-self.cfg.frames // per_batch) * per_batch - batches_done * per_batch  # whole batches
        kwargs = dict(frames_per_batch=per_batch, total_frames=total, policy_device=self.device,
                      env_device="cpu", storing_device="cpu", auto_register_policy_transforms=False)
        if self.ray is not None:
            collector = self._ray_collector(make, kwargs)
        elif self.workers > 1:
            # workers read the weights in place (TorchRL 0.15's default, chosen explicitly: it warns on
            # every run otherwise); the collector is synchronous, so they never read mid-update
            from torchrl.weight_update import SharedMemWeightSyncScheme

            collector = Collector(make, self.actor, num_collectors=self.workers, sync=True,
                                  weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=False)}, **kwargs)
        else:
            collector = Collector(make(), self.actor, **kwargs)
        collector.set_seed(self.seed + batches_done)
        return collector

    def _ray_collector(self, make, kwargs: dict[str, Any]):
        """``workers`` Ray actors, one env each (:class:`agents.torchrl_env.SeededCollector`), batches
        gathered in worker order as the local multi-process collector does; the weights go to the
        actors after every update. Ray restarts an actor that dies once (its next batch is retried)."""
        from torchrl.collectors.distributed import RayCollector

        connect(self.ray)
        if kwargs["frames_per_batch"] % self.workers:
            raise ConfigError(f"--ray: frames_per_batch ({kwargs['frames_per_batch']}) must divide by --workers "
                              f"({self.workers})")
        own = {k: kwargs.pop(k) for k in ("auto_register_policy_transforms",)}
        collector = RayCollector([make] * self.workers, self.actor, collector_class=SeededCollector,
                                 num_collectors=self.workers, sync=True, collector_kwargs=own,
                                 remote_configs={"num_cpus": 1, "max_restarts": 1, "max_task_retries": 1}, **kwargs)
        collector.update_policy_weights_()  # set up the weight sync (the actors start from these weights)
        return collector

    def run(self, resume: bool = False) -> Path:
        """Train; return the path of the final checkpoint. With ``resume``, a run folder that holds
        ``checkpoints/last.pt`` of this same run (:meth:`resume`) continues from it."""
        last = self.out / "checkpoints" / "last.pt"
        final = self.out / "checkpoints" / "final.pt"
        batch_no = self.resume() if resume and last.is_file() else 0
        batches = -(-self.cfg.frames // min(self.cfg.frames_per_batch, self.cfg.frames))
        if batch_no and (final.is_file() or batch_no >= batches):
            if not final.is_file():
                self.save(final)
            return final
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "checkpoints").mkdir(exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(self._resolved(), indent=2))
        if batch_no == 0 and self.cfg.imitation_episodes > 0:
            self.imitation_start()
        log = _Log(self.out, keep_batches=batch_no)
        bar = _progress(self.cfg.frames, self.quiet)
        bar.update(self.frames)
        bar.set_description(f"batch {batch_no + 1}/{batches} collecting")  # the first includes SUMO's start-up
        collector = self.collector(batch_no)
        every = self.cfg.curve_every
        validation = Validation(self.scenario.id, self.cfg.curve_episodes, self.out) if every > 0 else None
        start, returns, start_frames = time.perf_counter(), [], self.frames
        try:
            for data in collector:
                batch_no += 1
                self.frames += data.batch_size.numel()
                returns += self._finished_returns(data)
                bar.set_description(f"batch {batch_no}/{batches} updating")
                stats = self.update(data)
                collector.update_policy_weights_()
                fps = (self.frames - start_frames) / (time.perf_counter() - start)
                row = {"batch": batch_no, "frames": self.frames, "fps": fps,
                       "mean_return": float(np.mean(returns[-10:])) if returns else float("nan"),
                       "episodes": len(returns), **stats}
                if validation is not None:
                    due = batch_no % every == 0 or (batch_no == batches and batches >= every)
                    if due:
                        bar.set_description(f"batch {batch_no}/{batches} validating")
                    row.update(validation(self.state()) if due else dict.fromkeys(validation.keys, float("nan")))
                log.write(row)
                bar.update(data.batch_size.numel())
                bar.set_description(f"batch {batch_no + 1}/{batches} collecting" if batch_no < batches else "trained")
                bar.set_postfix(fps=f"{fps:.0f}", ret=f"{row['mean_return']:.2f}", ctrl=f"{stats['control']:.0%}")
                if batch_no % self.cfg.checkpoint_every == 0:
                    self.save(last)
        finally:
            collector.shutdown()
            if validation is not None:
                validation.close()
            bar.close()
            log.close()
        self.save(final)
        self.save(last)
        return final

    def imitation_start(self) -> dict[str, float]:
        """Fit the actor to the family's expert before the first batch (:mod:`agents.imitation`) on
        the first ``imitation_episodes`` training seeds; the fit goes to ``imitation.json``."""
        from agents.imitation import imitate, record_expert
        from agents.policy import actor_network

        start = time.perf_counter()
        seeds = range(self.first_seed, self.first_seed + self.cfg.imitation_episodes)
        demos = record_expert(self.scenario.id, self.overrides, seeds, hold=self.cfg.hold)
        recorded = time.perf_counter() - start
        stats = imitate(actor_network(self.actor), demos, self.bounds[1], self.cfg.imitation_epochs,
                        self.cfg.imitation_lr, self.cfg.minibatch, self.seed)
        stats = {**stats, "record_s": recorded, "seeds": [seeds.start, seeds.stop - 1]}
        # a kind the scenario lacks (no CAVs, no lights) has nan stats: JSON null
        clean = {k: None if isinstance(v, float) and np.isnan(v) else v for k, v in stats.items()}
        (self.out / "imitation.json").write_text(json.dumps(clean, indent=2))
        return stats

    def resume(self) -> int:
        """Load ``checkpoints/last.pt`` (weights, optimiser with its adapted learning rate, value
        statistics, frames) and return the number of batches it holds. The run folder's config.json
        must be this run's (seed, scenario, train config; settings newer than the run take their
        defaults), else :class:`ConfigError`. A resumed run collects its remaining batches from fresh
        episodes, so it is not bit for bit the run it continues had it not stopped."""
        saved = json.loads((self.out / "config.json").read_text()) if (self.out / "config.json").is_file() else {}
        mine = self._resolved()
        for key in ("seed", "scenario"):
            if saved.get(key) != mine[key]:
                raise ConfigError(f"--resume: {self.out} holds another run ({key} differs); use a new --out")
        differs = _differences(saved.get("train", {}), mine["train"])
        if differs:
            raise ConfigError(f"--resume: {self.out} was trained with other settings ({', '.join(differs)}); "
                              f"use the same --config and --frames, or a new --out")
        state = load_checkpoint(self.out / "checkpoints" / "last.pt", algo=self.cfg.algo)
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.optim.load_state_dict(state["optimizer"])
        self.frames = int(state["frames"])
        per_batch = min(self.cfg.frames_per_batch, self.cfg.frames)
        logger.info("resuming %s at %d frames (batch %d)", self.out, self.frames, self.frames // per_batch)
        return self.frames // per_batch

    def _finished_returns(self, data) -> list[float]:
        g = self.groups[0]
        done = data["next", "done"].reshape(-1)
        ep = data["next", g, "episode_reward"][..., 0, 0].reshape(-1)
        return [float(x) for x in ep[done]]

    def recovery_batch(self, data) -> Batch:
        """GAE over the batch's whole trajectories (per agent with ``advantage = "per_agent"``:
        :func:`agents.advantages.write_agent_gae`), written into the tensordict the update reads (on
        the training device: on CUDA ``.to`` makes a copy, so GAE runs on the moved tensordict, never
        on the collector's), then the flat steps: all of them for the critic, those under recovery
        control (whose actions were applied) for the actor - all of them if ``recovery_steps_only``
        is off."""
        g = self.groups[0]
        data = data.to(self.device)
        data.set(("next", "team_reward"), data["next", g, "reward"][..., 0, :])
        with torch.no_grad():
            if self.per_agent:
                write_agent_gae(data, self.critic, self.groups, self.cfg.gamma, self.cfg.lmbda)
            else:
                self.gae(data)
        flat = data.reshape(-1)
        control = flat["next", g, "info", "under_control"][:, 0].bool()
        actor = flat[control] if self.cfg.recovery_steps_only else flat
        return Batch(actor, flat, float(control.float().mean()))

    def agent_ratio_loss(self, steps, old_lp: torch.Tensor) -> dict[str, torch.Tensor]:
        """``ratio = "agent"``: PPO's clipped surrogate with one ratio per present agent
        (:func:`agents.advantages.clipped_surrogate`) times the step's shared advantage (normalised
        over the minibatch) - or, with ``advantage = "per_agent"``, each agent's own (normalised over
        the minibatch's present agents) - averaged over present agents; the entropy bonus per head as
        the joint loss has it. ``old_lp`` [B, A]: the collecting policy's per-agent log-probabilities
        (:meth:`old_agent_log_probs`). ``kl`` is E[r - 1 - log r] per agent."""
        dist = self.actor.get_dist(steps)
        lp, present = agent_log_probs(dist, steps)
        if self.per_agent:
            adv = normalize_advantage(steps["agent_advantage"], present)
        else:
            adv = normalize_advantage(steps["advantage"].reshape(-1, 1))
        out = clipped_surrogate(lp, old_lp, adv, present, self.cfg.clip_epsilon)
        coeffs = {"cav": self.cfg.entropy_cav, "tl": self.cfg.entropy_tl}
        entropy = sum(coeffs[g] * head_entropy(d).mean() for (g, _), d in dist.dists.items() if coeffs[g])
        return {**out, "loss_entropy": -entropy if torch.is_tensor(entropy) else torch.zeros(())}

    @torch.no_grad()
    def old_agent_log_probs(self, steps) -> torch.Tensor:
        """[B, A] per-agent log-probabilities of the batch's actions under the actor as it is now (before
        the update: the collecting policy's weights, whose joint log-probability the collector stored)."""
        parts = [agent_log_probs(self.actor.get_dist(steps[i]), steps[i])[0]
                 for i in torch.arange(steps.batch_size.numel()).split(4096)]
        return torch.cat(parts) if parts else torch.zeros(0)

    def _actor_step_loss(self, steps, old_lp: torch.Tensor | None) -> tuple[torch.Tensor, dict[str, float]]:
        """(loss, logs) of one actor minibatch; logs hold ``kl`` (before this step), the objective,
        the entropy loss and the clip fraction."""
        if old_lp is not None:
            out = self.agent_ratio_loss(steps, old_lp)
            kl = float(out["kl"])
        else:
            out = self.loss(steps)
            kl = float(out["mean_ratio"] - 1.0 + out["kl_approx"])  # E[r - 1 - log r] before this step
        logs = {"kl": kl, "loss_objective": out["loss_objective"].item(), "loss_entropy": out["loss_entropy"].item(),
                "clip_fraction": float(out["clip_fraction"])}
        return out["loss_objective"] + out["loss_entropy"], logs

    def _minibatches(self, n: int) -> tuple[torch.Tensor, ...]:
        """A shuffled split of range(n) into about equal minibatches of at most ``minibatch``."""
        return torch.randperm(n, device=self.device).tensor_split(max(1, -(-n // self.cfg.minibatch)))

    def update(self, data) -> dict[str, float]:
        """PPO on one batch: up to ``epochs`` epochs, each the actor's minibatches of its steps (until
        the approximate KL passes ``kl_target``) then the critic's minibatches of all steps."""
        batch = self.recovery_batch(data)
        cfg, critic = self.cfg, self.critic.module
        n_actor, n_all = batch.actor.batch_size.numel(), batch.critic.batch_size.numel()
        stats = dict.fromkeys(LOG_STATS, float("nan"))
        stats.update(control=batch.control, actor_steps=n_actor, critic_steps=n_all, actor_updates=0,
                     kl_stop_epoch=0)
        if n_all == 0:
            return stats
        if self.per_agent:  # the present agents' values and targets
            present = batch.critic["agent_present"]
            values, targets = batch.critic["agent_value"][present], batch.critic["agent_value_target"][present]
        else:
            values, targets = batch.critic["state_value"], batch.critic["value_target"]
        if targets.numel() == 0:  # per agent: no agent present in the whole batch
            return stats
        stats["explained_variance"] = explained_variance(values, targets)
        critic.update_stats(targets, cfg.value_norm_decay)
        actor_params, critic_params = self.optim.param_groups[0]["params"], self.optim.param_groups[1]["params"]
        logs: dict[str, list[float]] = {k: [] for k in ("loss_objective", "loss_entropy", "clip_fraction",
                                                        "grad_norm_actor", "clipped_actor", "loss_critic",
                                                        "grad_norm_critic", "clipped_critic")}
        actor_on = n_actor > 0
        old_lp = self.old_agent_log_probs(batch.actor) if actor_on and cfg.ratio == "agent" else None
        for epoch in range(cfg.epochs):
            for idx in self._minibatches(n_actor) if actor_on else ():
                loss, step_logs = self._actor_step_loss(batch.actor[idx], None if old_lp is None else old_lp[idx])
                if cfg.kl_target and step_logs["kl"] > cfg.kl_target:
                    actor_on, stats["kl_stop_epoch"] = False, epoch + 1
                    break
                self.optim.zero_grad()
                loss.backward()
                norm = _clip(actor_params, cfg.max_grad_norm)
                self.optim.step()
                stats["actor_updates"] += 1
                for k in ("loss_objective", "loss_entropy", "clip_fraction"):
                    logs[k].append(step_logs[k])
                logs["grad_norm_actor"].append(norm)
                logs["clipped_actor"].append(float(norm > cfg.max_grad_norm > 0))
            for idx in self._minibatches(n_all):
                loss = self.critic_loss(batch.critic[idx])
                self.optim.zero_grad()
                loss.backward()
                norm = _clip(critic_params, cfg.critic_max_grad_norm)
                self.optim.step()
                logs["loss_critic"].append(loss.item())
                logs["grad_norm_critic"].append(norm)
                logs["clipped_critic"].append(float(norm > cfg.critic_max_grad_norm > 0))
        stats.update({k: float(np.mean(v)) for k, v in logs.items() if v})
        stats.update(value_mean=float(critic.mean), value_std=float(critic.std))
        if n_actor:
            stats.update(self.policy_diagnostics(batch.actor, old_lp))
            self._adapt_lr(bool(stats["kl_stop_epoch"]), stats["kl"])
        stats["lr"] = self.optim.param_groups[0]["lr"]
        return stats

    def _adapt_lr(self, stopped: bool, kl: float) -> None:
        """``lr_adapt``: the actor's learning rate / 1.5 after a batch that hit ``kl_target`` (or ended
        above 2x it), x 1.5 after one that ended below half of it, within [lr_min, lr_max]. The same
        step moves a narrow CAV TanhNormal much further in KL than a light's categorical, so each
        family finds the rate that fills the trust region instead of one rate for all."""
        cfg, group = self.cfg, self.optim.param_groups[0]
        if not cfg.lr_adapt or not cfg.kl_target or not np.isfinite(kl):
            return
        if stopped or kl > 2.0 * cfg.kl_target:
            group["lr"] = max(cfg.lr_min, group["lr"] / 1.5)
        elif kl < 0.5 * cfg.kl_target:
            group["lr"] = min(cfg.lr_max, group["lr"] * 1.5)

    def critic_loss(self, steps) -> torch.Tensor:
        """Half the mean squared error of the critic in normalised units (clipped with ``value_clip``);
        per present agent with ``advantage = "per_agent"`` (:func:`agents.advantages.agent_value_loss`)."""
        critic = self.critic.module
        pred = critic.normalize(critic(*(steps[k] for k in self.critic.in_keys)))
        if self.per_agent:
            return agent_value_loss(pred, critic.normalize(steps["agent_value_target"]), steps["agent_present"],
                                    critic.normalize(steps["agent_value"]), self.cfg.value_clip)
        target = critic.normalize(steps["value_target"])
        loss = (pred - target).pow(2)
        if self.cfg.value_clip:
            old = critic.normalize(steps["state_value"])
            clipped = old + (pred - old).clamp(-self.cfg.value_clip, self.cfg.value_clip)
            loss = torch.maximum(loss, (clipped - target).pow(2))
        return 0.5 * loss.mean()

    @torch.no_grad()
    def policy_diagnostics(self, steps, old_lp: torch.Tensor | None = None) -> dict[str, float]:
        """After an update, on the actor's steps: the approximate KL to the collecting policy (of the
        joint action; per agent with ``old_lp``, :meth:`old_agent_log_probs`) and each head's entropy
        per present agent (nats)."""
        dist = self.actor.get_dist(steps)
        if old_lp is not None:
            lp, present = agent_log_probs(dist, steps)
            log_ratio = (lp - old_lp) * present
            kl = float(((log_ratio.exp() - 1.0 - log_ratio) * present).sum() / present.sum().clamp(min=1.0))
        else:
            log_ratio = (dist.log_prob(steps.select(*self.action_keys)).reshape(-1)
                         - steps["sample_log_prob"].reshape(-1))
            kl = float((log_ratio.exp() - 1.0 - log_ratio).mean())
        out = {"kl": kl}
        for (group, _), d in dist.dists.items():
            agents = d.present.sum().clamp(min=1.0)
            out[f"entropy_{group}"] = float(head_entropy(d, 16).sum() / agents)
        return out

    def state(self) -> dict[str, Any]:
        """The run's checkpoint contents now, in memory (what ``save`` writes)."""
        return checkpoint_state(algo=self.cfg.algo, scenario=self.scenario.id, family=self.scenario.family,
                                model=self.cfg.model, action_bounds=self.bounds, actor=self.actor, critic=self.critic,
                                optimizer=None, frames=self.frames, train=dataclasses.asdict(self.cfg))

    def save(self, path: Path) -> None:
        """Write the run's checkpoint (weights, optimiser, configs) to ``path`` atomically."""
        save_checkpoint(path, algo=self.cfg.algo, scenario=self.scenario.id, family=self.scenario.family,
                        model=self.cfg.model, action_bounds=self.bounds, actor=self.actor, critic=self.critic,
                        optimizer=self.optim, frames=self.frames, train=dataclasses.asdict(self.cfg))

    def _resolved(self) -> dict[str, Any]:
        return {"train": dataclasses.asdict(self.cfg), "scenario": config_to_dict(self.scenario),
                "env_overrides": self.overrides, "seed": self.seed, "workers": self.workers, "ray": self.ray,
                "device": str(self.device), "groups": list(self.groups),
                "versions": {"torch": torch.__version__, "mixedautonomy": ma.__version__,
                             "sumo": ma.networks.sumo_version()}}


def _differences(saved: dict[str, Any], mine: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted names of the settings whose values differ; a setting only one side has must be at
    ``TrainConfig``'s default on that side (a run older than the setting) - here: left out."""
    out = []
    for key in saved.keys() & mine.keys():
        a, b = saved[key], mine[key]
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b and not (isinstance(a, list) and list(a) == list(b or [])):
            out.append(f"{prefix}{key}")
    return sorted(out)


class _Log:
    """log.csv, plus TensorBoard scalars when TensorBoard is installed. With ``keep_batches`` (a
    resumed run) the rows of the first ``keep_batches`` batches are kept and later ones dropped."""

    def __init__(self, out: Path, keep_batches: int = 0) -> None:
        path = out / "log.csv"
        kept: list[dict[str, str]] = []
        if keep_batches and path.is_file():
            with path.open(newline="") as f:
                kept = [row for row in csv.DictReader(f) if int(row["batch"]) <= keep_batches]
        self._file = path.open("w", newline="")
        self._csv: csv.DictWriter | None = None
        if kept:
            self._csv = csv.DictWriter(self._file, fieldnames=list(kept[0]))
            self._csv.writeheader()
            self._csv.writerows(kept)
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(out / "tensorboard"))
        except ImportError:
            self._tb = None

    def write(self, row: dict[str, float]) -> None:
        if self._csv is None:
            self._csv = csv.DictWriter(self._file, fieldnames=list(row))
            self._csv.writeheader()
        self._csv.writerow(row)
        self._file.flush()
        if self._tb is not None:
            for k, v in row.items():
                self._tb.add_scalar(k, v, row["frames"])

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def _clip(params: list[torch.nn.Parameter], max_norm: float) -> float:
    """Clip the gradients of ``params`` at ``max_norm`` (0: no clip); return their norm before."""
    return float(torch.nn.utils.clip_grad_norm_(params, max_norm if max_norm > 0 else float("inf")))


def explained_variance(values: torch.Tensor, targets: torch.Tensor) -> float:
    """1 - Var(targets - values) / Var(targets): 1 a perfect critic, 0 no better than the mean."""
    var = targets.var(correction=0)
    return float(1.0 - (targets - values).var(correction=0) / var) if var > 0 else float("nan")


def _progress(total: int, quiet: bool):
    """A progress bar over frames that also redraws once a second, so the clock moves while a batch is
    collected (frames arrive a batch at a time; the ETA follows from the first one)."""
    from tqdm import tqdm

    class Bar(tqdm):
        def __init__(self, **kwargs) -> None:
            super().__init__(**kwargs)
            self._stop = threading.Event()
            self._ticker = threading.Thread(target=self._tick, name="progress-clock", daemon=True)
            if not self.disable:
                self._ticker.start()

        def _tick(self) -> None:
            while not self._stop.wait(1.0):
                self.refresh()

        def close(self) -> None:
            self._stop.set()
            if self._ticker.is_alive():
                self._ticker.join()
            super().close()

    return Bar(total=total, unit="frame", disable=quiet, dynamic_ncols=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """pz-train's arguments (:func:`agents.cli.parse_train_args`)."""
    return parse_train_args(argv)


def main(argv: list[str] | None = None) -> None:
    """The pz-train command."""
    train(parse_args(argv))


def train_config_of(args: argparse.Namespace) -> TrainConfig:
    """The run's settings: the algo's defaults, the scenario family's (unless
    ``--no-family-defaults``), ``--config``, then ``--frames``."""
    family = ma.load_scenario(args.scenario).family
    overrides = {"frames": args.frames} if args.frames else None
    use_family = not args.no_family_defaults
    cfg = load_train_config(args.algo, args.config, overrides, family=family if use_family else None)
    if use_family and (own := family_defaults(family)):
        logger.info("%s's training defaults (%s): %s", family, family_defaults_path(family).name,
                    ", ".join(f"{k} {v}" for k, v in own.items()))
    return cfg


def _remove_run(out: Path) -> None:
    """Delete the run files of ``out`` (``agents.cli.RUN_OUTPUTS``), nothing else (pz-train --overwrite)."""
    for name in RUN_OUTPUTS:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    logger.info("--overwrite: removed the run in %s", out)


def train(args: argparse.Namespace) -> Path:
    """Train, export, evaluate; return the final checkpoint's path."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    try:
        cfg = train_config_of(args)
        if args.ray is not None:
            per_batch = min(cfg.frames_per_batch, cfg.frames)
            if per_batch % args.workers:
                raise ConfigError(f"--ray: frames_per_batch ({per_batch}) must divide by --workers ({args.workers})")
            connect(args.ray)
    except (ConfigError, ScaleOutError) as exc:
        print(f"pz-train: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    out = args.out or Path("runs") / f"{args.scenario}__{args.algo}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    held = [name for name in RUN_FILES if (out / name).exists()]
    if held and not (args.resume or getattr(args, "overwrite", False)):  # parse_train_args refuses this first
        print(f"pz-train: error: {out} already holds a run ({', '.join(held)}); pass --resume to continue it, "
              "--overwrite to replace it, or choose another --out", file=sys.stderr)
        raise SystemExit(2)
    if held and getattr(args, "overwrite", False):
        _remove_run(out)
    torch.set_num_threads(1)
    try:
        trainer = Trainer(cfg, args.scenario, args.seed, out, args.workers, args.device, args.quiet, args.ray)
        final = trainer.run(resume=args.resume)
    except (ConfigError, CheckpointError) as exc:
        print(f"pz-train: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    from agents.curves import write_curves
    from agents.evaluate import evaluate, summary_table, write_records
    from agents.export import export_policy

    logger.info("trained; exporting the policy and evaluating it on %d episodes", cfg.eval_episodes)
    export_policy(final, out / "policy.pt2")
    write_curves(out)
    seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)
    records = evaluate(final, [args.scenario], seeds, device=args.device)
    write_records(records, out / "eval.jsonl")
    print(summary_table(records))
    print(f"run folder: {out}")
    return final


if __name__ == "__main__":
    main()
