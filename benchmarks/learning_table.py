"""The learning study's table (issue 10) from a pz-study output folder.

    pz-study --plan learning --workers 2 --out runs/study/learning
    python benchmarks/learning_table.py runs/study/learning [--plan learning] > docs/learning/study.md
    python benchmarks/learning_table.py docs/learning/study_team --plan learning_team > docs/learning/study_team.md

Per variant (each family's seen variant and its unseen one): the headline metric (mean speed km/h;
outflow veh/h on the bottleneck) of none, expert, ppo and ppo-attn, where a trained system's value on
an evaluation seed is the mean over its training seeds (``agents.study.load_results``); then the paired
differences by evaluation seed ppo-attn - none, ppo-attn - ppo and ppo-attn - expert with 95%
t-intervals and paired t-test p-values, and mean crashes per episode. A row is marked **beats none**
when ppo-attn - none is positive with p < 0.05 and ppo-attn has no more crashes than none (mean).

Then suite v5's recovered share of ``fault_delay_vh`` per variant and system (``leaderboard.stats``:
1 - delay(system) / delay(none) per evaluation seed, IQM with a stratified-bootstrap 95% interval),
with the paired t-test of ``fault_delay_vh`` against none and TTR. Issue 26's bar, per variant:
ppo-attn's share is at least half the expert's (IQMs), its delay below none's at p < 0.05, and no
more crashes than none (mean).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.study import load_plan, load_results, paired_arrays, paired_stat
from agents.validation import headline_metric
from leaderboard.stats import summarise

SYSTEMS = ("none", "expert", "ppo", "ppo-attn")


def fmt(st) -> str:
    return f"{st.diff:+.2f} [{st.lo:+.2f}, {st.hi:+.2f}] (p {st.p:.2g})"


def rows(plan, results) -> list[str]:
    out = ["| variant | metric | none | expert | ppo | ppo-attn | ppo-attn - none | ppo-attn - ppo | "
           "ppo-attn - expert | crashes none / ppo / ppo-attn | verdict |", "|" + "---|" * 11]
    for variant in plan.variants:
        metric = headline_metric(plan.families[variant])
        if any((s, variant) not in results for s in SYSTEMS):
            out.append(f"| {variant} | {metric} | (incomplete) |" + " |" * 8)
            continue
        mean = {s: paired_arrays(results[(s, variant)], results[(s, variant)], metric)[0].mean() for s in SYSTEMS}
        vs = {b: paired_stat(*paired_arrays(results[("ppo-attn", variant)], results[(b, variant)], metric))
              for b in ("none", "ppo", "expert")}
        crash = {s: paired_arrays(results[(s, variant)], results[(s, variant)], "crashes")[0].mean()
                 for s in ("none", "ppo", "ppo-attn")}
        beats = vs["none"].diff > 0 and vs["none"].p < 0.05 and crash["ppo-attn"] <= crash["none"]
        role = "seen" if variant in plan.seen else "unseen"
        out.append(f"| {variant} ({role}) | {metric} | " + " | ".join(f"{mean[s]:.2f}" for s in SYSTEMS)
                   + f" | {fmt(vs['none'])} | {fmt(vs['ppo'])} | {fmt(vs['expert'])} | "
                   + " / ".join(f"{crash[s]:.2f}" for s in ("none", "ppo", "ppo-attn"))
                   + f" | {'**beats none**' if beats else 'no'} |")
    return out


def recovered_rows(plan, results) -> list[str]:
    """The recovered-share table (see the module docstring)."""
    out = ["| variant | system | recovered IQM [95% CI] | seeds | p (delay vs none) | TTR s | crashes - none | "
           "issue 26's bar |", "|" + "---|" * 8]
    for variant in plan.variants:
        none = results.get(("none", variant))
        if not none:
            continue
        shares = {}
        for system in ("expert", "ppo", "ppo-attn"):
            mine = results.get((system, variant))
            if not mine:
                continue
            r = summarise({variant: mine}, {variant: none})
            shares[system] = r["iqm"]
            delay = paired_stat(*paired_arrays(mine, none, "fault_delay_vh"))
            ttr = paired_arrays(mine, mine, "ttr_s")[0]
            ttr_s = float(ttr.mean()) if len(ttr) else float("nan")
            bar = ""
            if system == "ppo-attn" and "expert" in shares:
                met = (r["iqm"] >= 0.5 * shares["expert"] and delay.diff < 0 and delay.p < 0.05
                       and not r["crash_diff"] > 0)
                bar = "**met**" if met else "not met"
            lo, hi = r["ci"]
            out.append(f"| {variant} | {system} | {r['iqm']:+.2f} [{lo:+.2f}, {hi:+.2f}] | {r['counted']} | "
                       f"{delay.p:.2g} | {ttr_s:.1f} | {r['crash_diff']:+.2f} | {bar} |")
    return out


def cost_rows(folder: Path) -> list[str]:
    """Each training run's frames, CPU and wall minutes from the study's ``cost.json`` (none if absent)."""
    cost = folder / "cost.json"
    if not cost.is_file():
        return []
    tasks = [t for inv in json.loads(cost.read_text())["invocations"] for t in inv["tasks"] if t["kind"] == "train"]
    out = ["| run | frames (decisions) | CPU min | wall min |", "|---|---|---|---|"]
    out += [f"| {t['name'].removeprefix('train ')} | {t['frames']} | {t['cpu_s'] / 60:.1f} | {t['wall_s'] / 60:.1f} |"
            for t in tasks]
    return out


def report(plan_name: str, folder: Path) -> str:
    """The study's tables as markdown: the headline table, the recovered share, the CPU time and the
    training runs' cost (what ``main`` prints)."""
    plan = load_plan(plan_name)
    results = load_results(plan, folder)
    n = len(plan.eval_seeds)
    frames = ", ".join(f"{v} {plan.frames[v]}" for v in plan.seen)
    out = [f"Held-out evaluation seeds {plan.eval_seeds[0]}-{plan.eval_seeds[-1]} ({n}), training seeds "
           f"{list(plan.train_seeds)}, frames per run: {frames}; paired by evaluation seed.", "", *rows(plan, results),
           "", "Recovered share of the faults' delay (suite v5; seeds where no recovery lost under 1% of the twin's "
           "vehicle-hours are left out):", "", *recovered_rows(plan, results)]
    cost = folder / "cost.json"
    if cost.is_file():
        c = json.loads(cost.read_text())
        out += ["", f"CPU time of the study (all subprocesses): {c.get('total_cpu_s', 0) / 3600:.2f} h, "
                f"{c.get('total_wall_s', 0) / 60:.1f} min of wall time.", "", *cost_rows(folder)]
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="the pz-study output folder")
    parser.add_argument("--plan", default="learning")
    args = parser.parse_args()
    print(report(args.plan, args.out), end="")


if __name__ == "__main__":
    main()
