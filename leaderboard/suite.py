"""The leaderboard suite: scenarios, splits, seeds, limits and references, from TOML.

Splits: ``dev`` (the 11 seen variants, public dev seeds), ``test`` (the seen variants, held-out seeds
given at scoring time) and ``unseen`` (the 4 unseen variants of Table 7, dev seeds; test seeds when
given). Every entry and reference runs the same (scenario, seed) list, so results pair up.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mixedautonomy_env as ma
from mixedautonomy_env.config import ConfigError, build_config
from mixedautonomy_env.scenarios import config_dir

SPLITS = ("dev", "test", "unseen")
TEST_SEEDS_VAR = "MIXEDAUTONOMY_TEST_SEEDS"
PACKAGE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Limits:
    """What one policy may use (see the suite file's [limits] and leaderboard/README.md)."""

    step_seconds: float = 2.0  # wall time of one call (reset, act)
    episode_seconds: float = 900.0  # wall time of the policy's calls over one episode
    memory_mb: int = 4096  # address space of each of its processes
    startup_seconds: float = 120.0  # wall time of importing and building the policy
    cpu_seconds: float = 1020.0  # CPU time (all threads) of each of its processes in one episode, start-up included
    submission_mb: float = 256.0  # size of the submission folder
    submission_files: int = 2000  # files in it
    processes: int = 64  # processes and threads of the sandbox user
    scratch_mb: int = 256  # the private /tmp (tmpfs), and the largest file it may write

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not value > 0:
                raise ConfigError(f"limits.{name} must be positive, got {value}")


@dataclass(frozen=True)
class Suite:
    version: str
    seen: tuple[str, ...]
    unseen: tuple[str, ...]
    dev_seeds: tuple[int, ...]
    noise: float = 0.01
    limits: Limits = field(default_factory=Limits)
    references: dict[str, str] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)  # scenario id -> env overrides (reduced suites)
    path: str = ""

    def scenarios(self, split: str) -> tuple[str, ...]:
        _check_split(split)
        return self.unseen if split == "unseen" else self.seen

    def seeds(self, split: str, test_seeds: tuple[int, ...] | None = None) -> tuple[int, ...]:
        """The seeds of a split; ``test`` needs ``test_seeds`` (or $MIXEDAUTONOMY_TEST_SEEDS)."""
        _check_split(split)
        held_out = test_seeds or read_test_seeds(None)
        if split == "test":
            if not held_out:
                raise ConfigError("the test split needs held-out seeds: pass --test-seeds FILE or set "
                                  f"{TEST_SEEDS_VAR}")
            return held_out
        if split == "unseen" and held_out:
            return held_out
        return self.dev_seeds

    def reference_dir(self, name: str) -> Path | None:
        """The submission folder of a reference (None for the no-recovery reference)."""
        where = self.references[name]
        if where == "none":
            return None
        path = Path(where)
        for base in (Path(self.path).parent if self.path else None, PACKAGE):
            if base is not None and not path.is_absolute() and (base / path).is_dir():
                return base / path
        return path


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")


def load_suite(path: str | Path | None = None) -> Suite:
    """The suite at ``path`` (default: ``configs/leaderboard/suite.toml``), validated."""
    path = Path(path) if path else config_dir() / "leaderboard" / "suite.toml"
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"suite file {path} does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
    references = data.pop("references", {"none": "none"})
    overrides = data.pop("overrides", {})
    suite = build_config(Suite, {**data, "path": str(path)})
    known = set(ma.list_scenarios())
    for sid in (*suite.seen, *suite.unseen, *overrides):
        if sid not in known:
            raise ConfigError(f"{path}: unknown scenario {sid!r}")
    if "none" not in references:
        raise ConfigError(f"{path}: [references] must name the no-recovery reference: none = \"none\"")
    return Suite(**{**suite.__dict__, "references": dict(references), "overrides": dict(overrides)})


def read_test_seeds(path: str | Path | None) -> tuple[int, ...]:
    """Held-out seeds from a file (whitespace or comma separated) or $MIXEDAUTONOMY_TEST_SEEDS
    (a list like "7,8,9" or a file path)."""
    source = str(path) if path else os.environ.get(TEST_SEEDS_VAR, "")
    if not source:
        return ()
    text = Path(source).read_text() if Path(source).is_file() else source
    try:
        return tuple(int(tok) for tok in text.replace(",", " ").split())
    except ValueError as exc:
        raise ConfigError(f"test seeds must be integers, got {text[:60]!r}") from exc
