"""ScoringError reasons that publish nothing: a fixed category and a short detail built by the scorer.

A recorded reason reads ``category: detail``. The detail comes from fixed templates filled with what
the scorer itself knows (the scenario id, the episode's index, a limit, a built-in exception's name,
an exit status), never with text that a submission produced: exception messages, printed output and
returned values go to the operator's private log (:func:`log`, a file next to the database, mode
0600), not into the database, ``show``, ``leaderboard.md`` or ``index.html``.
"""

from __future__ import annotations

import builtins
import json
import os
import re
import time
from pathlib import Path
from typing import Any

CATEGORIES = {
    "invalid-submission": "the manifest or the files failed the checks before scoring",
    "too-large": "the submission is over the size cap (limits.submission_mb, limits.submission_files)",
    "policy-error": "the policy raised an exception (in make_policy, reset or act)",
    "memory-limit": "the policy ran out of its address space (limits.memory_mb)",
    "timeout": "a call or an episode took longer than its wall-time limit",
    "cpu-limit": "the policy's processes used more CPU time than limits.cpu_seconds in one episode",
    "died": "the policy process exited or was killed",
    "bad-reply": "a reply broke the protocol: not JSON, over 1 MiB, nested too deep, numbers out of range",
    "bad-action": "an action of the wrong type, shape or agent, or not a finite number",
    "sandbox": "the sandbox could not be started (an operator problem)",
    "scorer-error": "the scorer failed on this episode (a bug of ours, not the submission's)",
    "scorer-died": "the scoring process stopped before the run finished (marked at the next start)",
    "interrupted": "the operator stopped the scoring process",
}
MAX_DETAIL = 200
MAX_REASON = 400
MAX_RAW = 8000
_SAFE = re.compile(r"[A-Za-z0-9 _.,:;()/+='%-]")  # nothing that Markdown or HTML would read as markup
_TOKEN = re.compile(r"[A-Za-z0-9_.-]{1,32}")
_FORMAT = re.compile("({}): ".format("|".join(re.escape(c) for c in CATEGORIES)))
BUILTIN_EXCEPTIONS = frozenset(n for n, v in vars(builtins).items()
                               if isinstance(v, type) and issubclass(v, BaseException))
WITHHELD = "other: (not shown: recorded by an older scorer, before reasons were sanitised)"


class ScoringError(Exception):
    """One episode's (or submission's) failure: a category, a public detail, the raw text for the log."""

    def __init__(self, category: str, detail: str, raw: str = "") -> None:
        if category not in CATEGORIES:
            raise ValueError(f"unknown failure category {category!r}")
        self.category, self.detail, self.raw = category, clean(detail, MAX_DETAIL), raw
        super().__init__(f"{category}: {self.detail}")

    def reason(self, where: str = "") -> str:
        return f"{self.category}: {self.detail}" + (f" ({where})" if where else "")


def clean(text: str, limit: int = MAX_DETAIL) -> str:
    """Printable ASCII from a small set, one line, capped."""
    out = "".join(ch if _SAFE.fullmatch(ch) else " " for ch in str(text))
    out = " ".join(out.split())
    return out if len(out) <= limit else out[:limit - 3] + "..."


def token(value: Any) -> str:
    """A short identifier-like value as it is, anything else hidden."""
    return value if isinstance(value, str) and _TOKEN.fullmatch(value) else "(hidden)"


def exception_name(name: Any) -> str:
    """A built-in exception's name, or "an exception" for any other (its name is submission text)."""
    return name if isinstance(name, str) and name in BUILTIN_EXCEPTIONS else "an exception"


def public(reason: str | None) -> str:
    """What may be shown of a recorded reason: ours verbatim, anything else (older rows) withheld."""
    if not reason:
        return ""
    if _FORMAT.match(reason) and clean(reason, MAX_REASON) == reason:
        return reason
    return WITHHELD


def sanitise_problems(problems: list[str]) -> str:
    """Manifest problems for the public reason: quoted values kept only when they are short tokens."""
    def quoted(m: re.Match) -> str:
        return f"'{token(m.group(2))}'"
    parts = [re.sub(r"(['\"])(.*?)\1", quoted, p) for p in problems]
    return clean("; ".join(parts), MAX_DETAIL)


def join(reasons: list[str]) -> str:
    return clean("; ".join(reasons), MAX_REASON)


def log_path(db: str | Path) -> Path:
    """The operator's private log, next to the database."""
    return Path(str(db) + ".operator.log")


def log(db: str | Path | None, **entry: Any) -> None:
    """Append one JSON line (raw texts capped) to the operator log; never raises."""
    if db is None:
        return
    record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), **{
        k: (v[-MAX_RAW:] if isinstance(v, str) else v) for k, v in entry.items()}}
    try:
        fd = os.open(log_path(db), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        try:
            os.write(fd, (json.dumps(record, default=str) + "\n").encode())
        finally:
            os.close(fd)
    except OSError:
        pass
