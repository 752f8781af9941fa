"""Scores and statistics of suite v5: the recovered share, its IQM with stratified-bootstrap
confidence intervals and the probability of improvement (in numpy, after rliable).

**The recovered share.** Every episode has a fault-free twin (same seed and demand); the env's
``fault_delay_vh`` is the vehicle-hours its traffic lost against that twin (only the shortfall below
the twin counts, >= 0). Per (scenario, seed)::

    recovered = 1 - fault_delay_vh(system) / fault_delay_vh(none)

with ``none`` the no-recovery reference's episode on the same scenario and seed: 1 = the fault cost
nothing, 0 = no recovery, < 0 = worse than no recovery. The no-recovery reference scores exactly 0
on every counted seed. Vehicle-hours gained over the twin (``nominal_gain_vh``) never count.

**Counted seeds.** A seed counts only where none's ``fault_delay_vh`` is at least ``MIN_COST`` =
0.01 x none's ``twin_vehicle_hours``: where the faults cost under 1% of the twin's vehicle-hours
there is nothing to recover, and the tiny denominator would blow the ratio up. Seeds where either
episode's ``fault_delay_vh`` (or none's ``twin_vehicle_hours``) is None - no twin - and seeds none
lacks are left out; :func:`left_out` counts them by reason.

**Aggregates** (:func:`summarise`): the IQM over all counted (scenario, seed) values with a
stratified-bootstrap 95% interval (seeds resampled within each scenario), and P(> none), the
probability of improvement paired per seed (share > 0; ties, share = 0, count half) averaged over
scenarios. No expert normalisation, no floor. **Crashes** are reported beside the share, never
folded in: the entry's mean crashes per episode (all its episodes) and its paired difference from
none (entry - none, mean over the counted seeds), so a controller that wins delay back by crashing
shows.

:func:`composite` is the suite-v4 per-episode composite (mean speed, crashes, TTR, recovery rate),
still stored in the episode table as a raw column; it ranks nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

CRASH_WEIGHT, TTR_WEIGHT, RECOVERY_WEIGHT = 5.0, 0.05, 10.0
MIN_COST = 0.01  # none's fault_delay_vh must be at least this share of its twin_vehicle_hours

Seeded = dict[str, dict[int, float]]  # scenario -> seed -> value
Episodes = dict[str, dict[int, dict]]  # scenario -> seed -> the episode's metrics dict


def composite(metrics: dict) -> float:
    """The suite-v4 composite of one episode's metrics (a raw column; ranks nothing since v5)::

        composite = mean_speed_kmh - 5 * crashes - 0.05 * ttr_s + 10 * recovery_rate

    with ``ttr_s`` the mean time to recovery (0 when no window closed) and ``recovery_rate`` =
    nsr / (nsr + unrecovered) (1 when no fault window opened)."""
    ttr = metrics.get("ttr_s")
    ttr = 0.0 if ttr is None or (isinstance(ttr, float) and math.isnan(ttr)) else float(ttr)
    windows = metrics["nsr"] + metrics["unrecovered"]
    rate = metrics["nsr"] / windows if windows else 1.0
    return float(metrics["mean_speed_kmh"] - CRASH_WEIGHT * metrics["crashes"] - TTR_WEIGHT * ttr
                 + RECOVERY_WEIGHT * rate)


def _number(value: object) -> float | None:
    """``value`` as a finite float; None for None, NaN, infinities and non-numbers."""
    if value is None or isinstance(value, bool):
        return None
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def seed_status(episode: dict, reference: dict | None) -> str:
    """Whether one (scenario, seed) counts towards the recovered share, given the system's and
    none's episode metrics there: ``"counted"``, ``"no-reference"`` (none has no episode there),
    ``"no-twin"`` (either ``fault_delay_vh``, or none's ``twin_vehicle_hours``, is None or the
    twin's is not positive) or ``"small"`` (none's ``fault_delay_vh`` < MIN_COST x its
    ``twin_vehicle_hours``: the faults cost under 1% there)."""
    if reference is None:
        return "no-reference"
    delay, ref_delay = _number(episode.get("fault_delay_vh")), _number(reference.get("fault_delay_vh"))
    twin = _number(reference.get("twin_vehicle_hours"))
    if delay is None or ref_delay is None or twin is None or twin <= 0:
        return "no-twin"
    return "counted" if ref_delay >= MIN_COST * twin else "small"


def recovered_by_seed(system: Episodes, none: Episodes) -> Seeded:
    """scenario -> counted seed -> recovered share ``1 - fault_delay_vh(system) / fault_delay_vh(none)``
    (dimensionless; 1 = the fault cost nothing, 0 = no recovery). Seeds that do not count (see
    :func:`seed_status`) and scenarios without a counted seed are left out."""
    out: Seeded = {}
    for sid, by_seed in system.items():
        ref = none.get(sid, {})
        shares = {seed: 1.0 - float(ep["fault_delay_vh"]) / float(ref[seed]["fault_delay_vh"])
                  for seed, ep in sorted(by_seed.items()) if seed_status(ep, ref.get(seed)) == "counted"}
        if shares:
            out[sid] = shares
    return out


def recovered_share(system: Episodes, none: Episodes) -> dict[str, np.ndarray]:
    """Per scenario, the recovered shares of its counted seeds in seed order (the bootstrap's tasks)."""
    return {sid: np.array(list(v.values()), float) for sid, v in recovered_by_seed(system, none).items()}


def left_out(system: Episodes, none: Episodes) -> dict[str, int]:
    """How many of ``system``'s episodes do not count, by reason: ``{"small": n, "no-twin": n,
    "no-reference": n}`` (see :func:`seed_status`; zeros included)."""
    counts = {"small": 0, "no-twin": 0, "no-reference": 0}
    for sid, by_seed in system.items():
        for seed, ep in by_seed.items():
            status = seed_status(ep, none.get(sid, {}).get(seed))
            if status != "counted":
                counts[status] += 1
    return counts


def crash_difference(system: Episodes, none: Episodes) -> float:
    """Mean over the counted seeds of crashes(system) - crashes(none), in crashes per episode
    (pairs where either count is missing are skipped); NaN without such a pair."""
    diffs = []
    for sid, shares in recovered_by_seed(system, none).items():
        for seed in shares:
            a, b = _number(system[sid][seed].get("crashes")), _number(none[sid][seed].get("crashes"))
            if a is not None and b is not None:
                diffs.append(a - b)
    return float(np.mean(diffs)) if diffs else math.nan


def mean_metric(episodes: Episodes, key: str) -> float:
    """The mean of ``key`` over the episodes that give it (None and NaN skipped); NaN if none do."""
    values = [x for by_seed in episodes.values() for ep in by_seed.values() if (x := _number(ep.get(key))) is not None]
    return float(np.mean(values)) if values else math.nan


def summarise(system: Episodes, none: Episodes, reps: int = 2000, seed: int = 0) -> dict:
    """An entry's v5 figures against the no-recovery reference ``none``: ``iqm`` and ``ci`` (low,
    high: stratified bootstrap, 95%, ``reps`` resamples, rng ``seed``) of the recovered share;
    ``p_vs_none`` (paired per seed, ties half, averaged over scenarios); ``counted`` seeds and
    ``left_out`` (by reason); ``per_scenario`` mean share; ``crashes`` (mean per episode, all the
    entry's episodes) and ``crash_diff`` (entry - none over the counted seeds); the means of
    ``fault_delay_vh`` and ``nominal_gain_vh`` (vehicle-hours, episodes that give them)."""
    by_seed = recovered_by_seed(system, none)
    tasks = {sid: np.array(list(v.values()), float) for sid, v in by_seed.items()}
    point, lo, hi = stratified_bootstrap(tasks, iqm, reps=reps, seed=seed)
    zeros = {sid: dict.fromkeys(v, 0.0) for sid, v in by_seed.items()}  # none's own share on those seeds
    return {"iqm": point, "ci": (lo, hi), "p_vs_none": probability_of_improvement(by_seed, zeros),
            "counted": sum(len(v) for v in by_seed.values()), "left_out": left_out(system, none),
            "per_scenario": {sid: float(v.mean()) for sid, v in tasks.items()},
            "crashes": mean_metric(system, "crashes"), "crash_diff": crash_difference(system, none),
            "fault_delay_vh": mean_metric(system, "fault_delay_vh"),
            "nominal_gain_vh": mean_metric(system, "nominal_gain_vh")}


@dataclass(frozen=True)
class PairedT:
    """A paired comparison a - b: ``n`` pairs, the mean difference ``diff`` with its 95% t-interval
    [``lo``, ``hi``], the SD of the differences ``sd``, and the two-sided paired t-test's ``t``, ``p``."""

    n: int = 0
    diff: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    sd: float = math.nan
    t: float = math.nan
    p: float = math.nan


def paired_t(a: np.ndarray, b: np.ndarray) -> PairedT:
    """The paired t-test and 95% t-interval of ``a - b`` (the one used by ``agents.compare``, pz-study
    and ``benchmarks/headroom.py``). Pairs where either value is NaN are left out.

    With fewer than 2 pairs only ``n`` and ``diff`` are set. When every difference is the same (SD 0)
    the interval is that value and ``p`` is 1 if it is 0 (identical systems) and 0 otherwise (a
    shift on every pair), with ``t`` 0 or +-inf. Needs scipy (the ``agents`` extra)."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = len(d)
    if n < 2:
        return PairedT(n=n, diff=float(d.mean()) if n else math.nan)
    diff, sd = float(d.mean()), float(d.std(ddof=1))
    if sd == 0:
        return PairedT(n, diff, diff, diff, 0.0, 0.0 if diff == 0 else math.copysign(math.inf, diff),
                       1.0 if diff == 0 else 0.0)
    se = sd / math.sqrt(n)
    half, t = float(stats.t.ppf(0.975, n - 1) * se), diff / se
    return PairedT(n, diff, diff - half, diff + half, sd, t, float(2 * stats.t.sf(abs(t), n - 1)))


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
