"""Results in an embedded SQLite database: one row per scoring run, one row per scored episode.

Every episode is written in its own transaction as soon as it is scored, so a crash mid-run loses
nothing already scored and leaves no half rows; a run stays ``running`` until it is marked
``complete`` or ``failed`` (with the reason). Several scoring processes may write at once (WAL).
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    kind TEXT NOT NULL,              -- "submission" or "reference"
    algorithm TEXT NOT NULL,
    digest TEXT NOT NULL,            -- SHA-256 of the submission's files
    split TEXT NOT NULL,
    suite_version TEXT NOT NULL,
    status TEXT NOT NULL,            -- running, complete, failed
    reason TEXT,
    started REAL NOT NULL,
    finished REAL,
    versions TEXT NOT NULL,          -- JSON: package versions
    info TEXT NOT NULL               -- JSON: authors, contact, description
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    scenario TEXT NOT NULL,
    seed INTEGER NOT NULL,
    composite REAL NOT NULL,
    metrics TEXT NOT NULL,           -- JSON: the env's episode metrics
    PRIMARY KEY (run_id, scenario, seed)
);
"""


def connect(path: str | Path) -> sqlite3.Connection:
    """Open (and create) the database."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path, timeout=60.0, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.executescript(SCHEMA)
    return conn


def start_run(conn: sqlite3.Connection, *, name: str, kind: str, algorithm: str, digest: str, split: str,
              suite_version: str, versions: dict[str, str], info: dict[str, Any]) -> int:
    with conn:
        cur = conn.execute(
            "INSERT INTO runs (name, kind, algorithm, digest, split, suite_version, status, started, versions, info)"
            " VALUES (?, ?, ?, ?, ?, ?, 'running', ?, ?, ?)",
            (name, kind, algorithm, digest, split, suite_version, time.time(), json.dumps(versions), json.dumps(info)))
    return int(cur.lastrowid)


def add_episode(conn: sqlite3.Connection, run_id: int, scenario: str, seed: int, composite: float,
                metrics: dict[str, Any]) -> None:
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()}
    with conn:
        conn.execute("INSERT INTO episodes VALUES (?, ?, ?, ?, ?)",
                     (run_id, scenario, int(seed), float(composite), json.dumps(clean)))


def finish_run(conn: sqlite3.Connection, run_id: int, status: str, reason: str | None = None) -> None:
    with conn:
        conn.execute("UPDATE runs SET status = ?, reason = ?, finished = ? WHERE id = ?",
                     (status, reason, time.time(), run_id))


def latest_runs(conn: sqlite3.Connection, split: str, suite_version: str) -> list[dict[str, Any]]:
    """The latest finished run of every (name, digest) for a split and suite version."""
    rows = conn.execute(
        "SELECT id, name, kind, algorithm, digest, status, reason, finished, info FROM runs"
        " WHERE split = ? AND suite_version = ? AND status != 'running' ORDER BY id", (split, suite_version)).fetchall()
    latest: dict[tuple[str, str], dict[str, Any]] = {}
    for rid, name, kind, algo, digest, status, reason, finished, info in rows:
        latest[(name, digest)] = {"id": rid, "name": name, "kind": kind, "algorithm": algo, "digest": digest,
                                  "status": status, "reason": reason, "finished": finished, "info": json.loads(info)}
    return list(latest.values())


def episodes(conn: sqlite3.Connection, run_id: int) -> list[dict[str, Any]]:
    rows = conn.execute("SELECT scenario, seed, composite, metrics FROM episodes WHERE run_id = ?"
                        " ORDER BY scenario, seed", (run_id,)).fetchall()
    return [{"scenario": s, "seed": seed, "composite": c, **json.loads(m)} for s, seed, c, m in rows]
