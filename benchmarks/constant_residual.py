"""Constant-residual CAV controllers: how much of a scenario's headroom one fixed push takes.

    python benchmarks/constant_residual.py SCENARIO --residuals 0.5,1.0 [--episodes 30] [--seed 90000]
                                           [--out FILE.jsonl]

Each controller commands the same residual acceleration (m/s^2, on top of IDM) to every CAV while
a recovery window is open, and leaves the lights on their programme; episodes run the evaluation
protocol (``mixedautonomy_env.protocol.run_episode``). The records (one JSON line per episode,
``algo`` = ``residual+0.5`` etc.) compare with ``pz-eval`` records of no recovery on the same seeds
(``python -m agents.compare``). Defaults to the validation seeds 90000+, never the evaluation seeds.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import mixedautonomy_env as ma
from mixedautonomy_env.protocol import PAPER_NOISE, Policy, evaluation_overrides, run_episode

KEYS = ("mean_speed_kmh", "outflow_vph", "crashes", "episode_return", "ttr_s")


def constant(residual: float) -> Policy:
    """A policy that gives every CAV the residual ``residual`` (m/s^2) and every light FOLLOW."""
    push = np.array([residual], np.float32)
    return lambda obs: {a: push.copy() for a in obs if a.startswith("cav")}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario")
    parser.add_argument("--residuals", default="0.5,1.0", help="comma-separated m/s^2 (default 0.5,1.0)")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=90_000)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    try:
        residuals = [float(x) for x in args.residuals.split(",")]
    except ValueError:
        parser.error(f"--residuals must be comma-separated numbers (m/s^2), got {args.residuals!r}")
    env = ma.parallel_env(args.scenario, **evaluation_overrides(args.scenario, PAPER_NOISE))
    lines = []
    try:
        for residual in residuals:
            policy = constant(residual)
            for seed in range(args.seed, args.seed + args.episodes):
                r = run_episode(env, policy, seed)
                lines.append({"scenario": args.scenario, "seed": seed, "algo": f"residual{residual:+g}",
                              **{k: r[k] for k in KEYS}})
            rows = lines[-args.episodes:]
            print(f"{args.scenario} residual {residual:+g} m/s^2: mean speed "
                  f"{np.mean([r['mean_speed_kmh'] for r in rows]):.3f} km/h, crashes per episode "
                  f"{np.mean([r['crashes'] for r in rows]):.3f} ({args.episodes} episodes from seed {args.seed})")
    finally:
        env.close()
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("".join(json.dumps(r) + "\n" for r in lines))


if __name__ == "__main__":
    main()
