"""Suite v5's statistic, the recovered share of fault_delay_vh against the no-recovery reference,
pinned against answers computed by hand (leaderboard.stats)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from leaderboard.stats import (
    MIN_COST,
    crash_difference,
    iqm,
    left_out,
    recovered_by_seed,
    recovered_share,
    seed_status,
    summarise,
)


def ep(delay: float | None, twin: float | None = 100.0, crashes: int = 0, gain: float | None = 0.0) -> dict:
    """One episode's metrics with the v5 keys (vehicle-hours)."""
    return {"fault_delay_vh": delay, "twin_vehicle_hours": twin, "nominal_gain_vh": gain, "crashes": crashes}


# scenario a: twin 100 veh-h, so MIN_COST asks none for >= 1 veh-h of delay; seed 3 sits on the bound
NONE = {"a": {1: ep(2.0), 2: ep(4.0), 3: ep(1.0, crashes=1), 4: ep(0.05)},
        "b": {1: ep(10.0, 200.0), 2: ep(5.0, 200.0, crashes=1), 3: ep(None, None)}}
SYSTEM = {"a": {1: ep(1.0, crashes=1, gain=0.5), 2: ep(1.0), 3: ep(1.5, crashes=2, gain=None), 4: ep(0.0)},
          "b": {1: ep(2.0, 200.0, gain=1.5), 2: ep(5.0, 200.0, crashes=3), 3: ep(1.0, 200.0),
                9: ep(3.0, 200.0, crashes=1)}}


def test_min_cost_is_one_percent_and_the_bound_counts():
    assert MIN_COST == 0.01
    assert seed_status(ep(0.0), ep(1.0)) == "counted"  # 1.0 >= 0.01 x 100
    assert seed_status(ep(0.0), ep(0.99)) == "small"
    assert seed_status(ep(0.0), None) == "no-reference"
    assert seed_status(ep(None), ep(5.0)) == "no-twin"
    assert seed_status(ep(1.0), ep(5.0, twin=None)) == "no-twin"
    assert seed_status(ep(1.0), ep(5.0, twin=0.0)) == "no-twin", "a twin without traffic cannot scale the bound"
    assert seed_status({}, ep(5.0)) == "no-twin", "an older record without the key reads as None"


def test_recovered_share_by_hand():
    by_seed = recovered_by_seed(SYSTEM, NONE)
    # a: 1 - 1/2, 1 - 1/4, 1 - 1.5/1; seed 4 left out (none's 0.05 < 1% of 100). b: 1 - 2/10, 1 - 5/5;
    # seed 3 has no twin in none, seed 9 no none episode
    assert by_seed == {"a": {1: 0.5, 2: 0.75, 3: -0.5}, "b": {1: pytest.approx(0.8), 2: 0.0}}
    arrays = recovered_share(SYSTEM, NONE)
    np.testing.assert_allclose(arrays["a"], [0.5, 0.75, -0.5])
    np.testing.assert_allclose(arrays["b"], [0.8, 0.0])
    assert left_out(SYSTEM, NONE) == {"small": 1, "no-twin": 1, "no-reference": 1}
    s = summarise(SYSTEM, NONE, reps=500)
    # pooled, sorted: -0.5, 0, 0.5, 0.75, 0.8; the IQM keeps the middle three
    assert s["iqm"] == pytest.approx((0.0 + 0.5 + 0.75) / 3)
    # a: 2 of 3 seeds above none's 0; b: one above, one tie (half) -> 0.75; averaged over scenarios
    assert s["p_vs_none"] == pytest.approx((2 / 3 + 0.75) / 2)
    assert s["counted"] == 5 and s["left_out"] == {"small": 1, "no-twin": 1, "no-reference": 1}
    assert s["per_scenario"] == {"a": pytest.approx(0.25), "b": pytest.approx(0.4)}


def test_crashes_beside_the_share_by_hand():
    # counted seeds: a1 1-0, a2 0-0, a3 2-1, b1 0-0, b2 3-1
    assert crash_difference(SYSTEM, NONE) == pytest.approx((1 + 0 + 1 + 0 + 2) / 5)
    s = summarise(SYSTEM, NONE, reps=10)
    assert s["crashes"] == pytest.approx(7 / 8), "mean over all of the entry's 8 episodes"
    assert s["crash_diff"] == pytest.approx(0.8)
    assert s["fault_delay_vh"] == pytest.approx((1 + 1 + 1.5 + 0 + 2 + 5 + 1 + 3) / 8)
    assert s["nominal_gain_vh"] == pytest.approx((0.5 + 0 + 0 + 1.5 + 0 + 0 + 0) / 7), "None skipped"


