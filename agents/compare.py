"""Compare two systems from per-episode metric records (JSON lines), as the paper does.

Each record is one episode: ``{"scenario": ..., "seed": ..., <metric>: value, ...}`` (what
``pz-eval`` writes). Episodes pair up by (scenario, seed). For every metric this gives both means,
the percentage change (new - ref) / |ref| x 100 and a paired t-test (scipy), plus the paper's
throughput improvement (eq. 13, on outflow) and flow equity (eq. 15, on inflow).

When both files carry ``fault_delay_vh`` (vehicle-hours lost against the fault-free twin; suite v5)
it also gives the recovered share of NEW against REF, the leaderboard's rule with REF in the place
of the no-recovery reference (``leaderboard.stats``, numpy only, installed with the package):
per (scenario, seed) ``1 - fault_delay_vh(new) / fault_delay_vh(ref)``, counted where REF's
``fault_delay_vh`` is at least 1% of its ``twin_vehicle_hours``; the IQM with a stratified-bootstrap
95% interval, P(new > ref) paired per seed, the counted and left-out seeds, and the mean
``fault_delay_vh`` and ``nominal_gain_vh`` of both. It means "share recovered" when REF is the
no-recovery run. Usage::

    python -m agents.compare NEW.jsonl REF.jsonl [--scenario ID ...]

Either file may be gzipped (``X.jsonl.gz``, as the committed records are; ``X.jsonl`` is read as
``X.jsonl.gz`` where only that exists).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from agents.records import read_records
from leaderboard.stats import MIN_COST, Episodes, mean_metric, paired_t, summarise
from mixedautonomy_env.metrics import METRICS


def load_records(path: str | Path) -> list[dict]:
    """Per-episode records from a JSON-lines file, plain or gzipped (``X.jsonl``, else ``X.jsonl.gz``:
    :func:`agents.records.read_records`; blank lines skipped)."""
    return read_records(path)


def pair_records(new: list[dict], ref: list[dict]) -> list[tuple[dict, dict]]:
    """Episodes of both systems with the same (scenario, seed), in ``ref`` order."""
    by_key = {(r.get("scenario"), r.get("seed")): r for r in new}
    pairs = [(by_key[k], r) for r in ref if (k := (r.get("scenario"), r.get("seed"))) in by_key]
    if not pairs:
        raise ValueError("no episodes pair up: the two files share no (scenario, seed)")
    return pairs


def _value(record: dict, metric: str) -> float:
    v = record.get(metric)
    return math.nan if v is None else float(v)


def compare(new: list[dict], ref: list[dict], metrics: tuple[str, ...] = tuple(METRICS)) -> dict[str, dict]:
    """Per metric: ``new``, ``ref`` (means), ``change_pct``, ``t``, ``p`` (paired t-test), ``n`` pairs.

    Also ``throughput_improvement_pct`` (eq. 13: outflow) and ``flow_equity_pct`` (eq. 15:
    inflow_new / inflow_ref x 100). Pairs where either value is NaN are left out of that metric; the
    test is :func:`leaderboard.stats.paired_t` (identical values: t 0, p 1; fewer than 2 pairs: NaN).
    """
    pairs = pair_records(new, ref)
    out: dict[str, dict] = {}
    for m in metrics:
        a = np.array([_value(x, m) for x, _ in pairs])
        b = np.array([_value(y, m) for _, y in pairs])
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        row = {"new": float(a.mean()) if len(a) else math.nan, "ref": float(b.mean()) if len(b) else math.nan,
               "n": int(ok.sum())}
        row["change_pct"] = _pct(row["new"], row["ref"])
        test = paired_t(a, b)
        row["t"], row["p"] = test.t, test.p
        out[m] = row
    summary = {"throughput_improvement_pct": out["outflow_vph"]["change_pct"] if "outflow_vph" in out else math.nan,
               "flow_equity_pct": 100.0 * out["inflow_vph"]["new"] / out["inflow_vph"]["ref"]
               if "inflow_vph" in out and out["inflow_vph"]["ref"] else math.nan,
               "pairs": len(pairs)}
    out["summary"] = summary
    return out


def _pct(new: float, ref: float) -> float:
    return 100.0 * (new - ref) / abs(ref) if ref and math.isfinite(ref) else math.nan


def format_table(result: dict[str, dict]) -> str:
    """A plain-text table of :func:`compare`'s result."""
    lines = [f"{'metric':24s} {'new':>12s} {'ref':>12s} {'change %':>9s} {'t':>8s} {'p':>8s} {'n':>4s}"]
    for m, r in result.items():
        if m == "summary":
            continue
        lines.append(f"{m:24s} {r['new']:12.4g} {r['ref']:12.4g} {r['change_pct']:9.1f} {r['t']:8.2f} "
                     f"{r['p']:8.3g} {r['n']:4d}")
    s = result["summary"]
    lines.append(f"throughput improvement (eq. 13): {s['throughput_improvement_pct']:.1f}%   "
                 f"flow equity (eq. 15): {s['flow_equity_pct']:.1f}%   pairs: {s['pairs']}")
    return "\n".join(lines)


