"""The ranked table: normalised scores, IQM with stratified-bootstrap 95% intervals, probability of
improvement over each reference, raw metrics, failures; as text, Markdown, HTML and PNG plots."""

from __future__ import annotations

import html
import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from leaderboard import store
from leaderboard.reasons import clean, public
from leaderboard.stats import Seeded, iqm, normalise, probability_of_improvement, stratified_bootstrap
from leaderboard.suite import Suite

HIGH = "expert"  # the reference that scores 1: a fixed scale that no retraining moves (like human-normalised Atari)
RAW = ("crashes", "ttr_s", "nsr", "mean_speed_kmh")


def _scores(conn: sqlite3.Connection, run: dict) -> tuple[Seeded, list[dict]]:
    rows = store.episodes(conn, run["id"])
    by: Seeded = {}
    for r in rows:
        by.setdefault(r["scenario"], {})[r["seed"]] = r["composite"]
    return by, rows


def standings(conn: sqlite3.Connection, suite: Suite, split: str) -> dict[str, Any]:
    """Every finished run of the split (this suite version), ranked by the IQM of its normalised
    scores (each episode against the no-recovery episode of the same scenario and seed)."""
    runs = [{**r, "name": clean(r["name"], 64), "algorithm": clean(r["algorithm"], 64), "reason": public(r["reason"])}
            for r in store.latest_runs(conn, split, suite.version)]  # only text that is safe to publish
    complete = [r for r in runs if r["status"] == "complete"]
    data = {r["id"]: _scores(conn, r) for r in complete}
    refs = {r["name"]: data[r["id"]][0] for r in complete if r["kind"] == "reference"}
    note = ""
    if "none" in refs and HIGH in refs:
        norm = {rid: normalise(scores, refs["none"], refs[HIGH]) for rid, (scores, _) in data.items()}
    else:
        note = f"the no-recovery and {HIGH} references are not both scored yet: scores are raw composites"
        norm = {rid: {k: np.array(list(v.values())) for k, v in scores.items()} for rid, (scores, _) in data.items()}
    entries = []
    for r in complete:
        scores, (raw, rows) = norm[r["id"]], data[r["id"]]
        point, lo, hi = stratified_bootstrap(scores, iqm)
        entry = {**r, "iqm": point, "ci": (lo, hi), "episodes": len(rows),
                 "per_scenario": {k: float(v.mean()) for k, v in scores.items()}}
        for ref in ("none", HIGH):
            entry[f"p_vs_{ref}"] = probability_of_improvement(raw, refs[ref]) if ref in refs else math.nan
        for m in RAW:
            values = [row[m] for row in rows if row.get(m) is not None]
            entry[m] = float(np.mean(values)) if values else math.nan
        entries.append(entry)
    entries.sort(key=lambda e: -e["iqm"] if not math.isnan(e["iqm"]) else math.inf)
    unpaired = {e["name"]: e["episodes"] - sum(len(v) for v in norm[e["id"]].values()) for e in entries}
    if not note and any(unpaired.values()):
        note = "episodes without a no-recovery episode on the same scenario and seed are left out: " + ", ".join(
            f"{name} {n}" for name, n in unpaired.items() if n)
    failed = [r for r in runs if r["status"] == "failed"]
    return {"split": split, "suite_version": suite.version, "entries": entries, "failed": failed, "note": note,
            "scenarios": sorted({k for e in entries for k in e["per_scenario"]})}


def _cells(rank: int, e: dict) -> list[str]:
    f = lambda v, p=2: "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{p}f}"  # noqa: E731
    kind = " (reference)" if e["kind"] == "reference" else ""
    return [str(rank), e["name"] + kind, e["algorithm"], f"{f(e['iqm'])} [{f(e['ci'][0])}, {f(e['ci'][1])}]",
            f(e["p_vs_none"]), f(e[f"p_vs_{HIGH}"]), f(e["crashes"]), f(e["ttr_s"], 1), f(e["nsr"]),
            f(e["mean_speed_kmh"], 1), str(e["episodes"])]


HEADER = ["rank", "entry", "algorithm", "IQM [95% CI]", "P(>none)", f"P(>{HIGH})", "crashes", "TTR s", "NSR",
          "speed km/h", "episodes"]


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
             "<p>Normalised score per episode: (composite - no recovery on the same scenario and seed) / "
             "|mean expert - mean no recovery| of the scenario, so no recovery is 0 and the expert reference +1 on "
             "average (or -1 where it does worse); IQM over all (scenario, seed) episodes with stratified-bootstrap "
             "95% intervals; P(&gt;ref) pairs episodes by seed.</p>"]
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
    """One bar chart per scenario of every entry's mean normalised score; returns the PNG names."""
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
        ax.axvline(-1, color="k", lw=0.8, ls="--")
        ax.set_title(f"{sid} ({board['split']})")
        ax.set_xlabel("normalised score (0 = no recovery, +-1 = expert)")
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
