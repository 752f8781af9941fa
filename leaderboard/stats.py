"""Scores and statistics: the composite, normalisation against frozen references, IQM, stratified
bootstrap confidence intervals and probability of improvement (in numpy, after rliable).

Composite per episode (higher is better), from the env's metrics::

    composite = mean_speed_kmh - 5 * crashes - 0.05 * ttr_s + 10 * recovery_rate

with ``ttr_s`` the mean time to recovery (0 when no window closed) and ``recovery_rate`` =
nsr / (nsr + unrecovered) (1 when no fault window opened). Normalised per episode against the
no-recovery reference's episode on the same (scenario, seed), on a per-scenario scale set by the
expert reference: ``(composite - none[seed]) / |mean(expert) - mean(none)|``. Every entry runs the
same (scenario, seed) list, so the seed's own difficulty cancels: the no-recovery reference scores
exactly 0 on every episode and the expert +1 on average (or -1 on a scenario where it does worse
than no recovery: higher is always better) - a fixed scale that retraining the learned references
does not move; where the two references lie within one point of each other the denominator is one
point. Probability of improvement pairs episodes the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

CRASH_WEIGHT, TTR_WEIGHT, RECOVERY_WEIGHT = 5.0, 0.05, 10.0


def composite(metrics: dict) -> float:
    """The documented composite of one episode's metrics (see the module docstring)."""
    ttr = metrics.get("ttr_s")
    ttr = 0.0 if ttr is None or (isinstance(ttr, float) and math.isnan(ttr)) else float(ttr)
    windows = metrics["nsr"] + metrics["unrecovered"]
    rate = metrics["nsr"] / windows if windows else 1.0
    return float(metrics["mean_speed_kmh"] - CRASH_WEIGHT * metrics["crashes"] - TTR_WEIGHT * ttr
                 + RECOVERY_WEIGHT * rate)


Seeded = dict[str, dict[int, float]]  # scenario -> seed -> composite


def normalise(scores: Seeded, none: Seeded, expert: Seeded) -> dict[str, np.ndarray]:
    """Per scenario, one value per seed that ``none`` also has: (score - none[seed]) / span, with
    span = |mean(expert) - mean(none)| and at least one point. Scenarios that either reference lacks
    are left out; so are seeds without a no-recovery episode."""
    out = {}
    for sid, by_seed in scores.items():
        if sid not in none or sid not in expert:
            continue
        span = max(abs(np.mean(list(expert[sid].values())) - np.mean(list(none[sid].values()))), 1.0)
        seeds = sorted(set(by_seed) & set(none[sid]))
        out[sid] = np.array([(by_seed[s] - none[sid][s]) / span for s in seeds], float)
    return out


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end)."""
    x = np.sort(np.asarray(values, float).ravel())
    n = len(x)
    if n == 0:
        return math.nan
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(x[lo:hi].mean()) if hi > lo else float(x.mean())


def stratified_bootstrap(tasks: dict[str, np.ndarray], statistic: Callable[[np.ndarray], float] = iqm,
                         reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(point estimate, low, high): resample runs with replacement within each task (scenario), pool,
    apply ``statistic``; percentile interval over ``reps`` resamples."""
    rng = np.random.default_rng(seed)
    arrays = [np.asarray(v, float) for v in tasks.values() if len(v)]
    point = statistic(np.concatenate(arrays)) if arrays else math.nan
    if not arrays:
        return point, math.nan, math.nan
    stats = np.empty(reps)
    for r in range(reps):
        stats[r] = statistic(np.concatenate([a[rng.integers(0, len(a), len(a))] for a in arrays]))
    alpha = (1 - confidence) / 2
    return point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


def probability_of_improvement(x: Seeded, y: Seeded) -> float:
    """P(X > Y), paired: per scenario the share of seeds both have where x is higher (ties count
    half), averaged over scenarios."""
    probs = []
    for sid in x:
        seeds = sorted(set(x[sid]) & set(y.get(sid, {})))
        if seeds:
            a, b = np.array([x[sid][s] for s in seeds]), np.array([y[sid][s] for s in seeds])
            probs.append(float(((a > b) + 0.5 * (a == b)).mean()))
    return float(np.mean(probs)) if probs else math.nan
