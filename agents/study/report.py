"""The study's report from what an output folder holds: the analogues of the paper's Tables 1 and 4-12
(``OUT/tables/*.md`` and ``.csv``), suite v5's recovered share, the claims table (``OUT/claims.*``) and
the plots."""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents import ALGOS
from agents.study.claims import CLAIMS, LABELS, SEEN_METRICS, UNSEEN_METRICS, Claim
from agents.study.files import atomic_write
from agents.study.plan import Plan
from agents.study.plots import write_plots
from agents.study.stats import Stat, _pct, load_results, paired_arrays, paired_stat, pooled_stat, verdict


class Report:
    """Everything the tables, plots and claims read: per-(system, variant) results and comparisons."""

    def __init__(self, plan: Plan, out: Path) -> None:
        self.plan, self.out = plan, out
        self.results = load_results(plan, out)
        present = {s for s, _ in self.results}
        self.systems = tuple(s for s in plan.system_order if s in present)
        subject = next((a for a in ALGOS if a in plan.algos), plan.algos[0])
        self.subject = subject
        self.comparisons = tuple((subject, s) for s in (*[a for a in plan.algos if a != subject], *plan.references))

    def mean(self, system: str, variant: str, metric: str) -> tuple[float, float, int]:
        """(mean, 95% half-width, n) of one system on one variant over evaluation seeds."""
        from scipy import stats

        rows = self.results.get((system, variant), {})
        v = np.array([r[metric] for r in rows.values() if math.isfinite(r[metric])])
        if not len(v):
            return math.nan, math.nan, 0
        half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
        return float(v.mean()), half, len(v)

    def pair(self, a: str, b: str, variant: str, metric: str) -> Stat:
        return paired_stat(*paired_arrays(self.results.get((a, variant)), self.results.get((b, variant)), metric))

    def pooled(self, a: str, b: str, variants: Sequence[str], metric: str) -> Stat:
        return pooled_stat([paired_arrays(self.results.get((a, v)), self.results.get((b, v)), metric)
                            for v in variants])

    def pooled_mean(self, system: str, variants: Sequence[str], metric: str) -> float:
        means = [self.mean(system, v, metric)[0] for v in variants]
        means = [m for m in means if math.isfinite(m)]
        return float(np.mean(means)) if means else math.nan


def _shown(path: str | Path) -> str:
    """A plan's path as the tables show it: from the repository root when it lies inside one (so a
    report reads the same in every checkout), else as given."""
    path = Path(path).resolve()
    for parent in path.parents:
        if (parent / "pyproject.toml").is_file() and (parent / "configs").is_dir():
            return path.relative_to(parent).as_posix()
    return str(path)


def _f(x: float, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def _fd(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:+.3g}"


def _fp(p: float) -> str:
    return "-" if not math.isfinite(p) else f"{p:.2g}"


def _ci(st: Stat) -> str:
    if st.n == 0:
        return "-"
    if not math.isfinite(st.lo):
        return f"{_fd(st.diff)} [n={st.n}]"
    return f"{_fd(st.diff)} [{_fd(st.lo)}, {_fd(st.hi)}]"


def _ci_pct(st: Stat) -> str:
    if not math.isfinite(st.change_pct):
        return "-"
    if not math.isfinite(st.change_lo):
        return f"{st.change_pct:+.1f}%"
    return f"{st.change_pct:+.1f}% [{st.change_lo:+.1f}, {st.change_hi:+.1f}]"


class Table:
    """A table written as Markdown (display strings) and CSV (numbers)."""

    def __init__(self, name: str, title: str, note: str = "") -> None:
        self.name, self.title, self.note = name, title, note
        self.md_columns: list[str] = []
        self.md_rows: list[list[str]] = []
        self.csv_rows: list[dict[str, Any]] = []

    def add(self, md: dict[str, str], data: dict[str, Any]) -> None:
        for k in md:
            if k not in self.md_columns:
                self.md_columns.append(k)
        self.md_rows.append([md.get(k, "") for k in self.md_columns])
        self.csv_rows.append(data)

    def markdown(self) -> str:
        lines = [f"## {self.title}", ""]
        if self.note:
            lines += [self.note, ""]
        if not self.md_rows:
            return "\n".join(lines + ["(no results yet)", ""])
        width = len(self.md_columns)
        lines.append("| " + " | ".join(self.md_columns) + " |")
        lines.append("|" + "---|" * width)
        for row in self.md_rows:
            lines.append("| " + " | ".join(row + [""] * (width - len(row))) + " |")
        return "\n".join(lines) + "\n"

    def write(self, folder: Path) -> None:
        atomic_write(folder / f"{self.name}.md", self.markdown())
        columns: list[str] = []
        for row in self.csv_rows:
            columns += [k for k in row if k not in columns]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns or ["empty"])
        writer.writeheader()
        for row in self.csv_rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})
        atomic_write(folder / f"{self.name}.csv", buf.getvalue())


