"""How much of its value targets can the critic explain? (issue 10's figure-eight diagnosis)

Collects one training batch with a fresh ppo-attn policy (the defaults of configs/train/ppo_attn.toml,
training seed 0), then fits a fresh critic to it for ``--epochs`` passes, four ways: the one-step
reward and the GAE value target, each with the crash penalty kept and with crash steps' rewards
clipped at -1. Prints the explained variance (1 = perfect, 0 = no better than the mean) as it goes.

    python benchmarks/critic_probe.py --scenario figure_eight_1
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile

import torch

from agents.config import load_train_config
from agents.train import Trainer, explained_variance


def fit(trainer: Trainer, steps, epochs: int, label: str) -> None:
    """Fit ``trainer``'s critic to ``steps["value_target"]``; print EV every few epochs."""
    critic = trainer.critic.module
    critic.update_stats(steps["value_target"], 1.0)
    for epoch in range(epochs):
        for idx in torch.randperm(steps.batch_size.numel()).split(trainer.cfg.minibatch):
            loss = trainer.critic_loss(steps[idx])
            trainer.optim.zero_grad()
            loss.backward()
            trainer.optim.step()
        if epoch % 8 == 7 or epoch == epochs - 1:
            with torch.no_grad():
                pred = trainer.critic(steps.select(*trainer.critic.in_keys).clone())["state_value"]
            print(f"{label:34s} epoch {epoch + 1:3d}: EV {explained_variance(pred, steps['value_target']):6.3f}"
                  f"  (target std {float(steps['value_target'].std()):.3f})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="figure_eight_1")
    parser.add_argument("--epochs", type=int, default=32)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_train_config("ppo-attn", overrides={"curve_every": 0})
    with tempfile.TemporaryDirectory() as tmp:
        first = Trainer(cfg, args.scenario, 0, pathlib.Path(tmp), quiet=True)
        collector = first.collector()
        data = next(iter(collector))
        collector.shutdown()
        group = first.groups[0]
        reward = data["next", group, "reward"][..., 0, :]
        print(f"{args.scenario}: {data.batch_size.numel()} steps, {int((reward < -1).sum())} with a crash penalty")
        for clip in (False, True):
            for target in ("reward", "value"):
                trainer = Trainer(cfg, args.scenario, 0, pathlib.Path(tmp), quiet=True)  # a fresh critic
                d = data.clone()
                d.set(("next", "team_reward"), reward.clamp(min=-1.0) if clip else reward)
                with torch.no_grad():
                    trainer.gae(d)
                steps = d.reshape(-1)
                if target == "reward":
                    steps.set("value_target", steps["next", "team_reward"].clone())
                fit(trainer, steps, args.epochs, f"{target}, crash steps {'clipped' if clip else 'kept'}")


if __name__ == "__main__":
    main()
