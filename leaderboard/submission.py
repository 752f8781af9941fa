"""Submissions: a folder with ``submission.toml`` and either exported policies or a Python entry point.

``submission.toml``::

    name = "my-controller"                 # required, short and unique
    authors = ["Ada Lovelace"]             # required, at least one
    contact = "ada@example.org"            # required
    description = "what it does"           # required
    algorithm = "ppo-attn"                 # required, free text
    policy = "policy.pt2"                  # a torch.export program for every family, or a table
                                           #   [policy] figure_eight = "f8.pt2", grid = "grid.pt2", ...
    # entry_point = "my_policy:make_policy"  # instead of policy: Python, run in the sandbox

Everything is checked before scoring starts; :class:`SubmissionError` lists every problem found. A
program exported from a ``pz-train`` run with ``hold`` > 1 (one decision per ``hold`` env steps,
recorded in its metadata) is asked once per decision, its actions held in between, as ``pz-eval``
does (:class:`mixedautonomy_env.wrappers.ActionHold`); ``hold`` is at most :data:`MAX_HOLD`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import stat
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from leaderboard.reasons import ScoringError
from mixedautonomy_env.config import FAMILIES

REQUIRED = {"name": str, "authors": list, "contact": str, "description": str, "algorithm": str}
OPTIONAL = {"policy": (str, dict), "entry_point": str}
SHOWN = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.+()-]{0,63}")  # name and algorithm: printed in the tables


class SubmissionError(ValueError):
    """A submission is malformed; ``problems`` lists what is wrong."""

    def __init__(self, folder: Path, problems: list[str]) -> None:
        self.problems = problems
        super().__init__(f"submission {folder} is not valid:\n  - " + "\n  - ".join(problems))


@dataclass(frozen=True)
class Submission:
    """A validated submission."""

    folder: Path
    name: str
    authors: tuple[str, ...]
    contact: str
    description: str
    algorithm: str
    kind: str  # "export" or "python"
    policies: dict[str, str]  # family -> exported program file (kind "export")
    entry_point: str = ""  # "module:function" (kind "python")
    holds: dict[str, int] = field(default_factory=dict)  # family -> env steps per decision (> 1 only)

    @property
    def digest(self) -> str:
        """SHA-256 over every file of the submission (names and contents)."""
        return folder_digest(self.folder)

    def families(self) -> tuple[str, ...]:
        return tuple(self.policies) if self.kind == "export" else FAMILIES


def folder_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        h.update(str(path.relative_to(folder)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def load_submission(folder: str | Path) -> Submission:
    """Read and check a submission folder's manifest and files (not yet the policy itself)."""
    folder = Path(folder)
    manifest = folder / "submission.toml"
    if not folder.is_dir():
        raise SubmissionError(folder, [f"{folder} is not a folder"])
    if not manifest.is_file():
        raise SubmissionError(folder, ["submission.toml is missing"])
    try:
        data = tomllib.loads(manifest.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SubmissionError(folder, [f"submission.toml is not valid TOML: {exc}"]) from exc
    problems = []
    for key, kind in REQUIRED.items():
        if key not in data:
            problems.append(f"missing field {key!r}")
        elif not isinstance(data[key], kind) or (kind is str and not data[key].strip()):
            problems.append(f"field {key!r} must be a non-empty {kind.__name__}, got {type(data[key]).__name__}")
    if isinstance(data.get("authors"), list) and (not data["authors"] or not all(
            isinstance(a, str) and a.strip() for a in data["authors"])):
        problems.append("field 'authors' must list at least one name (strings)")
    for key in ("name", "algorithm"):
        if isinstance(data.get(key), str) and data[key].strip() and not SHOWN.fullmatch(data[key].strip()):
            problems.append(f"field {key!r} must be at most 64 letters, digits, spaces and _ . + ( ) -")
    for key in sorted(set(data) - set(REQUIRED) - set(OPTIONAL)):
        problems.append(f"unknown field {key!r}; allowed: {', '.join([*REQUIRED, *OPTIONAL])}")
    has_policy, has_entry = "policy" in data, "entry_point" in data
    if has_policy == has_entry:
        problems.append("give exactly one of 'policy' (exported programs) and 'entry_point' (Python)")
    policies: dict[str, str] = {}
    holds: dict[str, int] = {}
    if has_policy:
        policies, holds, more = _policies(folder, data["policy"])
        problems += more
    entry = data.get("entry_point", "")
    if has_entry:
        problems += _entry_problems(folder, entry)
    if problems:
        raise SubmissionError(folder, problems)
    return Submission(folder, data["name"].strip(), tuple(data["authors"]), data["contact"], data["description"],
                      data["algorithm"], "export" if has_policy else "python", policies, entry, holds)


MAX_HOLD = 100  # env steps per decision a program may declare (10 s on the figure eight, 100 s on the merge)


def _policies(folder: Path, value) -> tuple[dict[str, str], dict[str, int], list[str]]:
    if isinstance(value, str):
        mapping = dict.fromkeys(FAMILIES, value)
    elif isinstance(value, dict):
        mapping = value
    else:
        return {}, {}, [f"field 'policy' must be a file name or a table of family = file, got {type(value).__name__}"]
    problems, holds = [], {}
    for family, name in mapping.items():
        if family not in FAMILIES:
            problems.append(f"policy table: unknown family {family!r}; families: {', '.join(FAMILIES)}")
        elif not isinstance(name, str) or not (folder / name).is_file():
            problems.append(f"policy file {name!r} (family {family}) is missing")
        elif not 1 <= (hold := program_hold(folder / name)) <= MAX_HOLD:
            problems.append(f"policy file {name!r} (family {family}) declares hold = {hold} env steps per decision; "
                            f"it must be 1 to {MAX_HOLD} (pz-train's hold)")
        elif hold > 1:
            holds[family] = hold
    return {f: n for f, n in mapping.items() if f in FAMILIES}, holds, problems


def program_hold(path: Path) -> int:
    """The ``hold`` (env steps per decision) in a ``pz-export`` program's ``meta.json``; 1 when the file
    has none or is not a readable archive (loading it in the sandbox then reports what is wrong). Reads
    the archive's directory and at most 64 KiB of the one entry, never the program."""
    try:
        with zipfile.ZipFile(path) as archive:
            info = next((i for i in archive.infolist() if i.filename.endswith("/extra/meta.json")), None)
            if info is None or info.file_size > 65536:
                return 1
            hold = json.loads(archive.read(info).decode()).get("hold", 1)
    except (OSError, zipfile.BadZipFile, ValueError, AttributeError, RuntimeError, NotImplementedError):
        return 1
    return hold if isinstance(hold, int) and not isinstance(hold, bool) else 1


def _entry_problems(folder: Path, entry: object) -> list[str]:
    if not isinstance(entry, str) or entry.count(":") != 1 or not all(entry.split(":")):
        return [f"entry_point must look like 'module:function', got {entry!r}"]
    module = entry.split(":")[0]
    candidates = [folder / (module.replace(".", "/") + ".py"), folder / module.replace(".", "/") / "__init__.py"]
    if not any(c.is_file() for c in candidates):
        return [f"entry_point module {module!r} has no file {candidates[0].name} in the submission"]
    return []


def stage(folder: str | Path, dest: Path, max_mb: float, max_files: int) -> Path:
    """Copy a submission folder to ``dest`` (which must not exist) for scoring: regular files and
    folders only (no symbolic links, devices or pipes, whose targets could be the scorer's files),
    at most ``max_mb`` MB in ``max_files`` files, readable by the sandbox user. Raises
    :class:`leaderboard.reasons.ScoringError` (``invalid-submission``, ``too-large``)."""
    folder = Path(folder)
    if not folder.is_dir() or folder.is_symlink():
        raise ScoringError("invalid-submission", "the submission is not a folder", str(folder))
    total, files = 0, 0
    dest.mkdir(mode=0o755)
    for root, dirs, names in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        for name in sorted(dirs + names):
            src = Path(root) / name
            info = src.lstat()
            if stat.S_ISLNK(info.st_mode) or not (stat.S_ISDIR(info.st_mode) or stat.S_ISREG(info.st_mode)):
                raise ScoringError("invalid-submission", "the submission holds a symbolic link or a special file "
                              "(only regular files and folders are allowed)", str(src))
            target = dest / rel / name
            if stat.S_ISDIR(info.st_mode):
                if name == "__pycache__":
                    dirs.remove(name)
                    continue
                target.mkdir(mode=0o755)
                continue
            files += 1
            total += info.st_size
            if files > max_files or total > max_mb * 1e6:
                raise ScoringError("too-large", f"the submission is over {max_mb:g} MB or {max_files} files "
                                           "(limits.submission_mb, limits.submission_files)",
                              f"{files} files, {total} bytes so far")
            _copy(src, target)
    return dest


def _copy(src: Path, target: Path) -> None:
    fin = os.open(src, os.O_RDONLY | os.O_NOFOLLOW)
    try:
        fout = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        with os.fdopen(fin, "rb", closefd=False) as a, os.fdopen(fout, "wb") as b:
            shutil.copyfileobj(a, b)
        os.chmod(target, 0o644)  # whatever the umask
    finally:
        os.close(fin)
