"""The board's inputs as files that can be committed: ``pz-leaderboard export`` writes the runs and
scored episodes that a board is rendered from, and ``pz-leaderboard render --records DIR`` rebuilds
the board from them, byte for byte what ``render`` gives from the database.

A records folder holds

* ``meta.json``: the format, the suite version and the splits exported, and the counts;
* ``runs.jsonl``: one line per run the board shows (per split, the latest finished run of every
  entry: :func:`leaderboard.store.latest_runs`): id, name, kind, algorithm, digest, split, suite
  version, status, public reason, start and end times, package versions;
* ``episodes.jsonl.gz``: one line per scored episode of those runs (run id, scenario, seed,
  composite, the env's episode metrics), gzip-compressed without a time stamp, so that exporting the
  same database twice gives the same bytes.

Only what the board publishes leaves the database: names and reasons as the board shows them
(:func:`leaderboard.reasons.clean`, :func:`leaderboard.reasons.public`), no submitter contact
details and no scorer process ids. The test split is never exported (its seeds are private).
Rendering loads the records into an in-memory database and runs :func:`leaderboard.board.render`
on it, so the two paths cannot drift apart.
"""

from __future__ import annotations

import gzip
import io
import json
import sqlite3
from pathlib import Path
from typing import Any

from leaderboard import store
from leaderboard.reasons import clean, public
from leaderboard.suite import Suite
from mixedautonomy_env.config import ConfigError

FORMAT = 1
EXPORTABLE = ("dev", "unseen")  # the test split's seeds are the operator's secret
RUN_COLUMNS = ("id", "name", "kind", "algorithm", "digest", "split", "suite_version", "status", "reason", "started",
               "finished", "versions")
FILES = ("meta.json", "runs.jsonl", "episodes.jsonl.gz")


def _json_line(obj: Any) -> str:
    return json.dumps(obj, allow_nan=False) + "\n"


def export(conn: sqlite3.Connection, suite: Suite, splits: tuple[str, ...], out: Path) -> list[Path]:
    """Write the runs and episodes that the board of ``splits`` (this suite version) reads into ``out``;
    return the files written. Raises ConfigError for the test split or when there is nothing to export."""
    bad = [s for s in splits if s not in EXPORTABLE]
    if bad:
        raise ConfigError(f"export: split {bad[0]!r} is not exported (its seeds are private); "
                          f"splits that can be: {', '.join(EXPORTABLE)}")
    ids = sorted({r["id"] for s in splits for r in store.latest_runs(conn, s, suite.version)})
    if not ids:
        raise ConfigError(f"export: the database holds no finished run of suite v{suite.version} on "
                          f"{', '.join(splits)}: nothing to export")
    marks = ",".join("?" * len(ids))
    rows = conn.execute(f"SELECT {', '.join(RUN_COLUMNS)} FROM runs WHERE id IN ({marks}) ORDER BY id",
                        ids).fetchall()
    runs = []
    for row in rows:
        run = dict(zip(RUN_COLUMNS, row))
        run.update(name=clean(run["name"], 64), algorithm=clean(run["algorithm"], 64),
                   reason=public(run["reason"]) or None, versions=json.loads(run["versions"]))
        runs.append(run)
    seen: dict[tuple, str] = {}
    for run in runs:  # two entries the board keeps apart must stay apart once their names are cleaned
        key = (run["split"], run["name"], run["digest"])
        if key in seen:
            raise ConfigError(f"export: runs {seen[key]} and {run['id']} read the same once their names are "
                              f"cleaned ({run['name']!r}); rename one and score it again")
        seen[key] = run["id"]
    episodes = conn.execute(f"SELECT run_id, scenario, seed, composite, metrics FROM episodes WHERE run_id IN "
                            f"({marks}) ORDER BY run_id, scenario, seed", ids).fetchall()
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.jsonl").write_text("".join(_json_line(r) for r in runs))
    buf = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buf, compresslevel=9, mtime=0) as gz:
        for run_id, scenario, seed, composite, metrics in episodes:
            gz.write(_json_line({"run": run_id, "scenario": scenario, "seed": seed, "composite": composite,
                                 "metrics": json.loads(metrics)}).encode())
    (out / "episodes.jsonl.gz").write_bytes(buf.getvalue())
    meta = {"format": FORMAT, "suite_version": suite.version, "splits": list(splits), "runs": len(runs),
            "episodes": len(episodes), "written_by": "pz-leaderboard export",
            "render": f"pz-leaderboard render --records {out.as_posix()} --out DIR --splits {' '.join(splits)}"}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return [out / name for name in FILES]


def load(folder: Path, suite: Suite, splits: tuple[str, ...]) -> sqlite3.Connection:
    """An in-memory database holding a records folder's runs and episodes, checked against the suite
    version and the splits to render."""
    missing = [name for name in FILES if not (folder / name).is_file()]
    if missing:
        raise ConfigError(f"records {folder}: {', '.join(missing)} missing (write them with pz-leaderboard export)")
    meta = json.loads((folder / "meta.json").read_text())
    if meta.get("format") != FORMAT:
        raise ConfigError(f"records {folder}: format {meta.get('format')!r}, this version reads {FORMAT}")
    if meta.get("suite_version") != suite.version:
        raise ConfigError(f"records {folder} are of suite v{meta.get('suite_version')}, the suite is v{suite.version}: "
                          "export them again from a database scored on this suite")
    absent = [s for s in splits if s not in meta.get("splits", [])]
    if absent:
        raise ConfigError(f"records {folder} hold no split {absent[0]!r} (they hold {', '.join(meta['splits'])})")
    conn = sqlite3.connect(":memory:", isolation_level=None)
    conn.executescript(store.SCHEMA)
    runs = [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines() if line.strip()]
    with gzip.open(folder / "episodes.jsonl.gz", "rt") as f:
        episodes = [json.loads(line) for line in f if line.strip()]
    with conn:
        conn.executemany(
            f"INSERT INTO runs ({', '.join(RUN_COLUMNS)}, info) VALUES ({', '.join('?' * (len(RUN_COLUMNS) + 1))})",
            [(*(json.dumps(r[k]) if k == "versions" else r[k] for k in RUN_COLUMNS), "{}") for r in runs])
        conn.executemany("INSERT INTO episodes VALUES (?, ?, ?, ?, ?)",
                         [(e["run"], e["scenario"], e["seed"], e["composite"], json.dumps(e["metrics"]))
                          for e in episodes])
    if len(runs) != meta.get("runs") or len(episodes) != meta.get("episodes"):
        raise ConfigError(f"records {folder}: {len(runs)} runs and {len(episodes)} episodes, meta.json says "
                          f"{meta.get('runs')} and {meta.get('episodes')}")
    return conn