def _csv_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return v


def _stat_fields(prefix: str, st: Stat) -> dict[str, Any]:
    return {f"{prefix}_n": st.n, f"{prefix}_diff": st.diff, f"{prefix}_lo": st.lo, f"{prefix}_hi": st.hi,
            f"{prefix}_p": st.p, f"{prefix}_change_pct": st.change_pct}


def comparison_table(rep: Report, name: str, title: str, variants: Sequence[str], metrics: Sequence[str],
                     note: str = "", pooled: bool = False) -> Table:
    """Rows (variant, metric) - or (metric) pooled over ``variants`` - with each system's mean and the
    subject's paired differences against the others."""
    table = Table(name, title, note)
    groups = [("mean over " + ", ".join(variants), list(variants))] if pooled else [(v, [v]) for v in variants]
    for label, vs in groups:
        for m in metrics:
            md = {"variants" if pooled else "variant": label if not pooled else f"{len(vs)} variants",
                  "metric": LABELS.get(m, m)}
            data: dict[str, Any] = {"variants" if pooled else "variant": ";".join(vs), "metric": m}
            for s in rep.systems:
                mean = rep.pooled_mean(s, vs, m) if pooled else rep.mean(s, vs[0], m)[0]
                md[s] = _f(mean)
                data[f"mean_{s}"] = mean
            for a, b in rep.comparisons:
                st = rep.pooled(a, b, vs, m) if pooled else rep.pair(a, b, vs[0], m)
                md[f"{a} - {b} [95% CI]"] = _ci(st)
                md[f"p ({b})"] = _fp(st.p)
                md[f"% vs {b}"] = "-" if not math.isfinite(st.change_pct) else f"{st.change_pct:+.1f}"
                data.update(_stat_fields(f"{a}_vs_{b}", st))
            table.add(md, data)
    return table


def variants_table(rep: Report) -> Table:
    import mixedautonomy_env as ma

    p = rep.plan
    table = Table("table01_07_variants", "Tables 1 and 7: the study's variants",
                  "Seen variants are trained on; unseen ones only evaluated (every checkpoint of the family).")
    for v in p.variants:
        cfg = ma.load_scenario(v)
        role = "seen" if v in p.seen else "unseen"
        trained = (f"{', '.join(p.algos)} x seeds {list(p.train_seeds)}, {p.frames[v]:,} frames" if role == "seen"
                   else "checkpoints of " + ", ".join(p.family_variants(p.families[v], "seen")))
        row = {"variant": v, "role": role, "family": cfg.family, "CAV slots": str(cfg.control.cav_slots),
               "horizon (env steps)": str(cfg.horizon), "step s": f"{cfg.step_length:g}",
               "trained / evaluated": trained,
               "evaluation seeds": f"{len(p.eval_seeds)} ({p.eval_seeds[0]}..{p.eval_seeds[-1]})"}
        table.add(row, {key.split(" (")[0].replace(" ", "_"): val for key, val in row.items()})
    return table


