"""Outflow against inflow, fault-free and with no recovery: where each open scenario breaks down.

    python benchmarks/fundamental_diagram.py [--scenario ID ...] [--inflows 1400,1600,...] [--seeds 5]
                                             [--workers 2] [--out docs/fundamental_diagram]

For every (scenario, inflow, seed) one episode runs the evaluation protocol's no-recovery reference
(``mixedautonomy_env.protocol``: the scenario's default faults, the paper's sensor noise, the gate
shut) with ``demand.inflow`` set to the inflow (veh/h; the highway's on the merge). Its fault-free
twin, run inside the same reset on the same seed, gives the fault-free outflow (``twin_outflow_vph``),
so each episode yields both curves on paired seeds. Outflow is over the whole episode (warm-up
excluded), as ``outflow_vph`` everywhere in the suite, so its start-up (the network filling, about
30 s of the bottleneck's 500 s) keeps it a few per cent below a steady-state count.

Rows go to ``<out>/records.jsonl`` as they finish (a rerun skips the ones already there, read from
``records.jsonl`` or the committed ``records.jsonl.gz``: ``agents.records``); the
script then writes ``<out>/table.md`` (means and standard deviations per point, the fault-free peak
and each variant's drop at its own inflow) and ``<out>/fundamental_diagram.png``. Seeds are
2000 + i: never the evaluation seeds.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from agents.records import open_append, read_records

SCENARIOS = ("bottleneck_0", "bottleneck_1", "bottleneck_2", "bottleneck_unseen", "merge_0", "merge_1", "merge_2",
             "merge_unseen")
# inflows as fractions of each scenario's own default inflow
FRACTIONS = (0.6, 0.7, 0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.3)
SEED0 = 2000


def run_point(scenario: str, inflow: float, seed: int) -> dict:
    """One no-recovery episode at ``inflow`` veh/h; its metrics and its twin's."""
    import mixedautonomy_env as ma
    from mixedautonomy_env.protocol import evaluation_overrides, run_episode

    env = ma.parallel_env(scenario, demand={"inflow": inflow}, **evaluation_overrides(scenario, actions="never"))
    try:
        m = run_episode(env, None, seed)
    finally:
        env.close()
    keep = ("outflow_vph", "twin_outflow_vph", "mean_speed_kmh", "twin_mean_speed_kmh", "fault_delay_vh",
            "twin_vehicle_hours", "injected", "window_s", "crashes", "max_insertion_backlog")
    return {"scenario": scenario, "inflow": inflow, "seed": seed, **{k: m[k] for k in keep}}


def default_inflow(scenario: str) -> float:
    import mixedautonomy_env as ma

    return ma.load_scenario(scenario).demand.inflow


def points(scenarios: list[str], inflows: list[float] | None, seeds: int) -> list[tuple[str, float, int]]:
    out = []
    for sid in scenarios:
        grid = inflows or [round(f * default_inflow(sid) / 50) * 50 for f in FRACTIONS]
        out += [(sid, float(q), SEED0 + i) for q in grid for i in range(seeds)]
    return out


def load(path: Path) -> list[dict]:
    """The rows of ``records.jsonl``, else of the committed ``records.jsonl.gz`` ([] if neither)."""
    return read_records(path, missing_ok=True)


def summarise(rows: list[dict]) -> dict[str, list[dict]]:
    """Per scenario, per inflow: mean and std of both outflows, and the fault cost (% of the twin)."""
    out: dict[str, list[dict]] = {}
    for sid in sorted({r["scenario"] for r in rows}):
        for q in sorted({r["inflow"] for r in rows if r["scenario"] == sid}):
            rs = [r for r in rows if r["scenario"] == sid and r["inflow"] == q]
            free, none = np.array([r["twin_outflow_vph"] for r in rs]), np.array([r["outflow_vph"] for r in rs])
            out.setdefault(sid, []).append({"inflow": q, "n": len(rs), "free": free.mean(), "free_sd": free.std(ddof=1)
                                            if len(rs) > 1 else 0.0, "none": none.mean(),
                                            "none_sd": none.std(ddof=1) if len(rs) > 1 else 0.0,
                                            "cost_pct": 100 * (1 - none.mean() / free.mean())})
    return out


