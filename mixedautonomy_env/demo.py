"""A short demo episode on the bundled SUMO: a stall, its detection, the recovery and the metrics.

    python -m mixedautonomy_env.demo [--scenario figure_eight_1] [--seed 0] [--stall-at 20] [--horizon 0]

No recovery controller acts (CAVs follow SUMO's car-following, lights their programmes), so this is
the no-recovery reference on one episode.
"""

from __future__ import annotations

import argparse

import mixedautonomy_env as ma
from mixedautonomy_env.metrics import EXTRA, METRICS


def run_demo(scenario: str, seed: int, stall_at: float, horizon: int | None) -> dict[str, float]:
    """Run one episode with one stall at ``stall_at`` s; print its fault log and return its metrics."""
    overrides = {"faults": [{"kind": "stall", "start": stall_at, "duration": 30.0}],
                 "control": {"actions": "never"}}
    if horizon:
        overrides["horizon"] = horizon
    env = ma.parallel_env(scenario, **overrides)
    env.reset(seed=seed)
    while env.agents:
        env.step({})
    print(f"{scenario} (seed {seed}): {env.config.description}")
    print("\ninjected faults:")
    for inj in env.injection_log:
        print(f"  {inj.kind:18s} {inj.start:7.1f} s -> {inj.end:7.1f} s  {inj.target}  ({inj.detail})")
    print("\ndetections (the fault log):")
    for e in env.fault_log[:10]:
        print(f"  {e.time:7.1f} s  {e.kind:16s} {e.place:16s} {' '.join(e.vehicles)}  {e.detail}")
    if len(env.fault_log) > 10:
        print(f"  ... {len(env.fault_log) - 10} more")
    print("\nrecovery windows:")
    for w in env.recovery_windows:
        end = f"{w.closed:7.1f} s, TTR {w.ttr:.1f} s" if w.closed is not None else "still open at the horizon"
        print(f"  opened {w.opened:7.1f} s by {w.cause}; closed {end}")
    summary = env.last_episode
    print("\nepisode metrics:")
    for name, unit in {**METRICS, **EXTRA}.items():
        value = summary[name]
        shown = "n/a" if value is None else f"{value:.4g}"
        print(f"  {name:24s} {shown:>10s}  {unit}")
    env.close()
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="figure_eight_1", choices=ma.list_scenarios())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stall-at", type=float, default=20.0, help="s after the episode start")
    parser.add_argument("--horizon", type=int, default=0, help="env steps (0: the scenario's own)")
    args = parser.parse_args(argv)
    run_demo(args.scenario, args.seed, args.stall_at, args.horizon)


if __name__ == "__main__":
    main()
