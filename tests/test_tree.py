"""The tracked tree stays lean (issue 27 item 4): at most 15 MB, no training checkpoints, exported
programs under docs/ or run logs, and every file taken out is listed in docs/MANIFEST_untracked.json
and kept out by .gitignore."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAX_BYTES = 15 * 10**6
MANIFEST = json.loads((ROOT / "docs" / "MANIFEST_untracked.json").read_text())


def _git(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(ROOT), *args], input=stdin, capture_output=True, text=True)


@pytest.fixture(scope="module")
def tracked() -> list[str]:
    if shutil.which("git") is None or _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout")
    return _git("ls-files", "-z").stdout.split("\0")[:-1]


def test_the_tracked_tree_is_at_most_15_mb(tracked):
    sizes = {p: (ROOT / p).stat().st_size for p in tracked if (ROOT / p).is_file()}
    total = sum(sizes.values())
    largest = ", ".join(f"{p} {n / 1e6:.2f} MB" for p, n in sorted(sizes.items(), key=lambda x: -x[1])[:5])
    assert total <= MAX_BYTES, f"tracked files take {total / 1e6:.2f} MB (at most 15): largest {largest}"


def test_no_checkpoints_exports_under_docs_or_run_logs_are_tracked(tracked):
    junk = [p for p in tracked if p.endswith(".pt") or (p.startswith("docs/") and p.endswith((".pt2", ".log")))
            or re.fullmatch(r"docs/study/[^/]+/runs/[^/]+/(?!log\.csv$|config\.json$|validation\.json$).+", p)]
    assert not junk, f"not to be committed (see .gitignore): {junk[:5]}"


def test_every_file_taken_out_is_in_the_manifest_untracked_and_ignored(tracked):
    files = MANIFEST["files"]
    assert MANIFEST["count"] == len(files) and MANIFEST["total_bytes"] == sum(f["size"] for f in files)
    assert re.fullmatch(r"[0-9a-f]{40}", MANIFEST["commit"])
    for f in files:
        assert re.fullmatch(r"[0-9a-f]{64}", f["sha256"]) and f["size"] > 0 and f["command"], f["path"]
    paths = [f["path"] for f in files]
    assert not set(paths) & set(tracked)
    ignored = _git("check-ignore", "--no-index", "--stdin", stdin="\n".join(paths) + "\n").stdout.splitlines()
    assert sorted(ignored) == sorted(paths), f"not ignored: {sorted(set(paths) - set(ignored))[:5]}"
    # what the study report reads from a run folder stays committable
    keep = [f"docs/study/paper/runs/ppo__grid_0__s0/{name}" for name in ("log.csv", "config.json", "validation.json")]
    assert _git("check-ignore", "--no-index", "--stdin", stdin="\n".join(keep) + "\n").stdout == ""