def preservation_table(rep: Report) -> Table:
    """Table 9: unseen over seen per family (x 100), averaged over families with both."""
    p = rep.plan
    table = Table("table09_preservation", "Table 9: preservation from seen to unseen variants",
                  "Per family: 100 x (mean over its unseen variants) / (mean over its seen variants), averaged over "
                  "families with both. Benefits are against none: crash reduction 100 x (none - system) / none, "
                  "throughput improvement 100 x (system - none) / none (eq. 13).")
    fams = [f for f in p.plan_families if p.family_variants(f, "seen") and p.family_variants(f, "unseen")]

    def ratio(fn: Callable[[Sequence[str]], float]) -> float:
        vals = []
        for f in fams:
            seen, unseen = fn(p.family_variants(f, "seen")), fn(p.family_variants(f, "unseen"))
            if math.isfinite(seen) and math.isfinite(unseen) and seen != 0:
                vals.append(100.0 * unseen / seen)
        return float(np.mean(vals)) if vals else math.nan

    def benefit(system: str, metric: str, sign: int) -> Callable[[Sequence[str]], float]:
        def fn(vs: Sequence[str]) -> float:
            s, n = rep.pooled_mean(system, vs, metric), rep.pooled_mean("none", vs, metric)
            return sign * _pct(s - n, n)
        return fn

    rows = [("average return (AR) preservation", lambda s: ratio(lambda vs: rep.pooled_mean(s, vs, "episode_return"))),
            ("average speed (AS) preservation", lambda s: ratio(lambda vs: rep.pooled_mean(s, vs, "mean_speed_kmh"))),
            ("crash reduction benefit preservation", lambda s: ratio(benefit(s, "crashes", -1))),
            ("throughput improvement preservation", lambda s: ratio(benefit(s, "outflow_vph", +1)))]
    for label, fn in rows:
        md, data = {"metric": label}, {"metric": label}
        for s in rep.systems:
            val = fn(s) if (s != "none" or "benefit" not in label and "improvement" not in label) else math.nan
            md[f"{s} (%)"] = _f(val)
            data[s] = val
        table.add(md, data)
    return table


def ttest_table(rep: Report) -> Table:
    """Table 11: paired t-tests pooled over the seen variants, both the paper's way (pairs = variant
    means) and per episode (pairs = variant x evaluation seed)."""
    p = rep.plan
    table = Table("table11_ttest", "Table 11: paired t-tests over the seen variants",
                  "'variants': pairs are the per-variant means (the paper's test, n = variants); 'episodes': pairs "
                  "are (variant, evaluation seed). Mean diff and SD of the differences.")
    metrics = ("crashes", "episode_return", "mean_speed_kmh", "outflow_vph", "inflow_vph", "ttr_s", "nsr")
    for a, b in rep.comparisons:
        for m in metrics:
            for unit in ("variants", "episodes"):
                if unit == "variants":
                    pairs = [(rep.mean(a, v, m)[0], rep.mean(b, v, m)[0]) for v in p.seen]
                    pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
                    x, y = np.array([q[0] for q in pairs]), np.array([q[1] for q in pairs])
                else:
                    xs, ys = zip(*[paired_arrays(rep.results.get((a, v)), rep.results.get((b, v)), m)
                                   for v in p.seen]) if p.seen else ((), ())
                    x, y = np.concatenate(xs) if xs else np.zeros(0), np.concatenate(ys) if ys else np.zeros(0)
                st = paired_stat(x, y)
                md = {"comparison": f"{a} vs {b}", "metric": LABELS.get(m, m), "pairs": f"{unit} ({st.n})",
                      "t": _f(st.t, 3), "p": _fp(st.p), "mean diff": _fd(st.diff), "SD diff": _f(st.sd, 3)}
                table.add(md, {"a": a, "b": b, "metric": m, "pairs": unit, "n": st.n, "t": st.t, "p": st.p,
                               "mean_diff": st.diff, "sd_diff": st.sd})
    return table


def equity_table(rep: Report) -> Table:
    """Figure 10 / eq. 15: flow equity (100 x inflow ratio) and speed variation per variant."""
    table = Table("table_fig10_equity_speed_cv", "Figure 10 and eq. 15: flow equity and speed variation",
                  "Flow equity (eq. 15) = 100 x inflow of the subject / inflow of the other system, with the 95% "
                  "interval of the paired inflow difference scaled the same way; speed CV = std / mean of speeds "
                  "over all vehicle-steps (lower is more uniform).")
    from agents.compare import compare

    for v in rep.plan.variants:
        md: dict[str, str] = {"variant": v}
        data: dict[str, Any] = {"variant": v}
        for s in rep.systems:
            md[f"speed CV {s}"] = _f(rep.mean(s, v, "speed_cv")[0], 3)
            data[f"speed_cv_{s}"] = rep.mean(s, v, "speed_cv")[0]
        for a, b in rep.comparisons:
            st = rep.pair(a, b, v, "inflow_vph")
            eq = 100.0 + st.change_pct if math.isfinite(st.change_pct) else math.nan
            recs_a, recs_b = _as_records(rep, a, v), _as_records(rep, b, v)
            if recs_a and recs_b:  # eq. 15 as agents.compare computes it (the same pairs)
                with warnings.catch_warnings():  # its t-test warns on (near-)identical inflows
                    warnings.simplefilter("ignore", RuntimeWarning)
                    eq = compare(recs_a, recs_b, ("inflow_vph",))["summary"]["flow_equity_pct"]
            lo = 100.0 + st.change_lo if math.isfinite(st.change_lo) else math.nan
            hi = 100.0 + st.change_hi if math.isfinite(st.change_hi) else math.nan
            md[f"flow equity {a}/{b} %"] = "-" if not math.isfinite(eq) else (
                f"{eq:.1f} [{lo:.1f}, {hi:.1f}]" if math.isfinite(lo) else f"{eq:.1f}")
            cv = rep.pair(a, b, v, "speed_cv")
            md[f"speed CV {a} - {b}"] = _ci(cv)
            md[f"p ({b})"] = _fp(cv.p)
            data.update({f"flow_equity_{a}_vs_{b}": eq, f"flow_equity_{a}_vs_{b}_lo": lo,
                         f"flow_equity_{a}_vs_{b}_hi": hi})
            data.update(_stat_fields(f"speed_cv_{a}_vs_{b}", cv))
        table.add(md, data)
    return table


