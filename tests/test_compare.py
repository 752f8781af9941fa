"""Comparisons between two systems from per-episode records."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from agents.compare import compare, format_table, load_records, main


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
