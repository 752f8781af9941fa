"""Results in an embedded SQLite database: one row per scoring run, one row per scored episode.

Every episode is written in its own transaction as soon as it is scored, so a crash mid-run loses
nothing already scored and leaves no half rows; a run stays ``running`` until it is marked
``complete`` or ``failed`` (with the reason). Several scoring processes may write at once (WAL).
Each run records which process scores it (host, boot, pid and the pid's start time); a run left
``running`` by a process that no longer exists is marked ``failed`` (``scorer-died``) by
:func:`reap_dead`, which every scoring start and ``show`` call.
"""

from __future__ import annotations

import json
import math
import os
import socket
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
    info TEXT NOT NULL,              -- JSON: authors, contact, description
    scorer TEXT                      -- host|boot id|pid|start time of the scoring process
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
    if "scorer" not in {row[1] for row in conn.execute("PRAGMA table_info(runs)")}:
        with conn:
            conn.execute("ALTER TABLE runs ADD COLUMN scorer TEXT")
    return conn


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            return f.read().strip()
    except OSError:
        return "?"


def _start_time(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def scorer_id(pid: int | None = None) -> str:
    """This process (or ``pid``) as the owner of a run."""
    pid = os.getpid() if pid is None else pid
    return f"{socket.gethostname()}|{_boot_id()}|{pid}|{_start_time(pid)}"


def _alive(owner: str | None) -> bool:
    if not owner or owner.count("|") != 3:
        return False
    host, boot, pid, started = owner.split("|")
    if host != socket.gethostname():
        return True  # another machine's process: cannot tell, leave it
    return boot == _boot_id() and pid.isdigit() and _start_time(int(pid)) == started != "None"


def reap_dead(conn: sqlite3.Connection) -> list[int]:
    """Mark runs whose scoring process is gone as failed (scorer-died); return their ids."""
    dead = [(rid, owner) for rid, owner in conn.execute("SELECT id, scorer FROM runs WHERE status = 'running'")
            if not _alive(owner)]
    for rid, owner in dead:
        why = ("scorer-died: the scoring process stopped before the run finished"
               + ("" if owner else " (a scorer that recorded no owner)"))
        with conn:
            conn.execute("UPDATE runs SET status = 'failed', reason = ?, finished = ?"
                         " WHERE id = ? AND status = 'running'", (why, time.time(), rid))
    return [rid for rid, _ in dead]


def start_run(conn: sqlite3.Connection, *, name: str, kind: str, algorithm: str, digest: str, split: str,
              suite_version: str, versions: dict[str, str], info: dict[str, Any]) -> int:
    with conn:
        cur = conn.execute(
            "INSERT INTO runs (name, kind, algorithm, digest, split, suite_version, status, started, versions, info,"
            " scorer) VALUES (?, ?, ?, ?, ?, ?, 'running', ?, ?, ?, ?)",
            (name, kind, algorithm, digest, split, suite_version, time.time(), json.dumps(versions), json.dumps(info),
             scorer_id()))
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