def _as_records(rep: Report, system: str, variant: str) -> list[dict]:
    return [{"scenario": variant, "seed": s, **m} for s, m in rep.results.get((system, variant), {}).items()]


def recovered_table(rep: Report) -> Table:
    """Suite v5's score per variant: each system's recovered share of ``fault_delay_vh`` against no
    recovery (``leaderboard.stats.summarise``: IQM with a stratified-bootstrap 95% interval, P(> none),
    counted seeds; crashes beside it)."""
    from leaderboard.stats import summarise

    table = Table("recovered_share", "Recovered share of the faults' delay (suite v5)",
                  "Per seed 1 - fault_delay_vh(system) / fault_delay_vh(none) (vehicle-hours lost against the "
                  "fault-free twin); seeds where no recovery lost under 1% of the twin's vehicle-hours are left out. "
                  "IQM over the counted seeds with a stratified-bootstrap 95% interval; P(>none) paired per seed.")
    for variant in rep.plan.variants:
        none = {variant: rep.results.get(("none", variant), {})}
        for system in [s for s in rep.systems if s != "none"] if none[variant] else ():
            r = summarise({variant: rep.results.get((system, variant), {})}, none)
            lo, hi = r["ci"]
            table.add({"variant": variant, "system": system, "recovered IQM [95% CI]":
                       f"{_f(r['iqm'], 3)} [{_f(lo, 3)}, {_f(hi, 3)}]", "P(>none)": _f(r["p_vs_none"], 3),
                       "seeds": str(r["counted"]), "crashes - none": _fd(r["crash_diff"])},
                      {"variant": variant, "system": system, "iqm": r["iqm"], "lo": lo, "hi": hi,
                       "p_vs_none": r["p_vs_none"], "counted": r["counted"], "crash_diff": r["crash_diff"]})
    return table


def claims_table(rep: Report) -> Table:
    p = rep.plan
    table = Table("claims", "The paper's claims on our suite",
                  "Paper: TS2RLA vs its PPO baseline, change in percent (a range: the per-variant extremes). Ours: "
                  "change in percent of the reference's mean over the variants, with the 95% interval of the pooled "
                  "paired difference (pairs by evaluation seed). held = same direction and the interval excludes 0; "
                  "not held = the interval includes 0; contradicted = opposite direction and the interval excludes 0; "
                  "n/a = too few pairs. 'paper in CI': the paper's figure (or range) lies in (overlaps) our interval.")
    for c in CLAIMS:
        variants = p.seen if c.role == "seen" else p.unseen
        paper = ("lower" if c.sign < 0 else "higher") if c.paper is None else (
            f"{c.paper:+.2f}%" if isinstance(c.paper, float | int) else f"{c.paper[0]:+.2f}..{c.paper[1]:+.2f}%")
        scored = sum(1 for v in variants if rep.results.get(("ppo-attn", v)))  # fewer while a study runs
        md = {"claim": c.text + ("" if c.headline else " (also)"), "paper": f"{paper} ({c.source})",
              "variants": f"{len(variants)} {c.role}" if scored == len(variants)
              else f"{scored} of {len(variants)} {c.role} scored"}
        data: dict[str, Any] = {"key": c.key, "claim": c.text, "headline": c.headline, "source": c.source,
                                "metric": c.metric, "role": c.role, "variants": ";".join(variants),
                                "paper_sign": c.sign,
                                "paper_pct": c.paper if isinstance(c.paper, float | int) else "",
                                "paper_range": "" if not isinstance(c.paper, tuple) else f"{c.paper[0]};{c.paper[1]}"}
        for a, b in rep.comparisons:
            st = rep.pooled(a, b, variants, c.metric)
            mark = verdict(c.sign, st)
            md[f"ours: {a} vs {b} [95% CI]"] = _ci_pct(st)
            md[f"{b}: mark"] = mark + ("" if not math.isfinite(st.p) else f" (p {_fp(st.p)})")
            if (a, b) == ("ppo-attn", "ppo"):
                md["paper in CI"] = _paper_in_ci(c, st)
                data["paper_in_ci"] = md["paper in CI"]
            data.update(_stat_fields(f"{a}_vs_{b}", st))
            data.update({f"{a}_vs_{b}_change_lo": st.change_lo, f"{a}_vs_{b}_change_hi": st.change_hi,
                         f"{a}_vs_{b}_verdict": mark, f"mean_{a}": st.mean_a, f"mean_{b}": st.mean_b})
        if ("ppo-attn", "ppo") not in rep.comparisons:
            md["ours: ppo-attn vs ppo"] = "n/a (the plan lacks " + (
                "ppo)" if "ppo-attn" in p.algos else "ppo-attn)")
        md["note"] = c.note
        data["note"] = c.note
        table.add(md, data)
    return table


