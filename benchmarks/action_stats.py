"""What residual a policy commands while recovery windows are open (issue 10 probes).

Runs whole episodes under the evaluation protocol (default faults, the paper's sensor noise, the
act-only-on-faults gate) and prints the distribution of the CAV acceleration residuals (m/s^2) the
policy returns on the steps it is asked (open windows only), and how often its lights chose each
programme-relative action (follow, extend, end the green). Use validation seeds (90000+), never
evaluation seeds, when this informs a choice::

    python benchmarks/action_stats.py runs/f8/checkpoints/final.pt --scenario figure_eight_1 --episodes 5
    python benchmarks/action_stats.py expert --scenario figure_eight_1 --episodes 5
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import mixedautonomy_env as ma
from agents.evaluate import CheckpointPolicy, episode_policy, load_policy_source
from mixedautonomy_env.observations import CAV_FEATURES
from mixedautonomy_env.protocol import PAPER_NOISE, evaluation_overrides, run_episode

PRESENT = CAV_FEATURES.index("present")


LIGHT_ACTIONS = ("follow", "extend", "end_green")  # mixedautonomy_env.lights: FOLLOW, EXTEND, END_GREEN


def residuals(policy: str, scenario: str, seeds: range) -> tuple[np.ndarray, np.ndarray]:
    """Every present CAV's residual (m/s^2) ``policy`` ("expert", a checkpoint or a .pt2) commands in open windows
    (one per decision: a policy trained with ``hold`` acts once per ``hold`` steps), and the counts of its
    lights' actions (follow, extend, end the green) over the same decisions."""
    env = ma.parallel_env(scenario, **evaluation_overrides(scenario, PAPER_NOISE, "on_faults"))
    expert = policy == "expert"
    learned = None if expert else CheckpointPolicy(load_policy_source(policy))
    act = episode_policy(env, learned, expert)
    values: list[float] = []
    lights = np.zeros(len(LIGHT_ACTIONS), np.int64)

    def recording(obs: dict) -> dict:  # the protocol asks only while a window is open
        actions = act(obs)
        values.extend(float(x) for k, v in actions.items() if k.startswith("cav") and obs[k][PRESENT] > 0
                      for x in np.asarray(v, dtype=float).ravel())  # present CAVs only (empty slots send 0)
        for k, v in actions.items():
            if k.startswith("tl"):
                lights[int(v)] += 1
        return actions

    try:
        for seed in seeds:
            run_episode(env, recording, seed, hold=learned.hold if learned is not None else 1)
    finally:
        env.close()
    return np.array(values), lights


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", help="'expert', a pz-train checkpoint (.pt) or a pz-export program (.pt2)")
    p.add_argument("--scenario", required=True)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=90_000, help="first seed (default: the validation seeds)")
    args = p.parse_args()
    torch.set_num_threads(1)
    v, lights = residuals(args.policy, args.scenario, range(args.seed, args.seed + args.episodes))
    if v.size == 0 and not lights.any():
        print("no actions: no window opened on these seeds")
        return
    if v.size:
        q10, q50, q90 = np.quantile(v, [0.1, 0.5, 0.9])
        print(f"{args.policy} on {args.scenario}: {v.size} CAV actions, mean {v.mean():+.3f} m/s^2, sd {v.std():.3f}, "
              f"q10/q50/q90 {q10:+.3f}/{q50:+.3f}/{q90:+.3f}, share above +0.1: {(v > 0.1).mean():.2f}")
    if lights.any():
        print(f"{args.policy} on {args.scenario}: {lights.sum()} light actions, "
              + ", ".join(f"{name} {n}" for name, n in zip(LIGHT_ACTIONS, lights.tolist())))


if __name__ == "__main__":
    main()
