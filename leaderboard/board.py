"""The ranked table of suite v5: the IQM of the recovered share (the share of the faults' cost in
vehicle-hours against the fault-free twin that an entry wins back, against the no-recovery reference
on the same scenario and seed; leaderboard.stats) with stratified-bootstrap 95% intervals, P(>none),
crashes and their paired difference from none, TTR, fault delay, failures; as text, Markdown, HTML
and PNG plots."""

from __future__ import annotations

import html
import math
import sqlite3
from pathlib import Path
from typing import Any

from leaderboard import store
from leaderboard.reasons import clean, public
from leaderboard.stats import MIN_COST, Episodes, summarise
from leaderboard.suite import Suite

NONE = "none"  # the no-recovery reference: the recovered share's 0
WHY_LEFT_OUT = {"small": f"none's fault delay under {MIN_COST:.0%} of the twin's vehicle-hours",
                "no-twin": "no twin", "no-reference": "no no-recovery episode"}


def _episodes(conn: sqlite3.Connection, run: dict) -> tuple[Episodes, list[dict]]:
    """A run's stored episodes as scenario -> seed -> metrics (a key an older row lacks reads as None)."""
    rows = store.episodes(conn, run["id"])
    by: Episodes = {}
    for r in rows:
        by.setdefault(r["scenario"], {})[r["seed"]] = r
    return by, rows


def _mean(rows: list[dict], key: str) -> float:
    values = [row[key] for row in rows if row.get(key) is not None]
    return sum(values) / len(values) if values else math.nan


def _note(entries: list[dict], have_none: bool) -> str:
    """The board's note: which seeds each entry leaves out of its recovered share, and why."""
    if not have_none:
        return "the no-recovery reference is not scored yet: no recovered share"
    parts = []
    for e in entries:
        why = [f"{n} {WHY_LEFT_OUT[k]}" for k, n in e["left_out"].items() if n]
        if why:
            parts.append(f"{e['name']} {sum(e['left_out'].values())} ({', '.join(why)})")
    rule = (f"a seed counts where none's fault_delay_vh is at least {MIN_COST:.0%} of the twin's vehicle-hours "
            "and both episodes have a twin")
    return rule + ("; seeds left out: " + "; ".join(parts) if parts else "; no seed left out")


def standings(conn: sqlite3.Connection, suite: Suite, split: str) -> dict[str, Any]:
    """Every finished run of the split (this suite version), ranked by the IQM of its recovered share
    (each episode against the no-recovery episode of the same scenario and seed); entries without a
    share (no counted seed, or no no-recovery reference yet) come last."""
    runs = [{**r, "name": clean(r["name"], 64), "algorithm": clean(r["algorithm"], 64), "reason": public(r["reason"])}
            for r in store.latest_runs(conn, split, suite.version)]  # only text that is safe to publish
    complete = [r for r in runs if r["status"] == "complete"]
    data = {r["id"]: _episodes(conn, r) for r in complete}
    none = next((data[r["id"]][0] for r in complete if r["kind"] == "reference" and r["name"] == NONE), None)
    entries = []
    for r in complete:
        episodes, rows = data[r["id"]]
        entry = {**r, **summarise(episodes, none or {}), "episodes": len(rows), "ttr_s": _mean(rows, "ttr_s")}
        entries.append(entry)
    entries.sort(key=lambda e: (math.isnan(e["iqm"]), -e["iqm"] if not math.isnan(e["iqm"]) else 0.0, e["name"]))
    failed = [r for r in runs if r["status"] == "failed"]
    return {"split": split, "suite_version": suite.version, "entries": entries, "failed": failed,
            "note": _note(entries, none is not None),
            "scenarios": sorted({k for e in entries for k in e["per_scenario"]})}


def _f(v: float | None, p: int = 2, sign: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:+.{p}f}" if sign else f"{v:.{p}f}"


def _cells(rank: int, e: dict) -> list[str]:
    kind = " (reference)" if e["kind"] == "reference" else ""
    return [str(rank), e["name"] + kind, e["algorithm"], f"{_f(e['iqm'])} [{_f(e['ci'][0])}, {_f(e['ci'][1])}]",
            _f(e["p_vs_none"]), _f(e["crashes"]), _f(e["crash_diff"], sign=True), _f(e["ttr_s"], 1),
            _f(e["fault_delay_vh"], 3), f"{e['counted']}/{e['episodes']}"]


