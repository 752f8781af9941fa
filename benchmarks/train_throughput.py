"""Training throughput of ppo-attn and ppo side by side, and the attention overhead ratio.

For each scenario both algos train for ``--frames`` env steps with the same seed and settings
(the ``configs/train`` defaults, batches of at most 3000 frames); frames/s counts collection and
PPO updates together. The overhead ratio is ppo frames/s over ppo-attn frames/s (the paper
reports 1.2x; target at most 1.3x). Medians over ``--reps`` runs, alternating the algos. Usage::

    python benchmarks/train_throughput.py [--frames 3000] [--reps 3] [--scenarios figure_eight_1 grid_0]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from agents.config import load_train_config
from agents.train import Trainer


def frames_per_second(algo: str, scenario: str, frames: int, seed: int) -> tuple[float, float]:
    """(frames/s of the whole run, share of the time spent in PPO updates)."""
    cfg = load_train_config(algo, overrides={"frames": frames, "frames_per_batch": min(3000, frames)})
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, scenario, seed, Path(tmp), quiet=True)
        update = trainer._update
        spent = [0.0]

        def timed(data):
            t = time.perf_counter()
            try:
                return update(data)
            finally:
                spent[0] += time.perf_counter() - t
        trainer._update = timed
        t0 = time.perf_counter()
        trainer.run()
        wall = time.perf_counter() - t0
    return trainer.frames / wall, spent[0] / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--scenarios", nargs="+", default=["figure_eight_1", "grid_0"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, {args.frames} frames per run, medians over {args.reps} runs")
    print(f"{'scenario':16s} {'ppo f/s':>8s} {'ppo-attn f/s':>12s} {'overhead':>8s} {'update share ppo / attn':>24s}")
    for sid in args.scenarios:
        runs: dict[str, list[tuple[float, float]]] = {"ppo": [], "ppo-attn": []}
        for rep in range(args.reps):
            for algo in ("ppo", "ppo-attn") if rep % 2 == 0 else ("ppo-attn", "ppo"):
                runs[algo].append(frames_per_second(algo, sid, args.frames, seed=rep))
        fps = {a: statistics.median(r[0] for r in v) for a, v in runs.items()}
        share = {a: statistics.median(r[1] for r in v) for a, v in runs.items()}
        print(f"{sid:16s} {fps['ppo']:8.0f} {fps['ppo-attn']:12.0f} {fps['ppo'] / fps['ppo-attn']:7.2f}x "
              f"{share['ppo']:11.0%} / {share['ppo-attn']:.0%}")


if __name__ == "__main__":
    main()
