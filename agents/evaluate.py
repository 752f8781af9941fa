"""pz-eval: score a checkpoint (or the no-recovery reference) on scenarios and fixed seeds.

    pz-eval CHECKPOINT --scenario ID [ID ...] [--episodes K] [--seed S] [--out FILE.jsonl]
            [--noise SIGMA] [--render FILE.gif] [--device cpu|cuda]
    pz-eval --algo none|expert --scenario ID [ID ...] ...

Each episode runs the scenario's default fault schedule plus the paper's sensor noise (sigma 0.01
m/s^2; ``--noise 0`` switches it off) under the act-only-on-faults gate, with deterministic actions.
A policy trained on one variant evaluates on any variant of its family (the paper's unseen
scenarios). ``--algo none`` is the no-recovery reference: CAVs on SUMO's car-following, lights on
their own programmes. ``--algo expert`` runs the hand-written expert references
(``mixedautonomy_env.experts``: max-pressure lights, incident-aware CAVs) under the same gate.
Writes one JSON record per episode and prints a summary table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

import mixedautonomy_env as ma
from agents.checkpoint import CheckpointError, actor_from_checkpoint, load_checkpoint
from agents.policy import ExportablePolicy, actions_from_tensors, observations_to_tensors
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.protocol import Policy, evaluation_overrides, run_episode

SUMMARY = ("crashes", "ttr_s", "nsr", "unrecovered", "mean_speed_kmh", "outflow_vph", "co2_g_per_km",
           "episode_return")


class CheckpointPolicy:
    """A trained actor as a PettingZoo policy: observation dict -> action dict, deterministic."""

    def __init__(self, state: dict, device: str = "cpu") -> None:
        self.device = torch.device(device)
        self.module = ExportablePolicy(actor_from_checkpoint(state), *state["action_bounds"]).to(self.device)

    @torch.no_grad()
    def __call__(self, obs: dict[str, np.ndarray], n_cav: int, n_tl: int) -> dict:
        cav, tl = observations_to_tensors(obs, n_cav, n_tl)
        accel, switch = self.module(cav.to(self.device), tl.to(self.device))
        return actions_from_tensors(accel.cpu(), switch.cpu(), n_cav, n_tl)


def episode_policy(env: ma.MixedAutonomyEnv, policy: CheckpointPolicy | None, expert: bool) -> Policy | None:
    """The policy in the protocol's form (observations -> actions) for one env: a checkpoint's, the
    expert reference's, or None (no recovery)."""
    if expert:
        return expert_for(env)
    if policy is None:
        return None
    n_cav = env.config.control.cav_slots
    n_tl = len(env.possible_agents) - n_cav
    return lambda obs: policy(obs, n_cav, n_tl)


def evaluate(checkpoint: str | Path | None, scenarios: Iterable[str], seeds: Iterable[int], *,
             algo: str | None = None, noise: float = 0.01, render: Path | None = None,
             device: str = "cpu") -> list[dict]:
    """Per-episode records of a checkpoint (or ``checkpoint=None``: the no-recovery reference, or the
    expert reference with ``algo="expert"``)."""
    state = load_checkpoint(checkpoint, algo=algo) if checkpoint is not None else None
    policy = CheckpointPolicy(state, device) if state is not None else None
    expert = algo == "expert"
    records = []
    for sid in scenarios:
        cfg = ma.load_scenario(sid)
        if state is not None and state["family"] != cfg.family:
            raise CheckpointError(f"{checkpoint} was trained on the {state['family']} family ({state['scenario']});"
                                  f" it cannot drive {sid} ({cfg.family})")
        env = ma.parallel_env(sid, render_mode="rgb_array" if render else None,
                              **evaluation_overrides(sid, noise, "on_faults" if policy or expert else "never"))
        act = episode_policy(env, policy, expert)
        for i, seed in enumerate(seeds):
            frames = [] if render is not None and not records and i == 0 else None
            metrics = run_episode(env, act, seed, frames)
            if frames:
                save_gif(frames, render, env.metadata["render_fps"])
            name = state["algo"] if state else "expert" if expert else "none"
            records.append({"scenario": sid, "seed": seed, "algo": name,
                            "checkpoint": str(checkpoint) if checkpoint else None, "noise": noise, **metrics})
        env.close()
    return records


def save_gif(frames: list[np.ndarray], path: Path, fps: int) -> None:
    """Write rgb frames as an animated GIF."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def write_records(records: list[dict], path: Path) -> None:
    """JSON lines, NaN written as null."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for r in records:
            f.write(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
                    + "\n")


def summary_table(records: list[dict]) -> str:
    """Means per scenario (and algo) of the main metrics."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["scenario"], r["algo"]), []).append(r)
    lines = [f"{'scenario':20s} {'algo':9s} {'n':>3s} " + " ".join(f"{m:>14s}" for m in SUMMARY)]
    for (sid, algo), rows in groups.items():
        means = [_mean([r[m] for r in rows]) for m in SUMMARY]
        lines.append(f"{sid:20s} {algo:9s} {len(rows):3d} " + " ".join(f"{v:14.3g}" for v in means))
    return "\n".join(lines)


def _mean(values: list) -> float:
    """Mean of the defined values (None and NaN left out); NaN if there are none."""
    defined = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(defined)) if defined else math.nan


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pz-eval", description="Evaluate a recovery controller.")
    parser.add_argument("checkpoint", nargs="?", type=Path, help="a pz-train checkpoint (omit with --algo none)")
    parser.add_argument("--algo", choices=("ppo-attn", "ppo", "none", "expert"),
                        help="check the checkpoint's algo; 'none' is the no-recovery reference, 'expert' the "
                             "hand-written expert reference")
    parser.add_argument("--scenario", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="first seed; episodes use seed, seed+1, ...")
    parser.add_argument("--out", type=Path, default=Path("eval.jsonl"))
    parser.add_argument("--noise", type=float, default=0.01, help="sensor noise sigma in m/s^2 (paper: 0.01)")
    parser.add_argument("--render", type=Path, help="write the first episode as an animated GIF")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if args.algo in ("none", "expert") and args.checkpoint is not None:
        parser.error(f"--algo {args.algo} evaluates a reference controller: give no checkpoint")
    if args.algo not in ("none", "expert") and args.checkpoint is None:
        parser.error("give a checkpoint, or --algo none / --algo expert for a reference controller")
    if args.episodes <= 0:
        parser.error(f"--episodes must be > 0, got {args.episodes}")
    return args


def main(argv: list[str] | None = None) -> None:
    """The pz-eval command."""
    args = parse_args(argv)
    try:
        records = evaluate(None if args.algo in ("none", "expert") else args.checkpoint, args.scenario,
                           range(args.seed, args.seed + args.episodes),
                           algo=args.algo if args.algo in ("ppo", "ppo-attn", "expert") else None,
                           noise=args.noise, render=args.render, device=args.device)
    except (ConfigError, CheckpointError) as exc:
        print(f"pz-eval: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    write_records(records, args.out)
    print(summary_table(records))
    print(f"records: {args.out}")


if __name__ == "__main__":
    main()