def test_nominal_gain_never_counts_as_recovery():
    gainer = {"a": {s: {**e, "nominal_gain_vh": 50.0} for s, e in NONE["a"].items()}}
    assert all(v == 0.0 for v in recovered_by_seed(gainer, NONE)["a"].values())


def test_none_against_itself_is_exactly_zero():
    by_seed = recovered_by_seed(NONE, NONE)
    assert [v for s in by_seed.values() for v in s.values()] == [0.0] * 5
    assert all(v == 0.0 for s in by_seed.values() for v in s.values())
    s = summarise(NONE, NONE, reps=200)
    assert s["iqm"] == 0.0 and s["ci"] == (0.0, 0.0) and s["p_vs_none"] == 0.5 and s["crash_diff"] == 0.0
    assert s["left_out"] == {"small": 1, "no-twin": 1, "no-reference": 0}


def test_without_a_counted_seed_there_is_no_share():
    s = summarise(SYSTEM, {}, reps=10)
    assert np.isnan(s["iqm"]) and np.isnan(s["p_vs_none"]) and s["counted"] == 0
    assert s["left_out"]["no-reference"] == 8 and s["per_scenario"] == {}


def test_pairing_cancels_the_seeds_own_difficulty():
    """Seeds whose fault costs differ tenfold, an entry that wins back half of each: 0.5 on every seed."""
    none = {"a": {1: ep(1.0), 2: ep(10.0), 3: ep(40.0)}}
    half = {"a": {1: ep(0.5), 2: ep(5.0), 3: ep(20.0)}}
    np.testing.assert_allclose(recovered_share(half, none)["a"], [0.5, 0.5, 0.5])


def test_bootstrap_interval_contains_the_point_and_is_deterministic():
    rng = np.random.default_rng(7)
    none = {sid: {s: ep(float(rng.uniform(2, 20))) for s in range(20)} for sid in ("a", "b")}
    entry = {sid: {s: ep(float(e["fault_delay_vh"] * rng.uniform(0.2, 1.3))) for s, e in by.items()}
             for sid, by in none.items()}
    first = summarise(entry, none, reps=1000, seed=3)
    lo, hi = first["ci"]
    assert lo < first["iqm"] < hi
    assert first["iqm"] == pytest.approx(iqm(np.concatenate(list(recovered_share(entry, none).values()))))
    assert summarise(entry, none, reps=1000, seed=3) == first, "same rng seed, same interval"
    assert summarise(entry, none, reps=1000, seed=4)["ci"] != first["ci"], "the interval comes from the resamples"


def test_paired_t_matches_scipy_and_states_its_zero_variance_rule():
    from scipy import stats as sp

    from leaderboard.stats import paired_t

    a, b = np.array([3.0, 5.0, 4.0, 8.0, np.nan]), np.array([1.0, 4.0, 4.5, 5.0, 2.0])
    got, ref = paired_t(a, b), sp.ttest_rel(a[:4], b[:4])  # the NaN pair is left out
    half = sp.t.ppf(0.975, 3) * np.std(a[:4] - b[:4], ddof=1) / 2
    assert got.n == 4 and got.diff == pytest.approx(1.375)
    assert got.t == pytest.approx(ref.statistic) and got.p == pytest.approx(ref.pvalue)
    assert (got.lo, got.hi) == pytest.approx((1.375 - half, 1.375 + half))
    same, shifted = paired_t(a[:4], a[:4]), paired_t(a[:4] + 1, a[:4])
    assert (same.p, same.t, same.lo, same.hi) == (1.0, 0.0, 0.0, 0.0)
    assert (shifted.p, shifted.t, shifted.lo) == (0.0, math.inf, 1.0)
    one = paired_t(a[:1], b[:1])
    assert one.n == 1 and one.diff == 2.0 and math.isnan(one.p) and math.isnan(one.lo)
