"""Where a controller's fault_delay_vh comes from: its regular arrival curve against the twin's.

    python benchmarks/arrival_gap.py [--scenario grid_0] [--seeds 0-19] [--controllers none expert]
                                     [--out benchmarks/results/arrival_gap_grid_0.md]

``fault_delay_vh`` on an open network is the area between the fault-free twin's cumulative arrivals of
the regular demand and the episode's (``metrics.open_delay``); vehicles a demand surge adds are in
neither curve. Per controller (the evaluation protocol, as ``benchmarks/headroom.py`` runs it) and
seed this prints the delay, the regular and the surge arrivals, and the curves' gap (vehicles) at
mid-episode, at its largest and at the end; then the means over seeds where no recovery lost at
least 0.05 veh-h, and each controller's difference from none. Tuning seeds only (0-19 by default):
never the evaluation seeds. It answers, for instance, why the grid's max-pressure expert has more
arrivals than no recovery yet more delay (``docs/suite_v5.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

KEYS = ("fault_delay_vh", "regular", "surge", "gap_mid", "gap_max", "gap_end")


def episode(env, controller: str, seed: int) -> dict[str, float]:
    """One episode's delay, arrivals and arrival-curve gaps."""
    from mixedautonomy_env.experts import expert_for
    from mixedautonomy_env.protocol import run_episode

    m = run_episode(env, expert_for(env) if controller == "expert" else None, seed)
    curves = env.arrival_curves()
    if curves is None:
        raise SystemExit(f"{env.config.id} is a closed network or has no twin: there are no arrival curves")
    twin, mine = curves
    gap = twin - mine
    return {"fault_delay_vh": m["fault_delay_vh"], "regular": int(mine[-1]), "surge": int(m["arrived"] - mine[-1]),
            "gap_mid": int(gap[len(gap) // 2]), "gap_max": int(gap.max()), "gap_end": int(gap[-1])}


def run(scenario: str, controllers: list[str], seeds: list[int]) -> dict[tuple[str, int], dict]:
    import mixedautonomy_env as ma
    from mixedautonomy_env.protocol import evaluation_overrides

    out = {}
    for c in controllers:
        actions = "never" if c == "none" else "on_faults"
        env = ma.parallel_env(scenario, **evaluation_overrides(scenario, actions=actions))
        out.update(((c, s), episode(env, c, s)) for s in seeds)
        env.close()
    return out


def table(scenario: str, rows: dict[tuple[str, int], dict], controllers: list[str], seeds: list[int]) -> str:
    kept = [s for s in seeds if rows[("none", s)]["fault_delay_vh"] >= 0.05]
    lines = [f"{scenario}, seeds {seeds[0]}-{seeds[-1]} ({len(kept)} where none lost at least 0.05 veh-h); "
             "means, and the difference from none [share of seeds where it is larger]:", "",
             "| controller | " + " | ".join(KEYS) + " |", "|---|" + "---|" * len(KEYS)]
    for c in controllers:
        cells = []
        for k in KEYS:
            mine = np.array([rows[(c, s)][k] for s in kept], float)
            none = np.array([rows[("none", s)][k] for s in kept], float)
            cells.append(f"{mine.mean():.2f}" + ("" if c == "none" else
                                                  f" ({np.mean(mine - none):+.2f} [{np.mean(mine > none):.0%}])"))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="grid_0")
    ap.add_argument("--seeds", default="0-19", help="LO-HI, tuning seeds")
    ap.add_argument("--controllers", nargs="+", default=["none", "expert"])
    ap.add_argument("--out", type=Path, help="also write the table here")
    args = ap.parse_args(argv)
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    if any(s >= 1000 for s in seeds):
        ap.error("--seeds: use tuning seeds (below 1000), never the evaluation seeds")
    controllers = ["none"] + [c for c in args.controllers if c != "none"]
    text = table(args.scenario, run(args.scenario, controllers, seeds), controllers, seeds)
    print(text, end="")
    if args.out:
        args.out.write_text(f"`python benchmarks/arrival_gap.py --scenario {args.scenario} --seeds {args.seeds}`\n\n"
                            + text)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
