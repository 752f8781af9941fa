"""The study's statistics: per-(system, variant) results read from the evaluation files, paired and
pooled differences with their 95% intervals and p-values (the paired t-test is
:func:`leaderboard.stats.paired_t`, the one implementation), and a claim's mark."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from agents.study.plan import Plan
from leaderboard.stats import paired_t


def load_results(plan: Plan, out: Path) -> dict[tuple[str, str], dict[int, dict[str, float]]]:
    """(system, variant) -> evaluation seed -> metric -> value, systems being the plan's algos (the mean
    over their checkpoints that apply to the variant) and references."""
    from agents.records import read_records

    def read(system: str, variant: str) -> list[dict]:  # X.jsonl, else the committed X.jsonl.gz
        return read_records(out / "eval" / variant / f"{system}.jsonl", missing_ok=True)

    results: dict[tuple[str, str], dict[int, dict[str, float]]] = {}
    for variant in plan.variants:
        fam = plan.families[variant]
        sources = (variant,) if variant in plan.seen else plan.family_variants(fam, "seen")
        for algo in plan.algos:
            per_ckpt = [read(f"{algo}__{src}__s{seed}", variant) for src in sources for seed in plan.train_seeds]
            merged = _mean_records([r for rs in per_ckpt for r in rs])
            if merged:
                results[(algo, variant)] = merged
        for ref in plan.references:
            if merged := _mean_records(read(ref, variant)):
                results[(ref, variant)] = merged
    return results


def _mean_records(records: Iterable[dict]) -> dict[int, dict[str, float]]:
    """seed -> metric -> mean over the records of that seed (None/NaN left out; NaN if none defined)."""
    from mixedautonomy_env.metrics import METRICS

    by_seed: dict[int, list[dict]] = {}
    for r in records:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    out = {}
    for seed, rows in sorted(by_seed.items()):
        out[seed] = {}
        for m in METRICS:
            vals = [float(r[m]) for r in rows if isinstance(r.get(m), int | float) and math.isfinite(r[m])]
            out[seed][m] = float(np.mean(vals)) if vals else math.nan
    return out


@dataclasses.dataclass
class Stat:
    """A paired comparison: means of A and B, their difference with its 95% interval and p-value."""

    n: int = 0
    mean_a: float = math.nan
    mean_b: float = math.nan
    diff: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    p: float = math.nan
    sd: float = math.nan
    t: float = math.nan

    @property
    def change_pct(self) -> float:
        return _pct(self.diff, self.mean_b)

    @property
    def change_lo(self) -> float:
        return _pct(self.lo, self.mean_b)

    @property
    def change_hi(self) -> float:
        return _pct(self.hi, self.mean_b)


def _pct(x: float, ref: float) -> float:
    return 100.0 * x / abs(ref) if math.isfinite(ref) and ref != 0 and math.isfinite(x) else math.nan


def paired_arrays(a: dict[int, dict[str, float]] | None, b: dict[int, dict[str, float]] | None,
                  metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Values of ``metric`` on the seeds both systems have, defined in both."""
    if not a or not b:
        return np.zeros(0), np.zeros(0)
    seeds = [s for s in a if s in b and math.isfinite(a[s][metric]) and math.isfinite(b[s][metric])]
    return np.array([a[s][metric] for s in seeds]), np.array([b[s][metric] for s in seeds])


def paired_stat(x: np.ndarray, y: np.ndarray) -> Stat:
    """Paired difference x - y: 95% t-interval and paired t-test (:func:`leaderboard.stats.paired_t`:
    p 1 where every difference is 0, 0 where every difference is the same non-zero value)."""
    n = len(x)
    if n == 0:
        return Stat()
    pt = paired_t(x, y)
    st = Stat(n=n, mean_a=float(x.mean()), mean_b=float(y.mean()), diff=pt.diff)
    if n >= 2:
        st.sd, st.lo, st.hi, st.p = pt.sd, pt.lo, pt.hi, pt.p
        st.t = pt.t if pt.sd > 0 else math.nan
    return st


def pooled_stat(strata: Sequence[tuple[np.ndarray, np.ndarray]]) -> Stat:
    """Mean over strata (variants) of the paired differences; SE from the per-stratum paired variances,
    Welch-Satterthwaite degrees of freedom; means are the means over strata of each system's means."""
    from scipy import stats

    strata = [(x, y) for x, y in strata if len(x)]
    if not strata:
        return Stat()
    if any(len(x) >= 2 for x, _ in strata):  # a stratum with one pair has no variance: left out
        strata = [(x, y) for x, y in strata if len(x) >= 2]
    k = len(strata)
    diffs = [float((x - y).mean()) for x, y in strata]
    st = Stat(n=sum(len(x) for x, _ in strata), mean_a=float(np.mean([x.mean() for x, _ in strata])),
              mean_b=float(np.mean([y.mean() for _, y in strata])), diff=float(np.mean(diffs)))
    if any(len(x) < 2 for x, _ in strata):
        return st
    var = [float((x - y).var(ddof=1)) / len(x) for x, y in strata]
    total = sum(var)
    if total > 0:
        se = math.sqrt(total) / k
        df = total ** 2 / sum(v ** 2 / (len(x) - 1) for v, (x, _) in zip(var, strata))
        half = float(stats.t.ppf(0.975, df) * se)
        st.t = st.diff / se
        st.p = float(2 * stats.t.sf(abs(st.t), df))
        st.sd = math.sqrt(total * k)  # not used in the tables: per-variant SDs differ
    else:
        half, st.p = 0.0, 1.0 if st.diff == 0 else 0.0
    st.lo, st.hi = st.diff - half, st.diff + half
    return st


def verdict(sign: int, st: Stat) -> str:
    """held / not held / contradicted (or n/a) of an effect claimed with ``sign`` (+1 up, -1 down)."""
    if st.n == 0 or not (math.isfinite(st.lo) and math.isfinite(st.hi)):
        return "n/a"
    if st.lo > 0 or st.hi < 0:
        return "held" if (st.diff > 0) == (sign > 0) else "contradicted"
    return "not held"
