"""Per-episode records read the same plain or gzipped (``agents.records``): the study's loader and its
"already evaluated" check, the clean-up of a retrained run, ``agents.compare`` and the benchmarks that
append. No SUMO: synthetic records, and the committed headroom records for its table."""

from __future__ import annotations

import gzip
import json
import math
import sys
from pathlib import Path

import pytest

from agents import study
from agents.compare import main as compare_main
from agents.records import gzip_bytes, gzip_records, open_append, read_records, read_text, records_path, remove_records

ROOT = Path(__file__).resolve().parents[1]

TINY = """
seen = ["figure_eight_1"]
unseen = ["figure_eight_unseen"]
algos = ["ppo-attn", "ppo"]
train_seeds = [0]
frames = 200
eval_seeds = "10000-10002"
references = ["none", "expert"]
output = "unused"
"""


def _rows(scenario: str, shift: float, seeds=range(10000, 10003)) -> list[dict]:
    return [{"scenario": scenario, "seed": s, "mean_speed_kmh": 20.0 + shift + 0.37 * (s % 7), "crashes": s % 2,
             "outflow_vph": None, "ttr_s": math.nan if s % 3 else 12.5} for s in seeds]


def _write(path: Path, rows: list[dict]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + "\n")  # a trailing blank line is skipped
    return path


def test_plain_and_gzipped_give_the_same_records_and_bytes_are_deterministic(tmp_path):
    plain = _write(tmp_path / "a.jsonl", _rows("merge_1", 0.0))
    want, text = read_records(plain), plain.read_text()
    gz = gzip_records(plain)
    assert gz == tmp_path / "a.jsonl.gz" and not plain.exists() and gzip.decompress(gz.read_bytes()).decode() == text
    assert gz.read_bytes()[4:8] == b"\0\0\0\0" and gz.read_bytes() == gzip_bytes(text.encode())  # mtime 0
    for given in (plain, gz, str(plain)):  # X.jsonl falls back to X.jsonl.gz; X.jsonl.gz is read as given
        assert records_path(given) == gz and json.dumps(read_records(given)) == json.dumps(want)
    assert read_text(plain) == text
    # both forms: the plain one for X.jsonl (a run appends to it), the gzipped one where it is named
    _write(plain, want[:1])
    assert records_path(plain) == plain and len(read_records(plain)) == 1 and len(read_records(gz)) == 3
    remove_records(gz)
    assert not plain.exists() and not gz.exists() and records_path(plain) is None
    assert read_records(plain, missing_ok=True) == []
    with pytest.raises(FileNotFoundError, match=r"a\.jsonl\.gz"):
        read_records(plain)
    (tmp_path / "bad.jsonl.gz").write_bytes(gzip_bytes(b'{"seed": 1}\n{not json}\n'))
    with pytest.raises(ValueError, match=r"bad\.jsonl\.gz:2"):
        read_records(tmp_path / "bad.jsonl")


def test_appending_to_gzipped_records_starts_a_plain_file_holding_them(tmp_path):
    gz = gzip_records(_write(tmp_path / "r.jsonl", _rows("grid_0", 0.0)))
    packed = gz.read_bytes()
    with open_append(tmp_path / "r.jsonl") as f:
        f.write(json.dumps({"scenario": "grid_0", "seed": 5}) + "\n")
    assert gz.read_bytes() == packed  # never appended to
    assert [r["seed"] for r in read_records(tmp_path / "r.jsonl")] == [10000, 10001, 10002, 5]


def _study(tmp_path: Path) -> study.Study:
    st = study.Study(study.load_plan(_write_plan(tmp_path)), tmp_path / "out")
    for run in st.train_runs():
        for i, v in enumerate(st.eval_targets(run)):
            _write(st.eval_file(run.system, v), _rows(v, 1.0 + i + (run.algo == "ppo")))
    for ref in st.plan.references:
        for i, v in enumerate(st.plan.variants):
            _write(st.eval_file(ref, v), _rows(v, 0.5 * i + (ref == "expert")))
    return st


