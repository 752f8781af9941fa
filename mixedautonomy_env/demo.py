"""A short demo on the bundled SUMO: a fault, its detection, the recovery window, and what recovery wins.

    python -m mixedautonomy_env.demo [--scenario merge_1] [--seed 0] [--horizon 0]

One seed of a scenario with its default faults, run twice under the evaluation protocol (the paper's
sensor noise; the leaderboard scores episodes this way): with no recovery (CAVs follow SUMO's
car-following, lights their programmes) and with the family's hand-written expert, which acts only
while a recovery window is open. It prints each fault once, the detections, the windows with what
TTR and NSR mean, the two episodes' metrics side by side, and the expert's recovered share of the
faults' delay. About 4 s on one core for merge_1.
"""

from __future__ import annotations

import argparse

import mixedautonomy_env as ma
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.metrics import EXTRA, METRICS
from mixedautonomy_env.protocol import evaluation_overrides, run_episode

KEY = ("fault_delay_vh", "mean_speed_kmh", "twin_mean_speed_kmh", "outflow_vph", "ttr_s", "nsr", "unrecovered",
       "window_s", "crashes")


def explain(env: ma.MixedAutonomyEnv) -> str:
    """What a window, TTR, NSR and the delay mean, with this scenario's own settings."""
    r = env.config.recovery
    return (f"A recovery window opens at a detection and closes once no detector has fired for {r.hold_time:g} s\n"
            f"and the network's mean speed over the last {r.speed_window:g} s is within {r.tolerance:.0%} of the "
            "fault-free twin's\n(the same seed with no faults, run inside reset). TTR (time to recover) = close - "
            "open;\nNSR = windows closed before the horizon; unrecovered = windows still open at it.\n"
            "fault_delay_vh = vehicle-hours lost against the twin; "
            "recovered share = 1 - delay(controller) / delay(none).")


def print_faults(env: ma.MixedAutonomyEnv) -> None:
    print("faults injected (each once):")
    for inj in (i for i in env.injection_log if i.detail == "start"):
        print(f"  {inj.kind:14s} {inj.start:7.1f} s -> {inj.end:7.1f} s  on {inj.target}")
    print("\ndetections (the fault log):")
    for e in env.fault_log[:8]:
        print(f"  {e.time:7.1f} s  {e.kind:16s} {e.place:16s} {' '.join(e.vehicles)}  {e.detail}")
    if len(env.fault_log) > 8:
        print(f"  ... {len(env.fault_log) - 8} more")


def print_windows(env: ma.MixedAutonomyEnv, label: str) -> None:
    for w in env.recovery_windows:
        end = f"closed {w.closed:7.1f} s, TTR {w.ttr:.1f} s" if w.closed is not None else "still open at the horizon"
        print(f"  {label:10s} opened {w.opened:7.1f} s by {w.cause}; {end}")


def run_demo(scenario: str, seed: int, horizon: int | None = None) -> dict[str, dict]:
    """Run no recovery and the expert on one seed; print the story; return both episodes' metrics."""
    extra = {"horizon": horizon} if horizon else {}
    out = {}
    for name, actions in (("none", "never"), ("expert", "on_faults")):
        env = ma.parallel_env(scenario, **evaluation_overrides(scenario, actions=actions), **extra)
        out[name] = run_episode(env, expert_for(env) if name == "expert" else None, seed)
        if name == "none":
            print(f"{scenario} (seed {seed}): {env.config.description}\n")
            print_faults(env)
            print(f"\n{explain(env)}\n\nrecovery windows:")
        print_windows(env, name)
        env.close()
    none, expert = out["none"], out["expert"]
    print("\nepisode metrics                  none     expert  unit")
    for name, unit in {**METRICS, **EXTRA}.items():
        if name in KEY:
            cells = ["n/a" if ep[name] is None else f"{ep[name]:.4g}" for ep in (none, expert)]
            print(f"  {name:24s} {cells[0]:>10s} {cells[1]:>10s}  {unit}")
    if none["fault_delay_vh"]:
        share = 1 - expert["fault_delay_vh"] / none["fault_delay_vh"]
        print(f"\nThe faults cost {none['fault_delay_vh']:.3f} vehicle-hours against the twin; the expert wins back "
              f"{share:.0%} of it.")
    else:
        print("\nOn this seed the faults cost nothing against the twin (no delay to win back); try another --seed.")
    print("All metrics: env.last_episode; their units: mixedautonomy_env.metrics.METRICS. Next: the quick start "
          "in the README, or docs/faults_and_metrics.md.")
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="merge_1", choices=ma.list_scenarios())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon", type=int, default=0, help="env steps (0: the scenario's own)")
    args = parser.parse_args(argv)
    run_demo(args.scenario, args.seed, args.horizon)


if __name__ == "__main__":
    main()
