"""Scores and statistics: the composite, normalisation against frozen references, IQM, stratified
bootstrap confidence intervals and probability of improvement (in numpy, after rliable).

Composite per episode (higher is better), from the env's metrics::

    composite = mean_speed_kmh - 5 * crashes - 0.05 * ttr_s + 10 * recovery_rate

with ``ttr_s`` the mean time to recovery (0 when no window closed) and ``recovery_rate`` =
nsr / (nsr + unrecovered) (1 when no fault window opened). Normalised per scenario against the
references' mean composites on the same seeds: ``(composite - none) / |expert - none|``, so the
no-recovery reference scores 0 on average and the expert reference +1 (or -1 on a scenario where it
does worse than no recovery: higher is always better) - a fixed scale that retraining the learned
references does not move; where the two references lie within one point of each other the
denominator is one point.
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


def normalise(scores: dict[str, np.ndarray], low: dict[str, float], high: dict[str, float]) -> dict[str, np.ndarray]:
    """Per scenario: (score - low) / |high - low|, the denominator at least one point; higher stays
    better, so where ``high`` is below ``low`` the high reference scores -1."""
    out = {}
    for sid, values in scores.items():
        span = max(abs(high[sid] - low[sid]), 1.0)
        out[sid] = (np.asarray(values, float) - low[sid]) / span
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


def probability_of_improvement(x: dict[str, np.ndarray], y: dict[str, np.ndarray]) -> float:
    """P(X > Y): per scenario the share of (x, y) pairs with x > y (ties count half), averaged."""
    probs = []
    for sid in x:
        if sid in y and len(x[sid]) and len(y[sid]):
            a, b = np.asarray(x[sid], float)[:, None], np.asarray(y[sid], float)[None, :]
            probs.append(float(((a > b) + 0.5 * (a == b)).mean()))
    return float(np.mean(probs)) if probs else math.nan