def _write_plan(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(TINY)
    return path


def _gzip_all(out: Path) -> list[Path]:
    files = sorted((out / "eval").glob("*/*.jsonl"))
    return [gzip_records(f) for f in files]


def test_the_study_reads_gzipped_scores_as_plain_ones(tmp_path):
    """load_results (every table and claim), eval_done (what a resumed study skips) and the estimate of
    what is left are the same on a folder of gzipped records as on the plain one."""
    st = _study(tmp_path)
    done = {(s, v): st.eval_done(s, v) for s in ("none", "expert") for v in st.plan.variants}
    before = json.dumps({str(k): v for k, v in study.load_results(st.plan, st.out).items()})
    left = st.estimate(remaining=True)["eval_episodes"]
    assert all(done.values()) and len(json.loads(before)) == 8
    assert len(_gzip_all(st.out)) == 8 and not list((st.out / "eval").glob("*/*.jsonl"))
    assert json.dumps({str(k): v for k, v in study.load_results(st.plan, st.out).items()}) == before
    assert {k: st.eval_done(*k) for k in done} == done and st.estimate(remaining=True)["eval_episodes"] == left
    # an incomplete or broken .gz is not done
    gz = records_path(st.eval_file("none", "figure_eight_1"))
    gz.write_bytes(gzip_bytes(gzip.decompress(gz.read_bytes()).split(b"\n", 1)[1]))
    assert not st.eval_done("none", "figure_eight_1")
    gz.write_bytes(gz.read_bytes()[:20])
    assert not st.eval_done("none", "figure_eight_1")


def test_a_run_trained_again_drops_its_old_gzipped_scores(tmp_path):
    st = _study(tmp_path)
    run, other = st.train_runs()[:2]
    _gzip_all(st.out)
    _write(st.eval_file(run.system, run.variant), _rows(run.variant, 9.0))  # and a plain one beside its .gz
    files = [st.eval_file(r.system, v) for r in (run, other) for v in st.eval_targets(r)]
    assert all(f.with_name(f.name + ".gz").is_file() for f in files)
    st.train_task(run).prepare()
    assert [records_path(f) is not None for f in files] == [False, False, True, True]
    assert [st.eval_done(r.system, v) for r in (run, other) for v in st.eval_targets(r)] == [False, False, True, True]


def test_an_evaluation_written_again_leaves_no_stale_gz(tmp_path):
    st = _study(tmp_path)
    _gzip_all(st.out)
    task = st.eval_task("none", ["figure_eight_1"], None, "none")
    _write(st.tmp_dir / "none__figure_eight_1__0.jsonl", _rows("figure_eight_1", 3.0))
    task.finish()
    path = st.eval_file("none", "figure_eight_1")
    assert records_path(path) == path and not path.with_name(path.name + ".gz").exists()
    assert read_records(path)[0]["system"] == "none"


def test_compare_reads_gzipped_files(tmp_path, capsys):
    a, b = _write(tmp_path / "a.jsonl", _rows("merge_1", 1.0)), _write(tmp_path / "b.jsonl", _rows("merge_1", 0.0))
    for r in (a, b):  # fault_delay_vh too: the recovered-share lines
        rows = [{**x, "fault_delay_vh": 2.0 + 0.1 * (x["seed"] % 3) - 0.5 * (r == a), "twin_vehicle_hours": 10.0}
                for x in read_records(r)]
        _write(r, rows)
    compare_main([str(a), str(b)])
    want = capsys.readouterr().out
    assert "recovered share" in want
    gza, gzb = gzip_records(a), gzip_records(b)
    compare_main([str(gza), str(gzb)])
    assert capsys.readouterr().out == want
    compare_main([str(a), str(b)])  # the plain names still work: X.jsonl.gz where X.jsonl is gone
    assert capsys.readouterr().out == want


def _benchmark(name: str):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return __import__(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_fundamental_diagram_rerun_sees_the_committed_gzipped_rows():
    fd = _benchmark("fundamental_diagram")
    rows = fd.load(ROOT / "docs" / "fundamental_diagram" / "records.jsonl")
    assert len(rows) == len({(r["scenario"], r["inflow"], r["seed"]) for r in rows}) == 400


def test_headroom_table_only_from_the_committed_gzipped_records(capsys):
    """The committed headroom records give the committed table, run nothing and write nothing."""
    headroom = _benchmark("headroom")
    out = ROOT / "benchmarks" / "results" / "headroom_v5.jsonl"
    found = records_path(out)
    assert found is not None
    stamp = sorted(p.name for p in out.parent.iterdir())
    headroom.main(["--table-only", "--out", str(out)])
    printed = capsys.readouterr().out  # the committed table is this under benchmarks/report.py's provenance line
    assert printed.startswith("| scenario |") and (out.parent / "headroom_v5.md").read_text().endswith(printed)
    assert sorted(p.name for p in out.parent.iterdir()) == stamp
