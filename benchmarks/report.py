"""The results pages' tables, written from the committed records by one command.

    python benchmarks/report.py            # rewrite every generated table in the docs
    python benchmarks/report.py --check    # exit 1 naming each table that is out of date; writes nothing
    python benchmarks/report.py --list     # the tables: page, records, the command that ran them, date

A generated table sits in its page between ``<!-- report:NAME -->`` and ``<!-- /report:NAME -->``
(or is a page of its own); everything outside the markers is hand-written narrative and is left as
it is. Each table opens with a line naming its records (committed files), the command that produced
them and its date, and this command. Nothing here runs SUMO or trains: the tables are recomputed from
the records alone in a few seconds, and ``tests/test_report.py`` checks that every page is what this
command writes - a table that a new run changed but whose page was not rewritten fails it.

A new results table is a :class:`Table` in :data:`TABLES`; a rerun that rewrites the records updates
its ``run`` and ``date``. A committed pz-study folder (:data:`STUDIES`) is rewritten by the study's
own report (``pz-study --report``: its ``claims.md``/``.csv`` and ``tables/``) from its records;
its plots are left to ``pz-study --report``.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the sibling scripts' table functions

import fundamental_diagram  # noqa: E402
import headroom  # noqa: E402
import learning_table  # noqa: E402


@dataclass(frozen=True)
class Table:
    """One generated table: where it goes, what it is computed from, how those records were made."""

    name: str
    page: str  # relative to the repository root
    records: tuple[str, ...]  # the committed files (or folders) it is computed from
    run: str  # the command that produced the records
    date: str  # the day they were produced (ISO)
    render: Callable[[], str]  # the table's markdown, from the records
    whole_page: bool = False  # the page is the table (no markers)
    header: bool = True  # open with the provenance line (False: ``render`` names its command and date itself)


def _headroom() -> str:
    from agents.records import read_records

    return headroom.table(read_records(ROOT / "benchmarks/results/headroom_v5.jsonl")) + "\n"


def _fundamental() -> str:
    rows = fundamental_diagram.load(ROOT / "docs/fundamental_diagram/records.jsonl")
    return fundamental_diagram.table(fundamental_diagram.summarise(rows), "python benchmarks/fundamental_diagram.py",
                                     "2026-12-22")


def _learning(plan: str, folder: str) -> Callable[[], str]:
    return lambda: learning_table.report(plan, ROOT / folder)


def _board(split: str) -> Callable[[], str]:
    def render() -> str:
        from leaderboard import board, records
        from leaderboard.suite import load_suite

        suite = load_suite()
        conn = records.load(ROOT / "leaderboard/records", suite, (split,))
        return board.markdown(board.standings(conn, suite, split))
    return render


BOARD_RUN = ("pz-leaderboard baselines --split SPLIT --workers 2; pz-leaderboard score leaderboard/examples/heuristic "
             "--split SPLIT --workers 2; pz-leaderboard export --out leaderboard/records")
TABLES: tuple[Table, ...] = (
    Table("headroom_v5", "docs/suite_v5.md", ("benchmarks/results/headroom_v5.jsonl.gz",),
          "python benchmarks/headroom.py --seeds 1000-1049 --workers 2", "2026-12-22", _headroom),
    Table("headroom_v5_file", "benchmarks/results/headroom_v5.md", ("benchmarks/results/headroom_v5.jsonl.gz",),
          "python benchmarks/headroom.py --seeds 1000-1049 --workers 2", "2026-12-22", _headroom, whole_page=True),
    Table("fundamental_diagram", "docs/fundamental_diagram/table.md", ("docs/fundamental_diagram/records.jsonl.gz",),
          "python benchmarks/fundamental_diagram.py", "2026-12-22", _fundamental, whole_page=True, header=False),
    Table("learning_v5", "docs/learning/study_v5.md", ("docs/learning/study_v5",),
          "pz-study --plan learning_v5 --workers 2", "2026-12-22", _learning("learning_v5", "docs/learning/study_v5")),
    Table("learning_v5_grid", "docs/learning/study_v5.md", ("docs/learning/study_v5_grid",),
          "pz-study --plan learning_v5_grid --workers 2", "2026-12-22",
          _learning("learning_v5_grid", "docs/learning/study_v5_grid")),
    Table("learning_v5_bottleneck", "docs/learning/study_v5.md", ("docs/learning/study_v5_bottleneck",),
          "pz-study --plan learning_v5_bottleneck --workers 2", "2026-12-22",
          _learning("learning_v5_bottleneck", "docs/learning/study_v5_bottleneck")),
    Table("learning_v5_figure_eight_imitation", "docs/learning/study_v5.md",
          ("docs/learning/study_v5_figure_eight_imitation",),
          "pz-study --plan learning_v5_figure_eight_imitation --workers 2", "2026-12-22",
          _learning("learning_v5_figure_eight_imitation", "docs/learning/study_v5_figure_eight_imitation")),
    Table("learning_v5_bottleneck_imitation", "docs/learning/study_v5.md",
          ("docs/learning/study_v5_bottleneck_imitation",),
          "pz-study --plan learning_v5_bottleneck_imitation --workers 2", "2026-12-22",
          _learning("learning_v5_bottleneck_imitation", "docs/learning/study_v5_bottleneck_imitation")),
    Table("board_dev", "docs/results.md", ("leaderboard/records",), BOARD_RUN.replace("SPLIT", "dev"), "2026-12-22",
          _board("dev")),
    Table("board_unseen", "docs/results.md", ("leaderboard/records",), BOARD_RUN.replace("SPLIT", "unseen"),
          "2026-12-22", _board("unseen")),
)


@dataclass(frozen=True)
class StudyReport:
    """A committed pz-study folder's text report: what ``pz-study --plan PLAN --out FOLDER --report``
    writes from the folder's records (claims and tables; not the plots)."""

    name: str
    folder: str  # relative to the repository root
    plan: str

    def expected(self) -> dict[str, str]:
        """{path within the folder: text} of the report the folder's records give (written in a copy)."""
        from agents.study import load_plan
        from agents.study.report import write_report

        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "study"
            shutil.copytree(ROOT / self.folder, copy, ignore=shutil.ignore_patterns("plots"))
            write_report(load_plan(self.plan), copy)
            return {p.relative_to(copy).as_posix(): p.read_text() for p in _report_files(copy)}

    def differs(self) -> dict[str, str]:
        """The report's files whose committed text is not what the records give."""
        here = ROOT / self.folder
        return {k: v for k, v in self.expected().items()
                if not (here / k).is_file() or (here / k).read_text() != v}