def table(summary: dict[str, list[dict]], command: str, date: str | None = None) -> str:
    """The markdown page of ``summary`` (:func:`summarise`), produced by ``command`` on ``date`` (today)."""
    lines = ["# Fundamental diagrams (suite v5)", "",
             f"Generated {date or datetime.date.today()} by `{command}`. Outflow in veh/h over the whole episode, mean "
             "(sd) over paired seeds; fault-free = the episode's twin; none = the default faults and sensor "
             "noise, no recovery. Cost = 1 - none / fault-free.", ""]
    for sid, rows in summary.items():
        own = default_inflow(sid)
        peak = max(rows, key=lambda r: r["free"])
        at = min(rows, key=lambda r: abs(r["inflow"] - own))
        lines += [f"## {sid} (default inflow {own:.0f} veh/h)", "",
                  f"Fault-free peak {peak['free']:.0f} veh/h at inflow {peak['inflow']:.0f}; at its own inflow "
                  f"{at['inflow']:.0f}: fault-free {at['free']:.0f} ({100 * (at['free'] / peak['free'] - 1):+.0f}% of "
                  f"the peak), none {at['none']:.0f} ({100 * (at['none'] / peak['free'] - 1):+.0f}% of the peak).", "",
                  "| inflow | seeds | fault-free | none | cost |", "|---|---|---|---|---|"]
        lines += [f"| {r['inflow']:.0f} | {r['n']} | {r['free']:.0f} ({r['free_sd']:.0f}) | {r['none']:.0f} "
                  f"({r['none_sd']:.0f}) | {r['cost_pct']:+.1f}% |" for r in rows]
        lines.append("")
    return "\n".join(lines)


def plot(summary: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(summary)
    cols = min(n, 4)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4 * cols, 3.4 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax, (sid, rows) in zip(axes.ravel(), summary.items()):
        q = [r["inflow"] for r in rows]
        ax.errorbar(q, [r["free"] for r in rows], [r["free_sd"] for r in rows], marker="o", label="fault-free")
        ax.errorbar(q, [r["none"] for r in rows], [r["none_sd"] for r in rows], marker="s", label="faults, none")
        ax.plot(q, q, ":", color="grey", label="outflow = inflow")
        ax.axvline(default_inflow(sid), color="k", lw=0.8, ls="--")
        ax.set_title(sid)
        ax.set_xlabel("inflow (veh/h)")
        ax.set_ylabel("outflow (veh/h)")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--inflows", help="comma-separated veh/h (default: fractions of each scenario's own inflow)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("docs/fundamental_diagram"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    records = args.out / "records.jsonl"
    done = {(r["scenario"], r["inflow"], r["seed"]) for r in load(records)}
    inflows = [float(x) for x in args.inflows.split(",")] if args.inflows else None
    todo = [p for p in points(args.scenario, inflows, args.seeds) if p not in done]
    if todo:  # new rows go to a plain records.jsonl (holding the .gz's rows first), never to the .gz
        with ProcessPoolExecutor(args.workers) as pool, open_append(records) as f:
            for row in pool.map(run_point, *zip(*todo)):
                f.write(json.dumps(row) + "\n")
                f.flush()
    rows = [r for r in load(records) if r["scenario"] in args.scenario]
    summary = summarise(rows)
    command = "python benchmarks/fundamental_diagram.py " + " ".join(sys.argv[1:] if argv is None else argv)
    (args.out / "table.md").write_text(table(summary, command.strip()))
    plot(summary, args.out / "fundamental_diagram.png")
    print(table(summary, command.strip()))


if __name__ == "__main__":
    main()