def _episodes(records: list[dict]) -> Episodes:
    """Records as scenario -> seed -> record (records without a scenario or seed are skipped)."""
    out: Episodes = {}
    for r in records:
        if r.get("scenario") is not None and r.get("seed") is not None:
            out.setdefault(str(r["scenario"]), {})[r["seed"]] = r
    return out


def _has_delay(records: list[dict]) -> bool:
    return any(r.get("fault_delay_vh") is not None for r in records)


def recovered(new: list[dict], ref: list[dict], reps: int = 2000, seed: int = 0) -> dict | None:
    """The recovered share of ``new`` against ``ref`` (leaderboard.stats.summarise with ``ref`` as
    the zero), or None when either file carries no ``fault_delay_vh``. Keys: ``iqm``, ``ci``,
    ``p_vs_ref``, ``counted``, ``left_out`` (by reason), ``crashes`` and ``crash_diff`` (new - ref),
    and ``new`` / ``ref`` mean ``fault_delay_vh`` and ``nominal_gain_vh`` (vehicle-hours)."""
    if not (_has_delay(new) and _has_delay(ref)):
        return None
    a, b = _episodes(new), _episodes(ref)
    s = summarise(a, b, reps=reps, seed=seed)
    return {"iqm": s["iqm"], "ci": s["ci"], "p_vs_ref": s["p_vs_none"], "counted": s["counted"],
            "left_out": s["left_out"], "crashes": s["crashes"], "crash_diff": s["crash_diff"],
            **{side: {k: mean_metric(eps, k) for k in ("fault_delay_vh", "nominal_gain_vh")}
               for side, eps in (("new", a), ("ref", b))}}


def format_recovered(r: dict) -> str:
    """Plain text of :func:`recovered`'s result."""
    lo, hi = r["ci"]
    why = ", ".join(f"{n} {k}" for k, n in r["left_out"].items() if n)
    return "\n".join([
        f"recovered share of new against ref (1 - fault_delay_vh new / ref; a seed counts where ref's delay is "
        f">= {MIN_COST:.0%} of its twin's vehicle-hours):",
        f"  IQM {r['iqm']:.3f} [{lo:.3f}, {hi:.3f}] (95% stratified bootstrap)   P(new > ref) {r['p_vs_ref']:.3f}   "
        f"seeds counted {r['counted']}, left out {sum(r['left_out'].values())}" + (f" ({why})" if why else ""),
        f"  fault_delay_vh new {r['new']['fault_delay_vh']:.4g} ref {r['ref']['fault_delay_vh']:.4g}   "
        f"nominal_gain_vh new {r['new']['nominal_gain_vh']:.4g} ref {r['ref']['nominal_gain_vh']:.4g}   "
        f"crashes new - ref {r['crash_diff']:+.3f} per episode (counted seeds)"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Compare per-episode metric records of two systems.")
    parser.add_argument("new", help="JSON-lines records of the system under test (.jsonl or .jsonl.gz)")
    parser.add_argument("ref", help="JSON-lines records of the reference system (.jsonl or .jsonl.gz)")
    parser.add_argument("--scenario", nargs="+", help="only these scenarios (default: all)")
    args = parser.parse_args(argv)
    new, ref = load_records(args.new), load_records(args.ref)
    if args.scenario:
        new, ref = ([r for r in rs if r.get("scenario") in args.scenario] for rs in (new, ref))
    print(format_table(compare(new, ref)))
    share = recovered(new, ref)
    if share is not None:
        print(format_recovered(share))


if __name__ == "__main__":
    main()