HEADER = ["rank", "entry", "algorithm", "recovered IQM [95% CI]", "P(>none)", "crashes", "crashes - none", "TTR s",
          "fault delay veh-h", "seeds counted/episodes"]


def text_table(board: dict) -> str:
    rows = [HEADER] + [_cells(i + 1, e) for i, e in enumerate(board["entries"])]
    widths = [max(len(r[c]) for r in rows) for c in range(len(HEADER))]
    lines = [f"split {board['split']}, suite v{board['suite_version']}"]
    lines += ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)) for r in rows]
    lines += [f"failed: {r['name']}: {r['reason']}" for r in board["failed"]]
    if board["note"]:
        lines.append(f"note: {board['note']}")
    return "\n".join(lines)


def markdown(board: dict) -> str:
    lines = [f"### Split `{board['split']}` (suite v{board['suite_version']})", "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(_cells(i + 1, e)) + " |" for i, e in enumerate(board["entries"])]
    if board["failed"]:
        lines += ["", "Failed submissions:", ""] + [f"* {r['name']}: {r['reason']}" for r in board["failed"]]
    if board["note"]:
        lines += ["", f"Note: {board['note']}"]
    return "\n".join(lines) + "\n"


def html_page(boards: list[dict], plots: dict[str, list[str]]) -> str:
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>mixedautonomy leaderboard</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #999;padding:4px 8px}th{background:#eee}</style></head><body>",
             "<h1>mixedautonomy leaderboard</h1>",
             "<p>Recovered share per (scenario, seed): 1 - fault_delay_vh(entry) / fault_delay_vh(no recovery), "
             "the vehicle-hours lost against the fault-free twin, on the same scenario and seed: 1 = the faults "
             "cost nothing, 0 = no recovery, below 0 worse. A seed counts where no recovery's fault delay is at "
             f"least {MIN_COST:.0%} of the twin's vehicle-hours. IQM over all counted (scenario, seed) values with "
             "stratified-bootstrap 95% intervals; P(&gt;none) pairs seeds (ties half). Crashes are beside the "
             "share, never in it: crashes - none is the paired difference on the counted seeds.</p>"]
    for board in boards:
        parts.append(f"<h2>Split {html.escape(board['split'])} (suite v{html.escape(board['suite_version'])})</h2>")
        parts.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in HEADER) + "</tr>")
        for i, e in enumerate(board["entries"]):
            parts.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in _cells(i + 1, e)) + "</tr>")
        parts.append("</table>")
        for r in board["failed"]:
            parts.append(f"<p>Failed: {html.escape(r['name'])}: {html.escape(str(r['reason']))}</p>")
        if board["note"]:
            parts.append(f"<p>Note: {html.escape(board['note'])}</p>")
        for png in plots.get(board["split"], []):
            parts.append(f"<img src='{html.escape(png)}' alt='{html.escape(png)}' style='max-width:45%'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def plot_scenarios(board: dict, out: Path) -> list[str]:
    """One bar chart per scenario of every entry's mean recovered share; returns the PNG names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    for sid in board["scenarios"]:
        entries = [e for e in board["entries"] if sid in e["per_scenario"]]
        fig, ax = plt.subplots(figsize=(5, 0.4 * len(entries) + 1.2))
        ax.barh([e["name"] for e in entries][::-1], [e["per_scenario"][sid] for e in entries][::-1], color="#4477aa")
        ax.axvline(0, color="k", lw=0.8)
        ax.axvline(1, color="k", lw=0.8, ls="--")
        ax.set_title(f"{sid} ({board['split']})")
        ax.set_xlabel("mean recovered share (0 = no recovery, 1 = the faults cost nothing)")
        fig.tight_layout()
        name = f"{board['split']}_{sid}.png"
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        names.append(name)
    return names


def render(conn: sqlite3.Connection, suite: Suite, splits: tuple[str, ...], out: Path) -> list[Path]:
    """Write leaderboard.md, index.html and the per-scenario PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    boards = [standings(conn, suite, s) for s in splits]
    plots = {b["split"]: plot_scenarios(b, out) for b in boards}
    (out / "leaderboard.md").write_text("# mixedautonomy leaderboard\n\n" + "\n".join(markdown(b) for b in boards))
    (out / "index.html").write_text(html_page(boards, plots))
    return [out / "leaderboard.md", out / "index.html", *(out / p for names in plots.values() for p in names)]