def _paper_in_ci(c: Claim, st: Stat) -> str:
    if c.paper is None or not (math.isfinite(st.change_lo) and math.isfinite(st.change_hi)):
        return "-"
    lo, hi = (c.paper, c.paper) if isinstance(c.paper, float | int) else c.paper
    return "yes" if lo <= st.change_hi and hi >= st.change_lo else "no"


def write_report(plan: Plan, out: Path) -> str:
    """Write OUT/tables/*, OUT/plots/* and OUT/claims.{md,csv}; return the claims table as Markdown."""
    rep = Report(plan, out)
    cmp_note = (f"Means over the evaluation seeds ({len(plan.eval_seeds)}); an algo's value on a seed is the mean "
                "over its checkpoints there. Differences are paired by evaluation seed, with 95% t-intervals and "
                "paired t-test p-values; % is the change against the other system's mean.")
    pooled_note = ("Pooled: each system's mean over the variants of its per-variant means; differences are the mean "
                   "over variants of the paired differences (95% interval from the per-variant paired variances, "
                   "Welch-Satterthwaite df).")
    tables = [
        variants_table(rep),
        comparison_table(rep, "table04_rq1_overall", "Table 4: RQ1, the seen variants pooled", plan.seen,
                         ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "ttr_s",
                          "inflow_vph", "outflow_vph"), pooled_note, pooled=True),
        comparison_table(rep, "table05_nsr", "Table 5: successful recoveries (NSR) per seen variant", plan.seen,
                         ("nsr", "unrecovered"), cmp_note),
        comparison_table(rep, "table06_rq1_seen", "Table 6: RQ1 per seen variant", plan.seen, SEEN_METRICS,
                         cmp_note + " TI (eq. 13) is the % change of the outflow."),
        comparison_table(rep, "table08_rq2_unseen", "Table 8: RQ2 per unseen variant", plan.unseen, UNSEEN_METRICS,
                         cmp_note),
        preservation_table(rep),
        comparison_table(rep, "table10_rq2_overall", "Table 10: RQ2, the unseen variants pooled", plan.unseen,
                         ("crashes", "mean_speed_kmh", "episode_return", "outflow_vph"), pooled_note, pooled=True),
        ttest_table(rep),
        comparison_table(rep, "table12_rq3_emissions", "Table 12: RQ3 emissions and fuel per variant", plan.variants,
                         ("co2_g_per_km", "fuel_ml_per_km"), cmp_note + " SUMO's HBEFA4 model, per vehicle-km."),
        equity_table(rep),
        recovered_table(rep),
    ]
    folder = out / "tables"
    for t in tables:
        t.write(folder)
    systems = ", ".join(rep.systems) or "none yet"
    index = [f"# Study tables: {plan.name}", "", f"Plan: `{_shown(plan.path)}`. Systems: {systems}.", ""]
    index += [t.markdown() for t in tables]
    atomic_write(folder / "all_tables.md", "\n".join(index))
    claims = claims_table(rep)
    claims.name = "claims"
    claims.write(out)
    write_plots(rep)
    return claims.markdown()
