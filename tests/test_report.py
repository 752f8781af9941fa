"""benchmarks/report.py: every generated results table in the docs is what the committed records give."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import report  # noqa: E402


def test_every_page_is_what_the_records_give():
    """A rerun that changed records (or a hand edit of a table, or of a study's claims and tables)
    without ``python benchmarks/report.py`` fails here, naming the table or study."""
    assert report.stale() == []


def test_every_table_names_committed_records():
    for t in report.TABLES:
        for rec in t.records:
            assert (ROOT / rec).exists(), f"{t.name}: {rec} is not in the repository"
    for st in report.STUDIES:
        assert (ROOT / st.folder / "study.json").is_file(), f"{st.name}: {st.folder} holds no pz-study output"


def test_a_hand_edit_of_a_study_claim_is_caught(tmp_path, monkeypatch):
    study = report.STUDIES[0]
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / study.folder, copy / study.folder)
    claims = copy / study.folder / "claims.md"
    claims.write_text(claims.read_text().replace("held", "HELD", 1))
    monkeypatch.setattr(report, "ROOT", copy)
    assert list(study.differs()) == ["claims.md"]


def _table(text: str) -> report.Table:
    return report.Table("demo", "docs/nowhere.md", ("x.jsonl",), "python run.py", "2026-12-22", lambda: text)


def test_a_table_is_rewritten_between_its_markers_only():
    page = "intro\n<!-- report:demo -->\nold numbers\n<!-- /report:demo -->\nnarrative\n"
    new = report.updated(_table("| a |\n"), page)
    assert new.startswith("intro\n<!-- report:demo -->\n") and new.endswith("<!-- /report:demo -->\nnarrative\n")
    assert "old numbers" not in new and "| a |" in new and "`python run.py`, 2026-12-22" in new
    assert report.updated(_table("| a |\n"), new) == new  # idempotent
    assert report.updated(_table("| b |\n"), new) != new  # changed records -> a changed page


def test_a_page_without_markers_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="no <!-- report:demo -->"):
        report.updated(_table("| a |\n"), "a page with no table\n")


def test_an_unknown_table_name_is_an_argument_error(capsys):
    with pytest.raises(SystemExit) as e:
        report.main(["--only", "nosuch"])
    assert e.value.code == 2 and "unknown table(s) nosuch" in capsys.readouterr().err