def _report_files(folder: Path) -> list[Path]:
    return sorted([*folder.glob("claims.*"), *folder.glob("tables/*.md"), *folder.glob("tables/*.csv")])


STUDIES: tuple[StudyReport, ...] = (
    StudyReport("study_v5", "docs/learning/study_v5", "learning_v5"),
    StudyReport("study_v5_grid", "docs/learning/study_v5_grid", "learning_v5_grid"),
    StudyReport("study_v5_bottleneck", "docs/learning/study_v5_bottleneck", "learning_v5_bottleneck"),
    StudyReport("study_v5_figure_eight_imitation", "docs/learning/study_v5_figure_eight_imitation",
                "learning_v5_figure_eight_imitation"),
    StudyReport("study_v5_bottleneck_imitation", "docs/learning/study_v5_bottleneck_imitation",
                "learning_v5_bottleneck_imitation"),
    StudyReport("credit_v5", "docs/learning/credit_v5", "credit_v5"),
)


def provenance(t: Table) -> str:
    """The line a table opens with: its records, their command and date, and this command."""
    files = ", ".join(f"`{r}`" for r in t.records)
    return (f"<!-- written by `python benchmarks/report.py` (do not edit by hand) -->\n"
            f"*From {files}: `{t.run}`, {t.date}.*\n\n")


def block(t: Table) -> str:
    """The table's text as it belongs in its page (markers included where the page has narrative)."""
    body = (provenance(t) if t.header else "") + t.render()
    if t.whole_page:
        return body
    return f"<!-- report:{t.name} -->\n{body}<!-- /report:{t.name} -->"


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(rf"<!-- report:{re.escape(name)} -->\n.*?<!-- /report:{re.escape(name)} -->", re.S)


def updated(t: Table, text: str) -> str:
    """``text`` (the page) with the table rewritten. Raises ValueError if a narrative page lacks the
    table's markers (add ``<!-- report:NAME -->`` and ``<!-- /report:NAME -->`` where it goes)."""
    if t.whole_page:
        return block(t)
    pattern = _pattern(t.name)
    if not pattern.search(text):
        raise ValueError(f"{t.page} has no <!-- report:{t.name} --> ... <!-- /report:{t.name} --> markers; "
                         "add them where the table goes")
    new = block(t)
    return pattern.sub(lambda _: new, text, count=1)


def stale(tables: tuple[Table, ...] = TABLES, studies: tuple[StudyReport, ...] = STUDIES) -> list[str]:
    """Names of the tables whose page differs from what :func:`updated` writes, and of the studies
    whose report differs from what their records give."""
    out = []
    for t in tables:
        path = ROOT / t.page
        text = path.read_text() if path.is_file() else ""
        if updated(t, text) != text:
            out.append(t.name)
    return out + [st.name for st in studies if st.differs()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page is out of date")
    ap.add_argument("--list", action="store_true", help="list the tables and exit")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="these tables only")
    args = ap.parse_args(argv)
    names = {t.name for t in TABLES} | {st.name for st in STUDIES}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        ap.error(f"unknown table(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    tables = tuple(t for t in TABLES if not args.only or t.name in args.only)
    studies = tuple(st for st in STUDIES if not args.only or st.name in args.only)
    if args.list:
        for t in tables:
            print(f"{t.name}: {t.page} <- {', '.join(t.records)} ({t.run}; {t.date})")
        for st in studies:
            print(f"{st.name}: {st.folder}/claims.md, tables/ <- its records (pz-study --plan {st.plan} --report)")
        return 0
    if args.check:
        bad = stale(tables, studies)
        where = {**{t.name: t.page for t in tables}, **{st.name: st.folder for st in studies}}
        for name in bad:
            print(f"out of date: {name} ({where[name]}); run python benchmarks/report.py")
        return 1 if bad else 0
    for t in tables:
        path = ROOT / t.page
        text = path.read_text() if path.is_file() else ""
        new = updated(t, text)
        if new != text:
            path.write_text(new)
            print(f"wrote {t.name} -> {t.page}")
        else:
            print(f"unchanged {t.name} ({t.page})")
    for st in studies:
        changed = st.differs()
        for rel, text in changed.items():
            (ROOT / st.folder / rel).write_text(text)
        print(f"wrote {st.name} -> {st.folder} ({len(changed)} files)" if changed else f"unchanged {st.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
