"""Comparisons between two systems from per-episode records."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from agents.compare import compare, format_table, load_records, main, recovered


def records(values: dict[str, list[float]], scenario: str = "merge_0") -> list[dict]:
    n = len(next(iter(values.values())))
    return [{"scenario": scenario, "seed": i, **{k: v[i] for k, v in values.items()}} for i in range(n)]


def test_percentages_and_paired_t_test_by_hand():
    new = records({"outflow_vph": [1100.0, 1210.0, 990.0], "inflow_vph": [1500.0, 1500.0, 1600.0],
                   "crashes": [1, 0, 1]})
    ref = records({"outflow_vph": [1000.0, 1100.0, 900.0], "inflow_vph": [1500.0, 1400.0, 1600.0],
                   "crashes": [2, 2, 1]})
    out = compare(new, ref, metrics=("outflow_vph", "inflow_vph", "crashes"))
    assert out["outflow_vph"]["new"] == pytest.approx(1100.0) and out["outflow_vph"]["ref"] == pytest.approx(1000.0)
    assert out["summary"]["throughput_improvement_pct"] == pytest.approx(10.0)  # eq. 13
    assert out["summary"]["flow_equity_pct"] == pytest.approx(100 * 4600 / 4500)  # eq. 15
    t = stats.ttest_rel([1, 0, 1], [2, 2, 1])
    assert out["crashes"]["t"] == pytest.approx(t.statistic) and out["crashes"]["p"] == pytest.approx(t.pvalue)
    assert out["crashes"]["change_pct"] == pytest.approx(100 * (2 / 3 - 5 / 3) / (5 / 3))
    assert "throughput improvement" in format_table(out)


def test_pairs_by_scenario_and_seed_and_skips_nan():
    new = records({"ttr_s": [10.0, math.nan, 30.0]})[::-1]  # order does not matter
    ref = records({"ttr_s": [20.0, 40.0, math.nan]})
    out = compare(new, ref, metrics=("ttr_s",))
    assert out["ttr_s"]["n"] == 1 and out["ttr_s"]["new"] == 10.0 and out["ttr_s"]["ref"] == 20.0
    with pytest.raises(ValueError, match="share no"):
        compare(records({"ttr_s": [1.0]}, "grid_0"), ref, metrics=("ttr_s",))


def test_cli_reads_json_lines(tmp_path, capsys):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    rng = np.random.default_rng(0)
    for path, shift in ((a, 5.0), (b, 0.0)):
        rows = records({"mean_speed_kmh": list(20 + shift + rng.normal(size=8))})
        path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    main([str(a), str(b)])
    assert "mean_speed_kmh" in capsys.readouterr().out
    assert len(load_records(a)) == 8
    (tmp_path / "bad.jsonl").write_text("{not json}\n")
    with pytest.raises(ValueError, match="bad.jsonl:1"):
        load_records(tmp_path / "bad.jsonl")


def _v5(scenario: str, seed: int, delay: float | None, gain: float = 0.0, twin: float = 50.0, crashes: int = 0) -> dict:
    return {"scenario": scenario, "seed": seed, "fault_delay_vh": delay, "nominal_gain_vh": gain,
            "twin_vehicle_hours": twin, "crashes": crashes, "mean_speed_kmh": 30.0}


def test_recovered_share_of_new_against_ref_from_json_lines(tmp_path, capsys):
    """Hand-made files: twin 50 veh-h, so a seed counts where ref lost at least 0.5 veh-h."""
    ref = [_v5("merge_0", 1, 2.0), _v5("merge_0", 2, 1.0, crashes=1), _v5("merge_0", 3, 0.4),
           _v5("grid_0", 1, 4.0), _v5("grid_0", 2, None), _v5("grid_0", 3, 5.0)]
    new = [_v5("merge_0", 1, 0.5, gain=0.2), _v5("merge_0", 2, 1.5, crashes=2), _v5("merge_0", 3, 0.0),
           _v5("grid_0", 1, 1.0, gain=0.6), _v5("grid_0", 2, 1.0), _v5("grid_0", 5, 1.0),
           _v5("grid_0", 3, 5.0)]
    a, b = tmp_path / "new.jsonl", tmp_path / "none.jsonl"
    a.write_text("\n".join(json.dumps(r) for r in new) + "\n")
    b.write_text("\n".join(json.dumps(r) for r in ref) + "\n")
    out = recovered(load_records(a), load_records(b), reps=500)
    # merge_0: 1 - 0.5/2 = 0.75, 1 - 1.5/1 = -0.5 (seed 3: 0.4 < 0.5 left out); grid_0: 1 - 1/4 = 0.75,
    # 1 - 5/5 = 0 (seed 2: no twin in ref, seed 5: not in ref). Pooled -0.5, 0, 0.75, 0.75: the IQM keeps 0, 0.75
    assert out["iqm"] == pytest.approx(0.375) and out["counted"] == 4
    assert out["left_out"] == {"small": 1, "no-twin": 1, "no-reference": 1}
    assert out["p_vs_ref"] == pytest.approx((1 / 2 + (1 + 0.5) / 2) / 2)  # a tie counts half
    assert out["ci"][0] <= out["iqm"] <= out["ci"][1]
    assert out["crash_diff"] == pytest.approx(1 / 4)
    assert out["new"]["fault_delay_vh"] == pytest.approx(10.0 / 7)
    assert out["ref"]["fault_delay_vh"] == pytest.approx(12.4 / 5)
    assert out["new"]["nominal_gain_vh"] == pytest.approx(0.8 / 7) and out["ref"]["nominal_gain_vh"] == 0.0
    main([str(a), str(b)])
    text = capsys.readouterr().out
    assert "recovered share of new against ref" in text and "IQM 0.375" in text
    assert "P(new > ref) 0.625" in text and "seeds counted 4, left out 3 (1 small, 1 no-twin, 1 no-reference)" in text
    assert "fault_delay_vh new 1.429 ref 2.48" in text


def test_no_recovered_share_without_fault_delay(capsys, tmp_path):
    old = records({"mean_speed_kmh": [20.0, 21.0]})
    assert recovered(old, old) is None
    assert recovered([_v5("merge_0", 0, 1.0)], old) is None, "both files must carry fault_delay_vh"
    a = tmp_path / "a.jsonl"
    a.write_text("\n".join(json.dumps(r) for r in old))
    main([str(a), str(a)])
    assert "recovered share" not in capsys.readouterr().out
