"""Headroom v5: do the faults cost, and does an expert win the cost back? none vs expert vs random.

    python benchmarks/headroom.py [--scenario ID ...] [--seeds 1000-1049] [--workers 2]
                                  [--out benchmarks/results/headroom_v5.jsonl] [--table FILE.md] [--table-only]

Every (scenario, controller, seed) episode runs the evaluation protocol (``mixedautonomy_env.protocol``:
default faults + sensor noise, act-only-on-faults gate; "none" with the gate shut). Episodes are
appended to ``--out`` as JSON lines as they finish and skipped when already there, so a killed run
resumes where it stopped. The committed records are gzipped (``--out`` + ``.gz``, read where ``--out``
is absent; new episodes go to a plain ``--out`` that starts with them: ``agents.records``);
``--table-only`` gives the table of what is there and runs nothing. The table gives, per scenario:

* the fault cost under none: 1 - none / twin of the family's headline metric (mean speed; outflow on
  the bottleneck), paired per seed against the episode's own fault-free twin, with a 95% t-interval,
  and the mean ``fault_delay_vh``;
* per controller, the recovered share of ``fault_delay_vh`` (``leaderboard.stats``: 1 - controller /
  none per seed, seeds where the faults cost under 1% of the twin's vehicle-hours left out): its IQM
  with a stratified-bootstrap 95% interval, its mean, and the p-value of a paired t-test of the
  delay against none's (two-sided); TTR over the windows that closed, the share of windows closed
  before the horizon, and crashes (difference from none, paired p).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy import stats

from agents.records import open_append, read_records

DEFAULT_SCENARIOS = ("figure_eight_1", "figure_eight_unseen", "merge_1", "merge_unseen", "grid_0", "grid_unseen",
                     "bottleneck_1", "bottleneck_unseen")
CONTROLLERS = ("none", "expert", "random")


def run_block(scenario: str, controller: str, seeds: list[int]) -> list[dict]:
    """Episodes of one controller on one scenario (one process, one env)."""
    import mixedautonomy_env as ma
    from mixedautonomy_env.experts import expert_for
    from mixedautonomy_env.protocol import evaluation_overrides, run_episode

    env = ma.parallel_env(scenario, **evaluation_overrides(scenario, actions="never" if controller == "none"
                                                           else "on_faults"))
    out = []
    for seed in seeds:
        if controller == "expert":
            policy = expert_for(env)
        elif controller == "random":
            rng = np.random.default_rng(seed)
            for i, agent in enumerate(env.possible_agents):
                env.action_space(agent).seed(int(rng.integers(2**31)) + i)
            policy = lambda obs: {a: env.action_space(a).sample() for a in obs}  # noqa: E731
        else:
            policy = None
        metrics = run_episode(env, policy, seed)
        out.append({"scenario": scenario, "controller": controller, "seed": seed, **metrics})
    env.close()
    return out


def paired(rows: list[dict], scenario: str, controller: str, metric: str) -> tuple[float, float, float, float, int]:
    """(mean, diff from none, half-width of its 95% interval, p-value, n) over seeds both have
    (:func:`leaderboard.stats.paired_t`)."""
    from leaderboard.stats import paired_t

    by = {(r["controller"], r["seed"]): r.get(metric) for r in rows if r["scenario"] == scenario}
    seeds = sorted(s for (c, s) in by if c == controller and (("none", s) in by))
    a = np.array([by[(controller, s)] for s in seeds], float)
    b = np.array([by[("none", s)] for s in seeds], float)
    ok = np.isfinite(a) & np.isfinite(b)
    test = paired_t(a[ok], b[ok])
    return (float(a[ok].mean()) if ok.any() else math.nan), test.diff, test.hi - test.diff, test.p, test.n


def _episodes(rows: list[dict], scenario: str, controller: str) -> dict[str, dict[int, dict]]:
    return {scenario: {r["seed"]: r for r in rows if r["scenario"] == scenario and r["controller"] == controller}}


def fault_cost(rows: list[dict], scenario: str, metric: str) -> tuple[float, float, float, int]:
    """(twin mean, mean cost %, half-width of its 95% t-interval, n) of none's ``metric`` against the twin."""
    pairs = [(r[f"twin_{metric}"], r[metric]) for r in rows if r["scenario"] == scenario
             and r["controller"] == "none" and r.get(f"twin_{metric}")]
    if not pairs:
        return math.nan, math.nan, math.nan, 0
    twin, none = (np.array(x, float) for x in zip(*pairs))
    cost = 100 * (1 - none / twin)
    half = stats.t.ppf(0.975, len(cost) - 1) * cost.std(ddof=1) / math.sqrt(len(cost)) if len(cost) > 1 else math.nan
    return float(twin.mean()), float(cost.mean()), float(half), len(cost)


