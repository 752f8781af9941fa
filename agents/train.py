"""pz-train: train the recovery controller (``ppo-attn``) or its baseline (``ppo``) with TorchRL.

    pz-train --algo ppo-attn --scenario merge_1 [--frames N] [--seed S] [--workers N] [--out DIR]
             [--config FILE] [--device cpu|cuda] [--quiet]

A TorchRL ``Collector`` (``--workers`` > 1: one env per process) gathers batches from the env under
its act-only-on-faults gate; GAE runs over whole trajectories; the PPO update (``ClipPPOLoss``) uses
only the steps under recovery control. The run folder gets ``config.json`` (the resolved configs),
``log.csv`` (TensorBoard events too when installed), ``checkpoints/`` (written atomically, so a crash
leaves the last one usable), ``policy.pt2`` (``torch.export``) and ``eval.jsonl`` (the final
evaluation on fixed seeds).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import logging
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import set_composite_lp_aggregate
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import mixedautonomy_env as ma
from agents.checkpoint import save_checkpoint
from agents.config import ALGOS, TrainConfig, load_train_config
from agents.policy import build_modules
from agents.torchrl_env import make_env
from mixedautonomy_env.config import ConfigError, config_to_dict

logger = logging.getLogger(__name__)


def resolve_device(name: str) -> torch.device:
    """``cuda`` when asked and available (else a warning and the CPU), ``cpu`` otherwise."""
    if name.startswith("cuda"):
        if torch.cuda.is_available():
            return torch.device(name)
        logger.warning("--device %s asked for but CUDA is not available: using the CPU", name)
    return torch.device("cpu")


class Trainer:
    """One training run of one scenario."""

    def __init__(self, cfg: TrainConfig, scenario: str, seed: int, out: Path, workers: int = 1,
                 device: str = "cpu", quiet: bool = False) -> None:
        set_composite_lp_aggregate(True).set()  # one joint log-probability over all agents
        warnings.filterwarnings("ignore", message="You are using a composite distribution, yet your log-prob")
        self.cfg, self.seed, self.out, self.workers, self.quiet = cfg, seed, out, workers, quiet
        self.device = resolve_device(device)
        self.scenario = ma.load_scenario(scenario)
        self.overrides = {"control": {"actions": "on_faults" if cfg.act_only_on_faults else "always"}}
        probe = make_env(scenario, self.overrides)
        self.groups = tuple(probe.group_map)
        self.bounds = (-self.scenario.control.max_decel, self.scenario.control.max_accel)
        probe.close()
        torch.manual_seed(seed)
        np.random.seed(seed)
        lights = 3 if self.scenario.control.light_action == "programme" else 2
        if cfg.model.light_actions != lights:
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, light_actions=lights))
            self.cfg = cfg
        self.actor, self.critic = build_modules(cfg.model, self.groups, self.bounds)
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.loss = ClipPPOLoss(self.actor, self.critic, clip_epsilon=cfg.clip_epsilon,
                                entropy_coeff=cfg.entropy_coeff, critic_coeff=cfg.critic_coeff,
                                normalize_advantage=True)
        actions = [(g, "action") for g in self.groups]
        self.loss.set_keys(sample_log_prob="sample_log_prob", value="state_value", reward="team_reward",
                           action=actions if len(actions) > 1 else actions[0])
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False,
                       deactivate_vmap=True)
        self.gae.set_keys(reward="team_reward", value="state_value", done="done", terminated="terminated")
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.frames = 0

    def _collector(self) -> Collector:
        make = functools.partial(make_env, self.scenario.id, self.overrides)
        per_batch = min(self.cfg.frames_per_batch, self.cfg.frames)
        total = -(-self.cfg.frames // per_batch) * per_batch  # whole batches, at least `frames`
        kwargs = dict(frames_per_batch=per_batch, total_frames=total, policy_device=self.device,
                      env_device="cpu", storing_device="cpu", auto_register_policy_transforms=False)
        if self.workers > 1:
            collector = Collector(make, self.actor, num_collectors=self.workers, sync=True, **kwargs)
        else:
            collector = Collector(make(), self.actor, **kwargs)
        collector.set_seed(self.seed)
        return collector

    def run(self) -> Path:
        """Train; return the path of the final checkpoint."""
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "checkpoints").mkdir(exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(self._resolved(), indent=2))
        log = _Log(self.out)
        bar = _progress(self.cfg.frames, self.quiet)
        collector = self._collector()
        start, returns, batch_no = time.perf_counter(), [], 0
        last = self.out / "checkpoints" / "last.pt"
        try:
            for data in collector:
                batch_no += 1
                self.frames += data.batch_size.numel()
                returns += self._finished_returns(data)
                stats = self._update(data)
                collector.update_policy_weights_()
                fps = self.frames / (time.perf_counter() - start)
                row = {"batch": batch_no, "frames": self.frames, "fps": fps,
                       "mean_return": float(np.mean(returns[-10:])) if returns else float("nan"),
                       "episodes": len(returns), **stats}
                log.write(row)
                bar.update(data.batch_size.numel())
                bar.set_postfix(fps=f"{fps:.0f}", ret=f"{row['mean_return']:.2f}", ctrl=f"{stats['control']:.0%}")
                if batch_no % self.cfg.checkpoint_every == 0:
                    self._save(last)
        finally:
            collector.shutdown()
            bar.close()
            log.close()
        final = self.out / "checkpoints" / "final.pt"
        self._save(final)
        self._save(last)
        return final

    def _finished_returns(self, data) -> list[float]:
        g = self.groups[0]
        done = data["next", "done"].reshape(-1)
        ep = data["next", g, "episode_reward"][..., 0, 0].reshape(-1)
        return [float(x) for x in ep[done]]

    def recovery_batch(self, data):
        """GAE over the batch's whole trajectories, then the steps whose actions were applied (under
        recovery control) - or all steps if ``recovery_steps_only`` is off. Returns (steps, control share)."""
        g = self.groups[0]
        data.set(("next", "team_reward"), data["next", g, "reward"][..., 0, :])
        with torch.no_grad():
            self.gae(data.to(self.device))
        flat = data.reshape(-1)
        control = flat["next", g, "info", "under_control"][:, 0].bool()
        return (flat[control] if self.cfg.recovery_steps_only else flat), float(control.float().mean())

    def _update(self, data) -> dict[str, float]:
        """PPO epochs of minibatches on the batch's recovery steps."""
        batch, control = self.recovery_batch(data)
        steps = batch.batch_size.numel()
        stats = {"control": control, "updated_steps": steps,
                 "loss_objective": float("nan"), "loss_critic": float("nan"), "loss_entropy": float("nan")}
        if steps == 0:
            return stats
        batch = batch.to(self.device)
        sums: dict[str, list[float]] = {"loss_objective": [], "loss_critic": [], "loss_entropy": []}
        for _ in range(self.cfg.epochs):
            for idx in torch.randperm(steps).split(self.cfg.minibatch):
                out = self.loss(batch[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                self.optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.cfg.max_grad_norm)
                self.optim.step()
                for k in sums:
                    sums[k].append(out[k].detach().item())
        stats.update({k: float(np.mean(v)) for k, v in sums.items()})
        return stats

    def _save(self, path: Path) -> None:
        save_checkpoint(path, algo=self.cfg.algo, scenario=self.scenario.id, family=self.scenario.family,
                        model=self.cfg.model, action_bounds=self.bounds, actor=self.actor, critic=self.critic,
                        optimizer=self.optim, frames=self.frames, train=dataclasses.asdict(self.cfg))

    def _resolved(self) -> dict[str, Any]:
        return {"train": dataclasses.asdict(self.cfg), "scenario": config_to_dict(self.scenario),
                "env_overrides": self.overrides, "seed": self.seed, "workers": self.workers,
                "device": str(self.device), "groups": list(self.groups),
                "versions": {"torch": torch.__version__, "mixedautonomy": ma.__version__,
                             "sumo": ma.networks.sumo_version()}}


class _Log:
    """log.csv, plus TensorBoard scalars when TensorBoard is installed."""

    def __init__(self, out: Path) -> None:
        self._file = (out / "log.csv").open("w", newline="")
        self._csv: csv.DictWriter | None = None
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


def _progress(total: int, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", disable=quiet, dynamic_ncols=True)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pz-train", description="Train the TS2RLA recovery controller.")
    parser.add_argument("--algo", required=True, choices=ALGOS)
    parser.add_argument("--scenario", required=True, help="a scenario id, e.g. merge_1 (see list_scenarios())")
    parser.add_argument("--frames", type=int, help="total env steps to collect (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="env processes collecting in parallel")
    parser.add_argument("--out", type=Path, help="run folder (default: runs/<scenario>__<algo>__<seed>__<time>)")
    parser.add_argument("--config", type=Path, help="a TOML file overriding configs/train/<algo>.toml")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (falls back to the CPU without CUDA)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.frames is not None and args.frames <= 0:
        parser.error(f"--frames must be a positive number of env steps, got {args.frames}")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    return args


def main(argv: list[str] | None = None) -> None:
    """The pz-train command."""
    train(parse_args(argv))


def train(args: argparse.Namespace) -> Path:
    """Train, export, evaluate; return the final checkpoint's path."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    try:
        ma.load_scenario(args.scenario)
        overrides = {"frames": args.frames} if args.frames else None
        cfg = load_train_config(args.algo, args.config, overrides)
    except ConfigError as exc:
        print(f"pz-train: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    out = args.out or Path("runs") / f"{args.scenario}__{args.algo}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    torch.set_num_threads(1)
    trainer = Trainer(cfg, args.scenario, args.seed, out, args.workers, args.device, args.quiet)
    final = trainer.run()
    from agents.evaluate import evaluate, summary_table, write_records
    from agents.export import export_policy

    export_policy(final, out / "policy.pt2")
    seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)
    records = evaluate(final, [args.scenario], seeds, device=args.device)
    write_records(records, out / "eval.jsonl")
    print(summary_table(records))
    print(f"run folder: {out}")
    return final


if __name__ == "__main__":
    main()
