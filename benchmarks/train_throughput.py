"""Training throughput of ppo-attn and ppo side by side, and the attention overhead ratio.

For each scenario both algos train for ``--frames`` env steps with the same seed and settings
(the ``configs/train`` defaults, batches of at most 3000 frames); frames/s counts collection and
PPO updates together. The overhead ratio is ppo frames/s over ppo-attn frames/s (the paper
reports 1.2x; target at most 1.3x). Next to them, in the same run, a random-action rollout of the
same env (training overrides, one process): the target is training at >= 1/4 of it with
``--workers 2`` on 2 cores ("attn / env"). Medians over ``--reps`` runs, alternating the algos. Usage::

    python benchmarks/train_throughput.py [--frames 3000] [--reps 3] [--workers 2] [--scenarios figure_eight_1 grid_0]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import mixedautonomy_env as ma
from agents.config import load_train_config
from agents.train import Trainer, training_overrides


def env_steps_per_second(scenario: str, steps: int, seed: int) -> float:
    """Env steps/s of a random-action rollout of the env as training sees it (training overrides:
    recovery episodes, emissions off), resets included, in this process."""
    cfg = load_train_config("ppo-attn")
    env = ma.parallel_env(scenario, **training_overrides(cfg))
    rng = np.random.default_rng(seed)
    for agent in env.possible_agents:
        env.action_space(agent).seed(int(rng.integers(1 << 31)))
    env.reset(seed=100_000 + seed)
    t0 = time.perf_counter()
    for i in range(steps):
        if not env.agents:
            env.reset(seed=100_000 + seed + i)
        env.step({a: env.action_space(a).sample() for a in env.agents})
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def frames_per_second(algo: str, scenario: str, frames: int, seed: int, workers: int = 1) -> tuple[float, float]:
    """(frames/s of the whole run, share of the time spent in PPO updates)."""
    cfg = load_train_config(algo, overrides={"frames": frames, "frames_per_batch": min(3000, frames)})
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, scenario, seed, Path(tmp), workers=workers, quiet=True)
        update = trainer.update
        spent = [0.0]

        def timed(data):
            t = time.perf_counter()
            try:
                return update(data)
            finally:
                spent[0] += time.perf_counter() - t
        trainer.update = timed
        t0 = time.perf_counter()
        trainer.run()
        wall = time.perf_counter() - t0
    return trainer.frames / wall, spent[0] / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--scenarios", nargs="+", default=["figure_eight_1", "grid_0"])
    parser.add_argument("--workers", type=int, default=2, help="pz-train --workers (env processes)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, {args.frames} frames per run, --workers {args.workers}, "
          f"medians over {args.reps} runs")
    print(f"{'scenario':16s} {'env steps/s':>11s} {'ppo f/s':>8s} {'ppo-attn f/s':>12s} {'attn / env':>10s} "
          f"{'overhead':>8s} {'update share ppo / attn':>24s}")
    for sid in args.scenarios:
        runs: dict[str, list[tuple[float, float]]] = {"ppo": [], "ppo-attn": []}
        env_rates = []
        for rep in range(args.reps):
            env_rates.append(env_steps_per_second(sid, args.frames, seed=rep))
            for algo in ("ppo", "ppo-attn") if rep % 2 == 0 else ("ppo-attn", "ppo"):
                runs[algo].append(frames_per_second(algo, sid, args.frames, seed=rep, workers=args.workers))
        env_rate = statistics.median(env_rates)
        fps = {a: statistics.median(r[0] for r in v) for a, v in runs.items()}
        share = {a: statistics.median(r[1] for r in v) for a, v in runs.items()}
        ratio = fps["ppo-attn"] / env_rate
        print(f"{sid:16s} {env_rate:11.0f} {fps['ppo']:8.0f} {fps['ppo-attn']:12.0f} {ratio:10.2f} "
              f"{fps['ppo'] / fps['ppo-attn']:7.2f}x {share['ppo']:11.0%} / {share['ppo-attn']:.0%}")


if __name__ == "__main__":
    main()