def recovered(rows: list[dict], scenario: str, controller: str) -> tuple[float, float, float, float, float, int]:
    """(IQM, CI low, CI high, mean, p of the paired delay t-test, counted seeds) of the recovered share."""
    from leaderboard.stats import paired_t, recovered_by_seed, recovered_share, stratified_bootstrap

    none = _episodes(rows, scenario, "none")
    share = recovered_share(_episodes(rows, scenario, controller), none)
    values = share.get(scenario, np.empty(0))
    if len(values) < 2:
        return math.nan, math.nan, math.nan, math.nan, math.nan, len(values)
    point, lo, hi = stratified_bootstrap(share)
    seeds = sorted(recovered_by_seed(_episodes(rows, scenario, controller), none).get(scenario, {}))
    a = np.array([_episodes(rows, scenario, controller)[scenario][s]["fault_delay_vh"] for s in seeds])
    b = np.array([none[scenario][s]["fault_delay_vh"] for s in seeds])
    p = paired_t(a, b).p
    return point, lo, hi, float(values.mean()), p, len(values)


def windows(rows: list[dict], scenario: str, controller: str) -> tuple[float, float]:
    """(mean TTR over closed windows in s, share of windows closed before the horizon)."""
    rs = [r for r in rows if r["scenario"] == scenario and r["controller"] == controller]
    ttr = [r["ttr_s"] for r in rs if r.get("ttr_s") is not None]
    opened = sum(r["nsr"] + r["unrecovered"] for r in rs)
    return (float(np.mean(ttr)) if ttr else math.nan), (sum(r["nsr"] for r in rs) / opened if opened else math.nan)


def table(rows: list[dict]) -> str:
    """Markdown table: the fault cost under none, and each controller's recovered share, TTR, crashes."""
    import mixedautonomy_env as ma
    from mixedautonomy_env import families

    lines = ["| scenario | headline | twin | fault cost [95% CI] | delay none (veh-h) | controller | seeds | "
             "recovered IQM [95% CI] | mean | p (delay) | TTR s | windows closed | crashes (diff, p) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for sid in dict.fromkeys(r["scenario"] for r in rows):
        metric = families.get(ma.load_scenario(sid).family).headline
        twin, cost, half, n = fault_cost(rows, sid, metric)
        delay = np.mean([r["fault_delay_vh"] for r in rows if r["scenario"] == sid and r["controller"] == "none"])
        head = f"| {sid} | {metric} | {twin:.1f} | {cost:+.1f}% [{cost - half:+.1f}, {cost + half:+.1f}] | {delay:.3f}"
        ttr, closed = windows(rows, sid, "none")
        ncrash = np.mean([r["crashes"] for r in rows if r["scenario"] == sid and r["controller"] == "none"])
        lines.append(f"{head} | none | {n} | 0 | 0 | - | {ttr:.1f} | {closed:.0%} | {ncrash:.2f} |")
        for c in CONTROLLERS[1:]:
            if not any(r["scenario"] == sid and r["controller"] == c for r in rows):
                continue
            point, lo, hi, mean, p, k = recovered(rows, sid, c)
            ttr, closed = windows(rows, sid, c)
            cm, cd, _, cp, _ = paired(rows, sid, c, "crashes")
            lines.append(f"{head} | {c} | {k} | {point:+.2f} [{lo:+.2f}, {hi:+.2f}] | {mean:+.2f} | {p:.2g} | "
                         f"{ttr:.1f} | {closed:.0%} | {cm:.2f} ({cd:+.2f}, {cp:.2g}) |")
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", nargs="+", default=list(DEFAULT_SCENARIOS))
    parser.add_argument("--controller", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS)
    parser.add_argument("--seeds", default="1000-1049", help="first-last (inclusive); never tune on these")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--block", type=int, default=10, help="seeds per task")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/headroom_v5.jsonl"))
    parser.add_argument("--table", type=Path, help="also write the Markdown table here")
    parser.add_argument("--table-only", action="store_true",
                        help="only give the table of what --out holds now: run no episodes")
    args = parser.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    rows = read_records(args.out, missing_ok=True)  # --out, else the committed --out.gz
    done = {(r["scenario"], r["controller"], r["seed"]) for r in rows}
    tasks = []
    for sid in args.scenario:
        for c in () if args.table_only else args.controller:
            todo = [s for s in seeds if (sid, c, s) not in done]
            tasks += [(sid, c, todo[i:i + args.block]) for i in range(0, len(todo), args.block)]
    if tasks:  # new episodes go to a plain --out (holding the .gz's rows first), never to the .gz
        with ProcessPoolExecutor(args.workers) as pool, open_append(args.out) as f:
            futures = [pool.submit(run_block, *t) for t in tasks]
            for i, fut in enumerate(futures):
                for r in fut.result():
                    f.write(json.dumps(r) + "\n")
                    rows.append(r)
                f.flush()
                print(f"[{i + 1}/{len(futures)}] {tasks[i][0]} {tasks[i][1]} seeds {tasks[i][2][0]}..{tasks[i][2][-1]}",
                      file=sys.stderr, flush=True)
    wanted = [r for r in rows if r["scenario"] in args.scenario and r["seed"] in set(seeds)]
    text = table(wanted)
    print(text)
    if args.table:
        args.table.write_text(text + "\n")


if __name__ == "__main__":
    main()
