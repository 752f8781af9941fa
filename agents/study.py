"""pz-study: rerun the TS2RLA paper's study on our suite and mark each of its claims.

    pz-study [--plan FILE|NAME] [--out DIR] [--workers N] [--ray [ADDRESS]] [--resume] [--dry-run]

A plan (``configs/study/paper.toml``, the full study; ``configs/study/smoke.toml``, a tiny one) fixes
the seen and unseen variants, the algos, training seeds, frames per run, held-out evaluation seeds,
the references and the output folder. The study

1. trains every (algo, seen variant, training seed) with ``pz-train`` (a subprocess each; ``--workers``
   run at once); a run whose folder holds ``checkpoints/final.pt`` is done and never repeated;
2. evaluates every trained checkpoint on its variant and its family's unseen variants, and the
   references (``none``, ``expert``) on every variant, with ``pz-eval`` on the plan's evaluation
   seeds: one JSON-lines file per (system, variant) under ``OUT/eval/<variant>/<system>.jsonl``,
   written atomically and skipped when complete;
3. writes the analogues of the paper's Tables 1 and 4-12 (``OUT/tables/*.md`` and ``.csv``), plots
   (``OUT/plots/``: per-family bars with 95% intervals, learning curves from each run's ``log.csv``)
   and the claims table (``OUT/claims.md`` and ``.csv``): each headline claim of the paper (TS2RLA vs
   its PPO baseline) next to our ppo-attn vs ppo effect with its 95% interval, marked held, not held
   or contradicted, with ppo-attn vs none and vs expert beside it;
4. estimates the plan's CPU time before it starts and prints the CPU time of every subprocess (from
   ``os.wait4``) and the total as it runs; ``OUT/cost.json`` keeps the estimate and what was measured.

Statistics. A system's value on (variant, evaluation seed) is the mean over its checkpoints there (the
training seeds; on an unseen variant, every checkpoint of that algo trained on the family). Systems
pair up by evaluation seed. Per variant: the paired difference, its 95% t-interval and the paired
t-test's p-value. Pooled over variants (Tables 4 and 10, the claims): the mean over variants of the
per-variant differences, its standard error from the per-variant paired variances (Welch-Satterthwaite
degrees of freedom), and the change in percent of the reference's mean over variants. A claim is
*held* when our effect has the paper's sign and its interval excludes 0, *contradicted* when it has the
opposite sign and the interval excludes 0, *not held* when the interval includes 0, *n/a* when there
are too few pairs.

``--ray [auto|HOST:PORT]`` connects to a Ray cluster (``auto`` without one starts a local cluster that
the subprocesses join) and hands its address to every subprocess: each pz-train collects on
``RAY_TRAIN_WORKERS`` Ray workers (its learner stays here), each pz-eval runs its episodes as Ray
tasks; ``--workers`` still bounds the subprocesses at once. The CPU time printed then counts this
machine's processes only, not the cluster's.

``--resume`` continues a study in ``OUT`` (the plan must be the one it started with); without it a
folder that already holds a study is refused. A killed study loses at most what its runs in flight
did since their last checkpoint (every ``checkpoint_every`` batches): their ``pz-train --resume``
continues from it. Such a run's CPU time in ``cost.json`` counts the resumed part only.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from agents import ALGOS
from leaderboard.stats import paired_t
from mixedautonomy_env.families import FAMILIES as FAMILY_REGISTRY
from mixedautonomy_env.scaleout import ScaleOutError

REFERENCES = ("none", "expert")
SYSTEM_ORDER = ALGOS + REFERENCES
FAMILIES = tuple(sorted(FAMILY_REGISTRY))

# Measured on the 2-core development machine (2026-12-15; see the plan files): CPU seconds, the
# fault-free twin, emissions and a checkpoint's forward pass (one torch thread) included.
DEFAULT_TRAIN_FRAMES_PER_S = {"bottleneck": 200.0, "bottleneck_2": 135.0, "figure_eight": 360.0,
                              "figure_eight_2": 265.0, "grid": 280.0, "grid_1": 160.0, "merge": 270.0,
                              "merge_2": 150.0}
DEFAULT_EPISODE_S = {"bottleneck": 2.0, "bottleneck_2": 4.0, "bottleneck_unseen": 2.5, "figure_eight": 0.6,
                     "grid": 0.6, "grid_1": 1.1, "grid_unseen": 0.9, "merge": 0.9}
DEFAULT_TRAIN_STARTUP_S = 6.0  # pz-train: imports, env probe, export, checkpointing
DEFAULT_EVAL_STARTUP_S = 3.5  # pz-eval: imports (torch)
RAY_TRAIN_WORKERS = 1  # Ray actors per pz-train under --ray: one, so that trainings running at once can never
                       # each hold part of what they need on a small cluster and wait for the rest
DEFAULT_TRAIN_EVAL_EPISODES = 5  # pz-train's own final evaluation (agents.config.TrainConfig.eval_episodes)


class PlanError(ValueError):
    """A study plan that cannot run: an unknown key, a wrong type or a value out of range (named)."""


# --------------------------------------------------------------------------------------------- plan


@dataclasses.dataclass(frozen=True)
class CostModel:
    """Assumptions of the CPU-time estimate (tables keyed by scenario id or family, then defaults)."""

    train_frames_per_s: dict[str, float]
    episode_s: dict[str, float]
    train_startup_s: float = DEFAULT_TRAIN_STARTUP_S
    eval_startup_s: float = DEFAULT_EVAL_STARTUP_S

    def lookup(self, table: dict[str, float], defaults: dict[str, float], scenario: str, family: str) -> float:
        for source in (table, defaults):
            for key in (scenario, family, "default"):
                if key in source:
                    return float(source[key])
        return float(next(iter(defaults.values())))

    def frames_per_s(self, scenario: str, family: str) -> float:
        return self.lookup(self.train_frames_per_s, DEFAULT_TRAIN_FRAMES_PER_S, scenario, family)

    def episode(self, scenario: str, family: str) -> float:
        return self.lookup(self.episode_s, DEFAULT_EPISODE_S, scenario, family)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated study plan."""

    path: str
    name: str
    seen: tuple[str, ...]
    unseen: tuple[str, ...]
    algos: tuple[str, ...]
    train_seeds: tuple[int, ...]
    frames: dict[str, int]  # per seen variant
    eval_seeds: tuple[int, ...]
    references: tuple[str, ...]
    output: str
    train_config: dict[str, Any]
    cost: CostModel
    families: dict[str, str]  # scenario id -> family, for every plan variant
    # pz-train applies each family's configs/train/families/<family>.toml (False: --no-family-defaults)
    family_defaults: bool = True

    @property
    def variants(self) -> tuple[str, ...]:
        return self.seen + self.unseen

    def family_train_config(self, family: str) -> dict[str, Any]:
        """The train config of a family's runs: ``train_config`` with its ``[train_config.<family>]``
        table (if any) merged over it."""
        from mixedautonomy_env.config import merge_tables

        base = {k: v for k, v in self.train_config.items() if k not in FAMILIES}
        return merge_tables(base, self.train_config.get(family, {}))

    def family_variants(self, family: str, role: str = "all") -> tuple[str, ...]:
        pool = {"seen": self.seen, "unseen": self.unseen, "all": self.variants}[role]
        return tuple(v for v in pool if self.families[v] == family)

    @property
    def plan_families(self) -> tuple[str, ...]:
        present = set(self.families.values())
        return tuple(f for f in FAMILIES if f in present) + tuple(sorted(present - set(FAMILIES)))

    def fingerprint(self) -> dict[str, Any]:
        """What fixes the study's results (compared on --resume; output and cost assumptions left out)."""
        return {"seen": list(self.seen), "unseen": list(self.unseen), "algos": list(self.algos),
                "train_seeds": list(self.train_seeds), "frames": dict(self.frames),
                "eval_seeds": list(self.eval_seeds), "references": list(self.references),
                "train_config": self.train_config,
                # only when on: studies begun before per-family defaults existed ran without them
                **({"family_defaults": True} if self.family_defaults else {})}


PLAN_KEYS = ("name", "description", "seen", "unseen", "algos", "train_seeds", "frames", "eval_seeds",
             "references", "output", "train_config", "family_defaults", "cost")
REQUIRED_KEYS = ("seen", "unseen", "algos", "train_seeds", "frames", "eval_seeds", "references", "output")
COST_KEYS = ("train_frames_per_s", "episode_s", "train_startup_s", "eval_startup_s")


def resolve_plan_path(plan: str | Path) -> Path:
    """A plan file, or the name of one under ``configs/study/`` (``paper``, ``smoke``)."""
    path = Path(plan)
    if path.is_file():
        return path
    from mixedautonomy_env.scenarios import config_dir

    named = config_dir() / "study" / f"{path.stem if path.suffix == '.toml' else plan}.toml"
    if path.parent == Path(".") and named.is_file():
        return named
    raise PlanError(f"plan {plan}: no such file (nor configs/study/{path.name})")


def load_plan(plan: str | Path) -> Plan:
    """Read and validate a plan TOML; every error names the key."""
    path = resolve_plan_path(plan)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"plan {path}: not valid TOML ({exc})") from exc
    return parse_plan(data, str(path))


def parse_plan(data: dict[str, Any], where: str = "<plan>") -> Plan:
    """Validate a plan's table (see :func:`load_plan`)."""
    import mixedautonomy_env as ma

    def fail(msg: str) -> PlanError:
        return PlanError(f"plan {where}: {msg}")

    for key in data:
        if key not in PLAN_KEYS:
            raise fail(f"unknown key {key!r} (allowed: {', '.join(PLAN_KEYS)})")
    for key in REQUIRED_KEYS:
        if key not in data:
            raise fail(f"missing key {key!r}")
    known = ma.list_scenarios()

    def names(key: str, allowed: Sequence[str], *, empty: bool) -> tuple[str, ...]:
        value = data[key]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise fail(f"{key!r} must be a list of strings, got {value!r}")
        if not value and not empty:
            raise fail(f"{key!r} must not be empty")
        for v in value:
            if v not in allowed:
                raise fail(f"{key!r} names unknown {v!r} (choose from {', '.join(allowed)})")
        if len(set(value)) != len(value):
            raise fail(f"{key!r} lists an entry twice: {value!r}")
        return tuple(value)

    seen = names("seen", known, empty=False)
    unseen = names("unseen", known, empty=True)
    algos = names("algos", ALGOS, empty=False)
    references = names("references", REFERENCES, empty=True)
    if both := sorted(set(seen) & set(unseen)):
        raise fail(f"'seen' and 'unseen' share {', '.join(both)}")
    families = {v: ma.load_scenario(v).family for v in seen + unseen}
    for v in unseen:
        if families[v] not in {families[s] for s in seen}:
            raise fail(f"'unseen' variant {v!r} has no seen variant of its family ({families[v]}) to train on")

    seeds = data["train_seeds"]
    if not isinstance(seeds, list) or not seeds or not all(_is_int(s) and s >= 0 for s in seeds):
        raise fail(f"'train_seeds' must be a non-empty list of non-negative integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise fail(f"'train_seeds' lists a seed twice: {seeds!r}")

    frames = _per_variant(data["frames"], "frames", seen, families, fail, integer=True)
    eval_seeds = _parse_seeds(data["eval_seeds"], fail)
    output = data["output"]
    if not isinstance(output, str) or not output:
        raise fail(f"'output' must be a folder path (a string), got {output!r}")
    name = data.get("name", Path(where).stem)
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise fail(f"{key!r} must be a string, got {data[key]!r}")
    train_config = data.get("train_config", {})
    if not isinstance(train_config, dict):
        raise fail(f"'train_config' must be a table (keys of configs/train/<algo>.toml), got {train_config!r}")
    for where_, table in [("train_config", train_config)] + [
            (f"train_config.{f}", train_config[f]) for f in FAMILIES if f in train_config]:
        if not isinstance(table, dict):
            raise fail(f"'{where_}' must be a table (keys of configs/train/<algo>.toml), got {table!r}")
        if "algo" in table:
            raise fail(f"'{where_}.algo' is not allowed: the plan's 'algos' choose the algo")
        if "frames" in table:
            raise fail(f"'{where_}.frames' is not allowed: use the plan's 'frames'")
    family_defaults = data.get("family_defaults", True)
    if not isinstance(family_defaults, bool):
        raise fail(f"'family_defaults' must be true or false, got {family_defaults!r}")
    cost = _parse_cost(data.get("cost", {}), fail, known)
    return Plan(path=where, name=name, seen=seen, unseen=unseen, algos=algos, train_seeds=tuple(seeds),
                frames=frames, eval_seeds=eval_seeds, references=references, output=output,
                train_config=train_config, cost=cost, families=families, family_defaults=family_defaults)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _per_variant(value: Any, key: str, variants: Sequence[str], families: dict[str, str], fail, *,
                 integer: bool) -> dict[str, int]:
    """An int for every variant, or a table keyed by family or scenario id (the id wins)."""
    ok = _is_int if integer else _is_number
    if ok(value):
        if value <= 0:
            raise fail(f"{key!r} must be > 0, got {value!r}")
        return {v: value for v in variants}
    if not isinstance(value, dict):
        raise fail(f"{key!r} must be a positive integer or a table by family / scenario id, got {value!r}")
    allowed = set(families.values()) | set(variants)
    for k, v in value.items():
        if k not in allowed:
            raise fail(f"'{key}.{k}' names no seen variant or family of the plan (have: {', '.join(sorted(allowed))})")
        if not ok(v) or v <= 0:
            raise fail(f"'{key}.{k}' must be a positive integer, got {v!r}")
    out = {}
    for v in variants:
        if v not in value and families[v] not in value:
            raise fail(f"{key!r} gives no value for {v!r} (add '{key}.{families[v]}' or '{key}.{v}')")
        out[v] = value.get(v, value.get(families[v]))
    return out


def _parse_seeds(value: Any, fail) -> tuple[int, ...]:
    """``"10000-10049"`` (inclusive), ``"10000"`` or a list of non-negative integers."""
    if isinstance(value, str):
        lo, dash, hi = value.partition("-")
        try:
            first, last = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise fail(f"'eval_seeds' must be 'FIRST-LAST' or a list of integers, got {value!r}") from None
        if first < 0 or last < first:
            raise fail(f"'eval_seeds' {value!r} is not a range FIRST-LAST with 0 <= FIRST <= LAST")
        return tuple(range(first, last + 1))
    if not isinstance(value, list) or not value or not all(_is_int(s) and s >= 0 for s in value):
        raise fail(f"'eval_seeds' must be 'FIRST-LAST' or a non-empty list of non-negative integers, got {value!r}")
    if len(set(value)) != len(value):
        raise fail(f"'eval_seeds' lists a seed twice: {value!r}")
    return tuple(value)


def _parse_cost(value: Any, fail, known: Sequence[str]) -> CostModel:
    if not isinstance(value, dict):
        raise fail(f"'cost' must be a table, got {value!r}")
    for k in value:
        if k not in COST_KEYS:
            raise fail(f"unknown key 'cost.{k}' (allowed: {', '.join(COST_KEYS)})")
    tables = {}
    for k in ("train_frames_per_s", "episode_s"):
        v = value.get(k, {})
        if _is_number(v):
            v = {"default": v}
        if not isinstance(v, dict):
            raise fail(f"'cost.{k}' must be a number or a table by family / scenario id, got {v!r}")
        for kk, vv in v.items():
            if kk not in (*FAMILIES, *known, "default"):
                raise fail(f"'cost.{k}.{kk}' names no family or scenario id")
            if not _is_number(vv) or vv <= 0:
                raise fail(f"'cost.{k}.{kk}' must be a positive number, got {vv!r}")
        tables[k] = {kk: float(vv) for kk, vv in v.items()}
    scalars = {}
    for k in ("train_startup_s", "eval_startup_s"):
        if k in value:
            if not _is_number(value[k]) or value[k] < 0:
                raise fail(f"'cost.{k}' must be a non-negative number, got {value[k]!r}")
            scalars[k] = float(value[k])
    return CostModel(**tables, **scalars)


def check_train_config(plan: Plan, path: Path, family: str | None = None) -> None:
    """The plan's train_config (of ``family``'s runs, written to ``path``) must load for every algo
    (pz-train would reject it otherwise)."""
    from agents.config import load_train_config
    from mixedautonomy_env.config import ConfigError

    name = "train_config" if family is None or family not in plan.train_config else f"train_config.{family}"
    for algo in plan.algos:
        try:
            load_train_config(algo, path, family=family if plan.family_defaults else None)
        except ConfigError as exc:
            raise PlanError(f"plan {plan.path}: '{name}' is not a valid pz-train config: {exc}") from exc


def toml_dumps(table: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer for plain tables (strings, numbers, booleans, lists of them, sub-tables)."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    lines = [f"{k} = {scalar(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            lines += ["", f"[{name}]", toml_dumps(v, name).rstrip("\n")]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------- work


@dataclasses.dataclass(frozen=True)
class TrainRun:
    algo: str
    variant: str
    seed: int

    @property
    def system(self) -> str:
        return f"{self.algo}__{self.variant}__s{self.seed}"


@dataclasses.dataclass
class Task:
    """One unit of work: one or more subprocess commands, then ``finish`` (e.g. splitting records)."""

    name: str
    kind: str  # "train" or "eval"
    commands: list[list[str]]
    log: Path
    estimate_s: float
    family: str
    frames: int = 0
    episodes: int = 0
    run: TrainRun | None = None
    finish: Callable[[], None] | None = None
    prepare: Callable[[], None] | None = None


@dataclasses.dataclass
class Outcome:
    task: Task
    rc: int
    cpu_s: float
    wall_s: float
    error: str = ""


def contiguous(seeds: Sequence[int]) -> list[tuple[int, int]]:
    """(first seed, count) blocks of consecutive seeds, in order."""
    blocks: list[list[int]] = []
    for s in seeds:
        if blocks and s == blocks[-1][0] + blocks[-1][1]:
            blocks[-1][1] += 1
        else:
            blocks.append([s, 1])
    return [(a, n) for a, n in blocks]


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def child_env() -> dict[str, str]:
    """The subprocesses' environment: one BLAS/OpenMP thread each (a 2-thread torch forward pass on a
    busy 2-core machine is ~20x slower than a 1-thread one: 22 vs 1.1 ms per step on bottleneck_1)."""
    env = dict(os.environ)
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env.setdefault(k, "1")
    return env


class Study:
    """A plan's study in an output folder."""

    def __init__(self, plan: Plan, out: Path, workers: int = 1, echo: Callable[[str], None] = print,
                 ray: str | None = None) -> None:
        self.plan, self.out, self.workers, self.echo = plan, out, workers, echo
        self.ray = ray  # a Ray GCS address (HOST:PORT) passed on to every pz-train and pz-eval
        self.runs_dir, self.eval_dir = out / "runs", out / "eval"
        self.logs_dir, self.tmp_dir = out / "logs", out / "eval" / ".tmp"
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self.outcomes: list[Outcome] = []
        self.skipped: list[str] = []

    # ---- layout
    def train_runs(self) -> list[TrainRun]:
        return [TrainRun(a, v, s) for v in self.plan.seen for a in self.plan.algos for s in self.plan.train_seeds]

    def run_dir(self, run: TrainRun) -> Path:
        return self.runs_dir / run.system

    def checkpoint(self, run: TrainRun) -> Path:
        return self.run_dir(run) / "checkpoints" / "final.pt"

    def eval_targets(self, run: TrainRun) -> tuple[str, ...]:
        """A checkpoint's variants: its own and its family's unseen ones."""
        return (run.variant, *self.plan.family_variants(self.plan.families[run.variant], "unseen"))

    def eval_file(self, system: str, variant: str) -> Path:
        return self.eval_dir / variant / f"{system}.jsonl"

    def eval_done(self, system: str, variant: str, checkpoint: Path | None = None) -> bool:
        """Complete: every planned seed once, this variant only, and (with ``checkpoint``) the checkpoint
        exists. A retrained run deletes its evaluation files first (:meth:`train_task`), so a file never
        scores an older checkpoint; file times are not compared, as a fresh clone sets them all anew."""
        path = self.eval_file(system, variant)
        if not path.is_file():
            return False
        try:
            records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        except (OSError, json.JSONDecodeError):
            return False
        if sorted(r.get("seed") for r in records) != sorted(self.plan.eval_seeds):
            return False
        if any(r.get("scenario") != variant for r in records):
            return False
        return checkpoint is None or checkpoint.is_file()

    # ---- tasks
    def train_task(self, run: TrainRun) -> Task:
        p = self.plan
        frames = p.frames[run.variant]
        cmd = [sys.executable, "-m", "agents.train", "--algo", run.algo, "--scenario", run.variant,
               "--frames", str(frames), "--seed", str(run.seed), "--out", str(self.run_dir(run)), "--quiet", "--resume"]
        config = self.train_config_path(p.families[run.variant])
        if config is not None:
            cmd += ["--config", str(config)]
        if not p.family_defaults:
            cmd.append("--no-family-defaults")
        if self.ray is not None:
            cmd += ["--ray", self.ray, "--workers", str(RAY_TRAIN_WORKERS)]
        fam = p.families[run.variant]
        own_eval = int(p.family_train_config(fam).get("eval_episodes", DEFAULT_TRAIN_EVAL_EPISODES))
        est = (p.cost.train_startup_s + frames / p.cost.frames_per_s(run.variant, fam)
               + own_eval * p.cost.episode(run.variant, fam))

        def prepare() -> None:  # a run killed half-way continues from its last checkpoint (--resume), unscored
            if self.run_dir(run).exists() and not (self.run_dir(run) / "checkpoints" / "last.pt").is_file():
                shutil.rmtree(self.run_dir(run))
            for variant in self.eval_targets(run):
                self.eval_file(run.system, variant).unlink(missing_ok=True)

        def finish() -> None:
            if not self.checkpoint(run).is_file():
                raise RuntimeError(f"pz-train left no {self.checkpoint(run)}")

        return Task(f"train {run.variant} {run.algo} seed {run.seed}", "train", [cmd],
                    self.logs_dir / f"train__{run.system}.log", est, fam, frames=frames, run=run, prepare=prepare,
                    finish=finish)

    def eval_task(self, system: str, variants: Sequence[str], checkpoint: Path | None, algo: str) -> Task:
        """One pz-eval process per block of consecutive seeds over ``variants``; records split per variant."""
        p = self.plan
        name = f"{system}@{'+'.join(variants)}"
        tmp_files, cmds = [], []
        for i, (first, count) in enumerate(contiguous(p.eval_seeds)):
            tmp = self.tmp_dir / f"{system}__{'+'.join(variants)}__{i}.jsonl"
            head = [str(checkpoint), "--algo", algo] if checkpoint is not None else ["--algo", algo]
            cmds.append([sys.executable, "-m", "agents.evaluate", *head, "--scenario", *variants,
                         "--episodes", str(count), "--seed", str(first), "--out", str(tmp),
                         *(["--ray", self.ray] if self.ray is not None else [])])
            tmp_files.append(tmp)
        fam = p.families[variants[0]]
        episodes = len(variants) * len(p.eval_seeds)
        est = len(cmds) * p.cost.eval_startup_s + sum(len(p.eval_seeds) * p.cost.episode(v, fam) for v in variants)

        def prepare() -> None:
            for t in tmp_files:
                t.unlink(missing_ok=True)

        def finish() -> None:
            from agents.compare import load_records

            records = [r for t in tmp_files for r in load_records(t)]
            for v in variants:
                rows = [r for r in records if r.get("scenario") == v]
                if sorted(r["seed"] for r in rows) != sorted(p.eval_seeds):
                    raise RuntimeError(f"pz-eval gave {len(rows)} records for {v}, expected {len(p.eval_seeds)}")
                atomic_write(self.eval_file(system, v), "".join(json.dumps({**r, "system": system}) + "\n"
                                                               for r in rows))
            for t in tmp_files:
                t.unlink(missing_ok=True)

        return Task(f"eval {name}", "eval", cmds, self.logs_dir / f"eval__{system}__{'+'.join(variants)}.log", est,
                    fam, episodes=episodes, finish=finish, prepare=prepare)

    def checkpoint_eval_task(self, run: TrainRun) -> Task | None:
        ckpt = self.checkpoint(run)
        todo = [v for v in self.eval_targets(run) if not self.eval_done(run.system, v, ckpt)]
        return self.eval_task(run.system, todo, ckpt, run.algo) if todo else None

    def reference_tasks(self) -> list[Task]:
        tasks = []
        for ref in self.plan.references:
            for fam in self.plan.plan_families:
                todo = [v for v in self.plan.family_variants(fam) if not self.eval_done(ref, v)]
                if todo:
                    tasks.append(self.eval_task(ref, todo, None, ref))
        return tasks

    # ---- cost
    def estimate(self, remaining: bool = False) -> dict[str, Any]:
        """CPU seconds of the plan (or what is left of it in ``out``), with the assumptions."""
        p = self.plan
        runs = self.train_runs()
        todo_runs = [r for r in runs if not (remaining and self.checkpoint(r).is_file())]
        train = [self.train_task(r) for r in todo_runs]
        evals = []
        for r in runs:
            variants = [v for v in self.eval_targets(r)
                        if not (remaining and self.eval_done(r.system, v, self.checkpoint(r)))]
            if variants:
                evals.append(self.eval_task(r.system, variants, self.checkpoint(r), r.algo))
        evals += self.reference_tasks() if remaining else [
            self.eval_task(ref, p.family_variants(f), None, ref) for ref in p.references for f in p.plan_families]
        train_s, eval_s = sum(t.estimate_s for t in train), sum(t.estimate_s for t in evals)
        return {
            "training_runs": len(train), "training_frames": sum(t.frames for t in train),
            "eval_calls": sum(len(t.commands) for t in evals), "eval_episodes": sum(t.episodes for t in evals),
            "train_cpu_s": train_s, "eval_cpu_s": eval_s, "total_cpu_s": train_s + eval_s,
            "assumptions": {
                "train_frames_per_cpu_s": {v: p.cost.frames_per_s(v, p.families[v]) for v in p.seen},
                "eval_cpu_s_per_episode": {v: p.cost.episode(v, p.families[v]) for v in p.variants},
                "train_startup_s": p.cost.train_startup_s, "eval_startup_s": p.cost.eval_startup_s,
                "train_own_eval_episodes": int(p.train_config.get("eval_episodes", DEFAULT_TRAIN_EVAL_EPISODES)),
            },
        }

    def describe_estimate(self, est: dict[str, Any], label: str) -> str:
        a = est["assumptions"]
        wall = est["total_cpu_s"] / max(1, min(self.workers, os.cpu_count() or 1))
        fps = ", ".join(f"{k} {v:g}" for k, v in a["train_frames_per_cpu_s"].items())
        eps = ", ".join(f"{k} {v:g}" for k, v in a["eval_cpu_s_per_episode"].items())
        return (f"{label}: training {est['training_runs']} runs, {est['training_frames']:,} frames, "
                f"~{_hours(est['train_cpu_s'])} CPU; evaluation {est['eval_episodes']:,} episodes in "
                f"{est['eval_calls']} pz-eval calls, ~{_hours(est['eval_cpu_s'])} CPU; total "
                f"~{_hours(est['total_cpu_s'])} CPU, about {_hours(wall)} wall with --workers {self.workers}\n"
                f"  assumptions: training frames per CPU-s: {fps}\n"
                f"  CPU-s per evaluation episode (twin, emissions and policy included): {eps}\n"
                f"  start-up {a['train_startup_s']:g} CPU-s per pz-train (plus its own {a['train_own_eval_episodes']} "
                f"evaluation episodes), {a['eval_startup_s']:g} per pz-eval call")

    def train_config_path(self, family: str) -> Path | None:
        """The --config file of a family's pz-train runs: ``train_config.toml``, or
        ``train_config__<family>.toml`` where the plan has a ``[train_config.<family>]`` table; None
        when the plan sets nothing."""
        if family in self.plan.train_config:
            return self.out / f"train_config__{family}.toml"
        return self.out / "train_config.toml" if self.plan.family_train_config(family) else None

    # ---- running
    def prepare_out(self, resume: bool) -> None:
        marker = self.out / "study.json"
        record = {"plan": self.plan.fingerprint(), "plan_file": self.plan.path, "name": self.plan.name}
        if marker.is_file():
            if not resume:
                raise PlanError(f"{self.out} already holds a study ({marker}): pass --resume to continue it, or "
                                "choose another --out")
            old = json.loads(marker.read_text()).get("plan", {})
            new = json.loads(json.dumps(record["plan"]))
            differ = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            if differ:
                raise PlanError(f"--resume: the plan differs from the one {self.out} was started with in "
                                f"{', '.join(repr(k) for k in differ)}; use another --out for a new study")
        elif self.out.exists() and any(self.out.iterdir()) and not resume:
            raise PlanError(f"{self.out} is not empty and holds no study: choose another --out")
        configs = {f: self.train_config_path(f) for f in self.plan.plan_families}
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:  # checked before anything is written
            for family, path in configs.items():
                if path is not None:
                    probe = Path(tmp) / path.name
                    probe.write_text(toml_dumps(self.plan.family_train_config(family)))
                    check_train_config(self.plan, probe, family)
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write(marker, json.dumps(record, indent=2) + "\n")
        for family, path in configs.items():
            if path is not None:
                atomic_write(path, toml_dumps(self.plan.family_train_config(family)))
        for d in (self.runs_dir, self.eval_dir, self.logs_dir, self.tmp_dir):
            d.mkdir(parents=True, exist_ok=True)

    def _execute(self, task: Task) -> Outcome:
        """Run a task's commands in turn (this thread blocks on each); CPU from os.wait4."""
        cpu = 0.0
        start = time.perf_counter()
        try:
            if task.prepare is not None:
                task.prepare()
            task.log.parent.mkdir(parents=True, exist_ok=True)
            with task.log.open("a") as log:  # a resumed task's log follows its earlier attempt's
                for cmd in task.commands:
                    log.write("$ " + " ".join(cmd) + "\n")
                    log.flush()
                    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=child_env(),
                                            start_new_session=True)
                    with self._lock:
                        self._procs.add(proc)
                    try:
                        _, status, usage = os.wait4(proc.pid, 0)
                    finally:
                        with self._lock:
                            self._procs.discard(proc)
                    proc.returncode = rc = os.waitstatus_to_exitcode(status)
                    cpu += usage.ru_utime + usage.ru_stime
                    if rc != 0:
                        return Outcome(task, rc, cpu, time.perf_counter() - start, f"exit status {rc}")
            if task.finish is not None:
                task.finish()
        except Exception as exc:  # a failed task is reported; the others go on
            return Outcome(task, -1, cpu, time.perf_counter() - start, f"{type(exc).__name__}: {exc}")
        return Outcome(task, 0, cpu, time.perf_counter() - start)

    def stop(self) -> None:
        """Terminate the subprocesses this study started (each its own process group)."""
        with self._lock:
            procs = list(self._procs)
        for proc in procs:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, 15)

    def run(self, resume: bool = False, references_only: bool = False) -> int:
        """Train and evaluate what is not done yet, then write tables, plots, claims and cost.json.

        ``references_only``: evaluate the references only (no training), e.g. while training defaults
        are still being settled; a later ``--resume`` keeps their files."""
        self.prepare_out(resume)
        start_wall, start_usage = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        full = self.estimate()
        left = self.estimate(remaining=True)
        self.echo(f"pz-study: plan {self.plan.path} -> {self.out}")
        self.echo(self.describe_estimate(full, "estimate of the whole plan"))
        if resume and left["total_cpu_s"] < full["total_cpu_s"]:
            self.echo(f"left to do: {left['training_runs']} training runs, {left['eval_episodes']:,} evaluation "
                      f"episodes, {_hours(left['total_cpu_s'])} CPU")
        cost = self._load_cost()
        cost["estimate"] = full
        invocation = {"started": time.strftime("%Y-%m-%dT%H:%M:%S"), "workers": self.workers, "tasks": [],
                      "skipped": [], "estimate_left_cpu_s": left["total_cpu_s"]}
        cost.setdefault("invocations", []).append(invocation)

        queue: deque[Task] = deque()
        for run in () if references_only else self.train_runs():
            if self.checkpoint(run).is_file():
                self.skipped.append(f"train {run.variant} {run.algo} seed {run.seed}")
                self.echo(f"[skip] train {run.variant} {run.algo} seed {run.seed}: {self.checkpoint(run)} exists")
                if (t := self.checkpoint_eval_task(run)) is not None:
                    queue.append(t)
            else:
                queue.append(self.train_task(run))
        # cheapest first: a study that spans several sessions finishes whole runs (trained and scored)
        # early, and each lands in --out as it finishes
        queue = deque(sorted(queue, key=lambda t: (t.kind != "train", t.estimate_s)))
        queue.extend(self.reference_tasks())
        invocation["skipped"] = list(self.skipped)
        total = len(queue)
        done_n, failures = 0, []
        pool = ThreadPoolExecutor(max_workers=self.workers)
        running: dict[Future, Task] = {}
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    task = queue.popleft()
                    self.echo(f"[start] {task.name} (estimate {task.estimate_s:.0f} CPU-s)")
                    running[pool.submit(self._execute, task)] = task
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    task = running.pop(fut)
                    out = fut.result()
                    done_n += 1
                    self.outcomes.append(out)
                    used = _cpu(resource.getrusage(resource.RUSAGE_CHILDREN)) - _cpu(start_usage)
                    status = "done" if out.rc == 0 else f"FAILED ({out.error}; log {task.log})"
                    self.echo(f"[{done_n}/{total}] {task.name} {status}: {out.cpu_s:.1f} CPU-s, wall {out.wall_s:.1f} s"
                              f" (estimate {task.estimate_s:.0f}); study CPU so far {used:.1f} s")
                    invocation["tasks"].append({"name": task.name, "kind": task.kind, "family": task.family,
                                                "frames": task.frames, "episodes": task.episodes, "rc": out.rc,
                                                "cpu_s": out.cpu_s, "wall_s": out.wall_s,
                                                "estimate_s": task.estimate_s, "error": out.error})
                    if out.rc != 0:
                        failures.append(out)
                        self.echo(_tail(task.log))
                    elif task.kind == "train" and task.run is not None and (
                            t := self.checkpoint_eval_task(task.run)) is not None:
                        queue.appendleft(t)
                        total += 1
                    self._finish_cost(cost, invocation, start_wall, start_usage)
        except KeyboardInterrupt:
            self.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            self._finish_cost(cost, invocation, start_wall, start_usage)
            self.echo("pz-study: interrupted; what finished is kept: rerun with --resume to continue")
            return 130
        pool.shutdown(wait=True)
        self.echo("writing tables, plots and the claims table ...")
        report = write_report(self.plan, self.out)
        self._finish_cost(cost, invocation, start_wall, start_usage)
        self.echo(f"claims: {self.out / 'claims.md'}")
        self.echo(report)
        self.echo(f"CPU time: this invocation {_hours(invocation['cpu_s'])} (wall {_hours(invocation['wall_s'])}), "
                  f"the study so far {_hours(cost['total_cpu_s'])}; estimate was {_hours(full['total_cpu_s'])} "
                  f"-> {self.out / 'cost.json'}")
        if failures:
            self.echo(f"pz-study: {len(failures)} task(s) failed: " + "; ".join(f.task.name for f in failures))
            return 1
        return 0

    def _load_cost(self) -> dict[str, Any]:
        path = self.out / "cost.json"
        if path.is_file():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
        return {}

    def _finish_cost(self, cost: dict, invocation: dict, start_wall: float, start_usage) -> None:
        invocation["cpu_s"] = (_cpu(resource.getrusage(resource.RUSAGE_CHILDREN)) - _cpu(start_usage)
                               + _cpu(resource.getrusage(resource.RUSAGE_SELF)))
        invocation["wall_s"] = time.perf_counter() - start_wall
        invocation["children_cpu_s"] = sum(t["cpu_s"] for t in invocation["tasks"])
        cost["total_cpu_s"] = sum(i.get("cpu_s", 0.0) for i in cost["invocations"])
        cost["total_wall_s"] = sum(i.get("wall_s", 0.0) for i in cost["invocations"])
        cost["measured"] = _measured_rates(cost["invocations"])
        atomic_write(self.out / "cost.json", json.dumps(cost, indent=2) + "\n")


def _cpu(usage) -> float:
    return usage.ru_utime + usage.ru_stime


def _hours(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return ""
    return "\n".join("    | " + line for line in lines)


def _measured_rates(invocations: list[dict]) -> dict[str, Any]:
    """Per family, from finished tasks (start-up included): training frames per CPU-s, CPU-s per episode."""
    train: dict[str, list[float]] = {}
    evals: dict[str, list[float]] = {}
    for inv in invocations:
        for t in inv.get("tasks", []):
            if t["rc"] != 0:
                continue
            if t["kind"] == "train" and t["cpu_s"] > 0:
                train.setdefault(t["family"], [0.0, 0.0])
                train[t["family"]][0] += t["frames"]
                train[t["family"]][1] += t["cpu_s"]
            elif t["kind"] == "eval" and t["episodes"]:
                evals.setdefault(t["family"], [0.0, 0.0])
                evals[t["family"]][0] += t["episodes"]
                evals[t["family"]][1] += t["cpu_s"]
    return {"train_frames_per_cpu_s": {f: a / b for f, (a, b) in train.items() if b},
            "eval_cpu_s_per_episode": {f: b / a for f, (a, b) in evals.items() if a},
            "note": "whole subprocesses: start-up (and pz-train's own final evaluation) included"}


# ------------------------------------------------------------------------------------------ results


def load_results(plan: Plan, out: Path) -> dict[tuple[str, str], dict[int, dict[str, float]]]:
    """(system, variant) -> evaluation seed -> metric -> value, systems being the plan's algos (the mean
    over their checkpoints that apply to the variant) and references."""
    from agents.compare import load_records

    def read(system: str, variant: str) -> list[dict]:
        path = out / "eval" / variant / f"{system}.jsonl"
        return load_records(path) if path.is_file() else []

    results: dict[tuple[str, str], dict[int, dict[str, float]]] = {}
    for variant in plan.variants:
        fam = plan.families[variant]
        sources = (variant,) if variant in plan.seen else plan.family_variants(fam, "seen")
        for algo in plan.algos:
            per_ckpt = [read(f"{algo}__{src}__s{seed}", variant) for src in sources for seed in plan.train_seeds]
            merged = _mean_records([r for rs in per_ckpt for r in rs])
            if merged:
                results[(algo, variant)] = merged
        for ref in plan.references:
            if merged := _mean_records(read(ref, variant)):
                results[(ref, variant)] = merged
    return results


def _mean_records(records: Iterable[dict]) -> dict[int, dict[str, float]]:
    """seed -> metric -> mean over the records of that seed (None/NaN left out; NaN if none defined)."""
    from mixedautonomy_env.metrics import METRICS

    by_seed: dict[int, list[dict]] = {}
    for r in records:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    out = {}
    for seed, rows in sorted(by_seed.items()):
        out[seed] = {}
        for m in METRICS:
            vals = [float(r[m]) for r in rows if isinstance(r.get(m), int | float) and math.isfinite(r[m])]
            out[seed][m] = float(np.mean(vals)) if vals else math.nan
    return out


@dataclasses.dataclass
class Stat:
    """A paired comparison: means of A and B, their difference with its 95% interval and p-value."""

    n: int = 0
    mean_a: float = math.nan
    mean_b: float = math.nan
    diff: float = math.nan
    lo: float = math.nan
    hi: float = math.nan
    p: float = math.nan
    sd: float = math.nan
    t: float = math.nan

    @property
    def change_pct(self) -> float:
        return _pct(self.diff, self.mean_b)

    @property
    def change_lo(self) -> float:
        return _pct(self.lo, self.mean_b)

    @property
    def change_hi(self) -> float:
        return _pct(self.hi, self.mean_b)


def _pct(x: float, ref: float) -> float:
    return 100.0 * x / abs(ref) if math.isfinite(ref) and ref != 0 and math.isfinite(x) else math.nan


def paired_arrays(a: dict[int, dict[str, float]] | None, b: dict[int, dict[str, float]] | None,
                  metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Values of ``metric`` on the seeds both systems have, defined in both."""
    if not a or not b:
        return np.zeros(0), np.zeros(0)
    seeds = [s for s in a if s in b and math.isfinite(a[s][metric]) and math.isfinite(b[s][metric])]
    return np.array([a[s][metric] for s in seeds]), np.array([b[s][metric] for s in seeds])


def paired_stat(x: np.ndarray, y: np.ndarray) -> Stat:
    """Paired difference x - y: 95% t-interval and paired t-test (:func:`leaderboard.stats.paired_t`:
    p 1 where every difference is 0, 0 where every difference is the same non-zero value)."""
    n = len(x)
    if n == 0:
        return Stat()
    pt = paired_t(x, y)
    st = Stat(n=n, mean_a=float(x.mean()), mean_b=float(y.mean()), diff=pt.diff)
    if n >= 2:
        st.sd, st.lo, st.hi, st.p = pt.sd, pt.lo, pt.hi, pt.p
        st.t = pt.t if pt.sd > 0 else math.nan
    return st


def pooled_stat(strata: Sequence[tuple[np.ndarray, np.ndarray]]) -> Stat:
    """Mean over strata (variants) of the paired differences; SE from the per-stratum paired variances,
    Welch-Satterthwaite degrees of freedom; means are the means over strata of each system's means."""
    from scipy import stats

    strata = [(x, y) for x, y in strata if len(x)]
    if not strata:
        return Stat()
    if any(len(x) >= 2 for x, _ in strata):  # a stratum with one pair has no variance: left out
        strata = [(x, y) for x, y in strata if len(x) >= 2]
    k = len(strata)
    diffs = [float((x - y).mean()) for x, y in strata]
    st = Stat(n=sum(len(x) for x, _ in strata), mean_a=float(np.mean([x.mean() for x, _ in strata])),
              mean_b=float(np.mean([y.mean() for _, y in strata])), diff=float(np.mean(diffs)))
    if any(len(x) < 2 for x, _ in strata):
        return st
    var = [float((x - y).var(ddof=1)) / len(x) for x, y in strata]
    total = sum(var)
    if total > 0:
        se = math.sqrt(total) / k
        df = total ** 2 / sum(v ** 2 / (len(x) - 1) for v, (x, _) in zip(var, strata))
        half = float(stats.t.ppf(0.975, df) * se)
        st.t = st.diff / se
        st.p = float(2 * stats.t.sf(abs(st.t), df))
        st.sd = math.sqrt(total * k)  # not used in the tables: per-variant SDs differ
    else:
        half, st.p = 0.0, 1.0 if st.diff == 0 else 0.0
    st.lo, st.hi = st.diff - half, st.diff + half
    return st


def verdict(sign: int, st: Stat) -> str:
    """held / not held / contradicted (or n/a) of an effect claimed with ``sign`` (+1 up, -1 down)."""
    if st.n == 0 or not (math.isfinite(st.lo) and math.isfinite(st.hi)):
        return "n/a"
    if st.lo > 0 or st.hi < 0:
        return "held" if (st.diff > 0) == (sign > 0) else "contradicted"
    return "not held"


# ------------------------------------------------------------------------------------------- tables

SEEN_METRICS = ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "ttr_s", "nsr",
                "inflow_vph", "outflow_vph")
UNSEEN_METRICS = ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "inflow_vph", "outflow_vph")
LABELS = {"crashes": "crashes", "episode_return": "average return (AR)", "mean_speed_kmh": "mean speed km/h (AS)",
          "throughput_efficiency": "throughput efficiency (TE)", "ttr_s": "TTR s", "nsr": "NSR",
          "inflow_vph": "inflow veh/h (IF)", "outflow_vph": "outflow veh/h (OF, throughput)",
          "co2_g_per_km": "CO2 g/km", "fuel_ml_per_km": "fuel ml/km", "speed_cv": "speed CV",
          "unrecovered": "unrecovered windows", "window_s": "s in windows"}


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    source: str
    metric: str
    role: str  # "seen" or "unseen"
    paper: float | tuple[float, float] | None  # % change TS2RLA vs PPO (a range: per-variant extremes)
    sign: int
    headline: bool = True
    note: str = ""


CLAIMS = (
    Claim("rq1_crashes", "crashes on the seen variants", "Table 4", "crashes", "seen", -86.74, -1),
    Claim("rq1_speed", "mean speed on the seen variants", "Table 4", "mean_speed_kmh", "seen", 71.00, +1),
    Claim("rq1_ttr", "time to recovery on the seen variants", "Table 4", "ttr_s", "seen", -27.85, -1,
          note="Table 4's own means (797.36 vs 967.75 s) give -17.6%"),
    Claim("rq1_te", "throughput efficiency on the seen variants", "Table 4", "throughput_efficiency", "seen",
          -11.48, -1, note="TE is None on the closed figure eight (left out)"),
    Claim("rq2_crashes", "crashes on the unseen variants", "Table 10", "crashes", "unseen", -93.8, -1),
    Claim("rq2_throughput", "throughput (outflow) on the unseen variants", "Table 10", "outflow_vph", "unseen",
          55.9, +1, note="Table 8's inflows differ by exactly 1000-1500 veh/h between systems"),
    Claim("rq3_co2", "CO2 per km on the seen variants", "Table 12", "co2_g_per_km", "seen", (-39.26, -21.12), -1),
    Claim("rq1_return", "average return on the seen variants", "Table 4", "episode_return", "seen", 37.32, +1,
          headline=False, note="returns include our crash and twin-gap terms"),
    Claim("rq1_nsr", "successful recoveries on the seen variants", "Table 5", "nsr", "seen", (9.64, 315.79), +1,
          headline=False),
    Claim("rq2_speed", "mean speed on the unseen variants", "Table 10", "mean_speed_kmh", "unseen", 106.6, +1,
          headline=False),
    Claim("rq2_return", "average return on the unseen variants", "Table 10", "episode_return", "unseen", 27.3, +1,
          headline=False),
    Claim("rq3_fuel", "fuel per km on the seen variants", "Table 12", "fuel_ml_per_km", "seen", (-48.17, -30.54), -1,
          headline=False),
    Claim("rq3_flow", "flow (inflow, eq. 15's equity) on the seen variants", "Table 12", "inflow_vph", "seen",
          (39.00, 98.78), +1, headline=False, note="Table 6's inflows differ by exactly 1000 veh/h between systems"),
    Claim("rq3_speed_cv", "speed variation (CV) on the seen variants", "Figure 10", "speed_cv", "seen", None, -1,
          headline=False, note="the paper gives bars only: lower for TS2RLA on most variants"),
)


class Report:
    """Everything the tables, plots and claims read: per-(system, variant) results and comparisons."""

    def __init__(self, plan: Plan, out: Path) -> None:
        self.plan, self.out = plan, out
        self.results = load_results(plan, out)
        present = {s for s, _ in self.results}
        self.systems = tuple(s for s in SYSTEM_ORDER if s in present and (s in plan.algos or s in plan.references))
        subject = next((a for a in ALGOS if a in plan.algos), plan.algos[0])
        self.subject = subject
        self.comparisons = tuple((subject, s) for s in (*[a for a in plan.algos if a != subject], *plan.references))

    def mean(self, system: str, variant: str, metric: str) -> tuple[float, float, int]:
        """(mean, 95% half-width, n) of one system on one variant over evaluation seeds."""
        from scipy import stats

        rows = self.results.get((system, variant), {})
        v = np.array([r[metric] for r in rows.values() if math.isfinite(r[metric])])
        if not len(v):
            return math.nan, math.nan, 0
        half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
        return float(v.mean()), half, len(v)

    def pair(self, a: str, b: str, variant: str, metric: str) -> Stat:
        return paired_stat(*paired_arrays(self.results.get((a, variant)), self.results.get((b, variant)), metric))

    def pooled(self, a: str, b: str, variants: Sequence[str], metric: str) -> Stat:
        return pooled_stat([paired_arrays(self.results.get((a, v)), self.results.get((b, v)), metric)
                            for v in variants])

    def pooled_mean(self, system: str, variants: Sequence[str], metric: str) -> float:
        means = [self.mean(system, v, metric)[0] for v in variants]
        means = [m for m in means if math.isfinite(m)]
        return float(np.mean(means)) if means else math.nan


def _f(x: float, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def _fd(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:+.3g}"


def _fp(p: float) -> str:
    return "-" if not math.isfinite(p) else f"{p:.2g}"


def _ci(st: Stat) -> str:
    if st.n == 0:
        return "-"
    if not math.isfinite(st.lo):
        return f"{_fd(st.diff)} [n={st.n}]"
    return f"{_fd(st.diff)} [{_fd(st.lo)}, {_fd(st.hi)}]"


def _ci_pct(st: Stat) -> str:
    if not math.isfinite(st.change_pct):
        return "-"
    if not math.isfinite(st.change_lo):
        return f"{st.change_pct:+.1f}%"
    return f"{st.change_pct:+.1f}% [{st.change_lo:+.1f}, {st.change_hi:+.1f}]"


class Table:
    """A table written as Markdown (display strings) and CSV (numbers)."""

    def __init__(self, name: str, title: str, note: str = "") -> None:
        self.name, self.title, self.note = name, title, note
        self.md_columns: list[str] = []
        self.md_rows: list[list[str]] = []
        self.csv_rows: list[dict[str, Any]] = []

    def add(self, md: dict[str, str], data: dict[str, Any]) -> None:
        for k in md:
            if k not in self.md_columns:
                self.md_columns.append(k)
        self.md_rows.append([md.get(k, "") for k in self.md_columns])
        self.csv_rows.append(data)

    def markdown(self) -> str:
        lines = [f"## {self.title}", ""]
        if self.note:
            lines += [self.note, ""]
        if not self.md_rows:
            return "\n".join(lines + ["(no results yet)", ""])
        width = len(self.md_columns)
        lines.append("| " + " | ".join(self.md_columns) + " |")
        lines.append("|" + "---|" * width)
        for row in self.md_rows:
            lines.append("| " + " | ".join(row + [""] * (width - len(row))) + " |")
        return "\n".join(lines) + "\n"

    def write(self, folder: Path) -> None:
        atomic_write(folder / f"{self.name}.md", self.markdown())
        columns: list[str] = []
        for row in self.csv_rows:
            columns += [k for k in row if k not in columns]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns or ["empty"])
        writer.writeheader()
        for row in self.csv_rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})
        atomic_write(folder / f"{self.name}.csv", buf.getvalue())


def _csv_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return v


def _stat_fields(prefix: str, st: Stat) -> dict[str, Any]:
    return {f"{prefix}_n": st.n, f"{prefix}_diff": st.diff, f"{prefix}_lo": st.lo, f"{prefix}_hi": st.hi,
            f"{prefix}_p": st.p, f"{prefix}_change_pct": st.change_pct}


def comparison_table(rep: Report, name: str, title: str, variants: Sequence[str], metrics: Sequence[str],
                     note: str = "", pooled: bool = False) -> Table:
    """Rows (variant, metric) - or (metric) pooled over ``variants`` - with each system's mean and the
    subject's paired differences against the others."""
    table = Table(name, title, note)
    groups = [("mean over " + ", ".join(variants), list(variants))] if pooled else [(v, [v]) for v in variants]
    for label, vs in groups:
        for m in metrics:
            md = {"variants" if pooled else "variant": label if not pooled else f"{len(vs)} variants",
                  "metric": LABELS.get(m, m)}
            data: dict[str, Any] = {"variants" if pooled else "variant": ";".join(vs), "metric": m}
            for s in rep.systems:
                mean = rep.pooled_mean(s, vs, m) if pooled else rep.mean(s, vs[0], m)[0]
                md[s] = _f(mean)
                data[f"mean_{s}"] = mean
            for a, b in rep.comparisons:
                st = rep.pooled(a, b, vs, m) if pooled else rep.pair(a, b, vs[0], m)
                md[f"{a} - {b} [95% CI]"] = _ci(st)
                md[f"p ({b})"] = _fp(st.p)
                md[f"% vs {b}"] = "-" if not math.isfinite(st.change_pct) else f"{st.change_pct:+.1f}"
                data.update(_stat_fields(f"{a}_vs_{b}", st))
            table.add(md, data)
    return table


def variants_table(rep: Report) -> Table:
    import mixedautonomy_env as ma

    p = rep.plan
    table = Table("table01_07_variants", "Tables 1 and 7: the study's variants",
                  "Seen variants are trained on; unseen ones only evaluated (every checkpoint of the family).")
    for v in p.variants:
        cfg = ma.load_scenario(v)
        role = "seen" if v in p.seen else "unseen"
        trained = (f"{', '.join(p.algos)} x seeds {list(p.train_seeds)}, {p.frames[v]:,} frames" if role == "seen"
                   else "checkpoints of " + ", ".join(p.family_variants(p.families[v], "seen")))
        row = {"variant": v, "role": role, "family": cfg.family, "CAV slots": str(cfg.control.cav_slots),
               "horizon (env steps)": str(cfg.horizon), "step s": f"{cfg.step_length:g}",
               "trained / evaluated": trained,
               "evaluation seeds": f"{len(p.eval_seeds)} ({p.eval_seeds[0]}..{p.eval_seeds[-1]})"}
        table.add(row, {key.split(" (")[0].replace(" ", "_"): val for key, val in row.items()})
    return table


def preservation_table(rep: Report) -> Table:
    """Table 9: unseen over seen per family (x 100), averaged over families with both."""
    p = rep.plan
    table = Table("table09_preservation", "Table 9: preservation from seen to unseen variants",
                  "Per family: 100 x (mean over its unseen variants) / (mean over its seen variants), averaged over "
                  "families with both. Benefits are against none: crash reduction 100 x (none - system) / none, "
                  "throughput improvement 100 x (system - none) / none (eq. 13).")
    fams = [f for f in p.plan_families if p.family_variants(f, "seen") and p.family_variants(f, "unseen")]

    def ratio(fn: Callable[[Sequence[str]], float]) -> float:
        vals = []
        for f in fams:
            seen, unseen = fn(p.family_variants(f, "seen")), fn(p.family_variants(f, "unseen"))
            if math.isfinite(seen) and math.isfinite(unseen) and seen != 0:
                vals.append(100.0 * unseen / seen)
        return float(np.mean(vals)) if vals else math.nan

    def benefit(system: str, metric: str, sign: int) -> Callable[[Sequence[str]], float]:
        def fn(vs: Sequence[str]) -> float:
            s, n = rep.pooled_mean(system, vs, metric), rep.pooled_mean("none", vs, metric)
            return sign * _pct(s - n, n)
        return fn

    rows = [("average return (AR) preservation", lambda s: ratio(lambda vs: rep.pooled_mean(s, vs, "episode_return"))),
            ("average speed (AS) preservation", lambda s: ratio(lambda vs: rep.pooled_mean(s, vs, "mean_speed_kmh"))),
            ("crash reduction benefit preservation", lambda s: ratio(benefit(s, "crashes", -1))),
            ("throughput improvement preservation", lambda s: ratio(benefit(s, "outflow_vph", +1)))]
    for label, fn in rows:
        md, data = {"metric": label}, {"metric": label}
        for s in rep.systems:
            val = fn(s) if (s != "none" or "benefit" not in label and "improvement" not in label) else math.nan
            md[f"{s} (%)"] = _f(val)
            data[s] = val
        table.add(md, data)
    return table


def ttest_table(rep: Report) -> Table:
    """Table 11: paired t-tests pooled over the seen variants, both the paper's way (pairs = variant
    means) and per episode (pairs = variant x evaluation seed)."""
    p = rep.plan
    table = Table("table11_ttest", "Table 11: paired t-tests over the seen variants",
                  "'variants': pairs are the per-variant means (the paper's test, n = variants); 'episodes': pairs "
                  "are (variant, evaluation seed). Mean diff and SD of the differences.")
    metrics = ("crashes", "episode_return", "mean_speed_kmh", "outflow_vph", "inflow_vph", "ttr_s", "nsr")
    for a, b in rep.comparisons:
        for m in metrics:
            for unit in ("variants", "episodes"):
                if unit == "variants":
                    pairs = [(rep.mean(a, v, m)[0], rep.mean(b, v, m)[0]) for v in p.seen]
                    pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
                    x, y = np.array([q[0] for q in pairs]), np.array([q[1] for q in pairs])
                else:
                    xs, ys = zip(*[paired_arrays(rep.results.get((a, v)), rep.results.get((b, v)), m)
                                   for v in p.seen]) if p.seen else ((), ())
                    x, y = np.concatenate(xs) if xs else np.zeros(0), np.concatenate(ys) if ys else np.zeros(0)
                st = paired_stat(x, y)
                md = {"comparison": f"{a} vs {b}", "metric": LABELS.get(m, m), "pairs": f"{unit} ({st.n})",
                      "t": _f(st.t, 3), "p": _fp(st.p), "mean diff": _fd(st.diff), "SD diff": _f(st.sd, 3)}
                table.add(md, {"a": a, "b": b, "metric": m, "pairs": unit, "n": st.n, "t": st.t, "p": st.p,
                               "mean_diff": st.diff, "sd_diff": st.sd})
    return table


def equity_table(rep: Report) -> Table:
    """Figure 10 / eq. 15: flow equity (100 x inflow ratio) and speed variation per variant."""
    table = Table("table_fig10_equity_speed_cv", "Figure 10 and eq. 15: flow equity and speed variation",
                  "Flow equity (eq. 15) = 100 x inflow of the subject / inflow of the other system, with the 95% "
                  "interval of the paired inflow difference scaled the same way; speed CV = std / mean of speeds "
                  "over all vehicle-steps (lower is more uniform).")
    from agents.compare import compare

    for v in rep.plan.variants:
        md: dict[str, str] = {"variant": v}
        data: dict[str, Any] = {"variant": v}
        for s in rep.systems:
            md[f"speed CV {s}"] = _f(rep.mean(s, v, "speed_cv")[0], 3)
            data[f"speed_cv_{s}"] = rep.mean(s, v, "speed_cv")[0]
        for a, b in rep.comparisons:
            st = rep.pair(a, b, v, "inflow_vph")
            eq = 100.0 + st.change_pct if math.isfinite(st.change_pct) else math.nan
            recs_a, recs_b = _as_records(rep, a, v), _as_records(rep, b, v)
            if recs_a and recs_b:  # eq. 15 as agents.compare computes it (the same pairs)
                with warnings.catch_warnings():  # its t-test warns on (near-)identical inflows
                    warnings.simplefilter("ignore", RuntimeWarning)
                    eq = compare(recs_a, recs_b, ("inflow_vph",))["summary"]["flow_equity_pct"]
            lo = 100.0 + st.change_lo if math.isfinite(st.change_lo) else math.nan
            hi = 100.0 + st.change_hi if math.isfinite(st.change_hi) else math.nan
            md[f"flow equity {a}/{b} %"] = "-" if not math.isfinite(eq) else (
                f"{eq:.1f} [{lo:.1f}, {hi:.1f}]" if math.isfinite(lo) else f"{eq:.1f}")
            cv = rep.pair(a, b, v, "speed_cv")
            md[f"speed CV {a} - {b}"] = _ci(cv)
            md[f"p ({b})"] = _fp(cv.p)
            data.update({f"flow_equity_{a}_vs_{b}": eq, f"flow_equity_{a}_vs_{b}_lo": lo,
                         f"flow_equity_{a}_vs_{b}_hi": hi})
            data.update(_stat_fields(f"speed_cv_{a}_vs_{b}", cv))
        table.add(md, data)
    return table


def _as_records(rep: Report, system: str, variant: str) -> list[dict]:
    return [{"scenario": variant, "seed": s, **m} for s, m in rep.results.get((system, variant), {}).items()]


def recovered_table(rep: Report) -> Table:
    """Suite v5's score per variant: each system's recovered share of ``fault_delay_vh`` against no
    recovery (``leaderboard.stats.summarise``: IQM with a stratified-bootstrap 95% interval, P(> none),
    counted seeds; crashes beside it)."""
    from leaderboard.stats import summarise

    table = Table("recovered_share", "Recovered share of the faults' delay (suite v5)",
                  "Per seed 1 - fault_delay_vh(system) / fault_delay_vh(none) (vehicle-hours lost against the "
                  "fault-free twin); seeds where no recovery lost under 1% of the twin's vehicle-hours are left out. "
                  "IQM over the counted seeds with a stratified-bootstrap 95% interval; P(>none) paired per seed.")
    for variant in rep.plan.variants:
        none = {variant: rep.results.get(("none", variant), {})}
        for system in [s for s in rep.systems if s != "none"] if none[variant] else ():
            r = summarise({variant: rep.results.get((system, variant), {})}, none)
            lo, hi = r["ci"]
            table.add({"variant": variant, "system": system, "recovered IQM [95% CI]":
                       f"{_f(r['iqm'], 3)} [{_f(lo, 3)}, {_f(hi, 3)}]", "P(>none)": _f(r["p_vs_none"], 3),
                       "seeds": str(r["counted"]), "crashes - none": _fd(r["crash_diff"])},
                      {"variant": variant, "system": system, "iqm": r["iqm"], "lo": lo, "hi": hi,
                       "p_vs_none": r["p_vs_none"], "counted": r["counted"], "crash_diff": r["crash_diff"]})
    return table


def claims_table(rep: Report) -> Table:
    p = rep.plan
    table = Table("claims", "The paper's claims on our suite",
                  "Paper: TS2RLA vs its PPO baseline, change in percent (a range: the per-variant extremes). Ours: "
                  "change in percent of the reference's mean over the variants, with the 95% interval of the pooled "
                  "paired difference (pairs by evaluation seed). held = same direction and the interval excludes 0; "
                  "not held = the interval includes 0; contradicted = opposite direction and the interval excludes 0; "
                  "n/a = too few pairs. 'paper in CI': the paper's figure (or range) lies in (overlaps) our interval.")
    for c in CLAIMS:
        variants = p.seen if c.role == "seen" else p.unseen
        paper = ("lower" if c.sign < 0 else "higher") if c.paper is None else (
            f"{c.paper:+.2f}%" if isinstance(c.paper, float | int) else f"{c.paper[0]:+.2f}..{c.paper[1]:+.2f}%")
        scored = sum(1 for v in variants if rep.results.get(("ppo-attn", v)))  # fewer while a study runs
        md = {"claim": c.text + ("" if c.headline else " (also)"), "paper": f"{paper} ({c.source})",
              "variants": f"{len(variants)} {c.role}" if scored == len(variants)
              else f"{scored} of {len(variants)} {c.role} scored"}
        data: dict[str, Any] = {"key": c.key, "claim": c.text, "headline": c.headline, "source": c.source,
                                "metric": c.metric, "role": c.role, "variants": ";".join(variants),
                                "paper_sign": c.sign,
                                "paper_pct": c.paper if isinstance(c.paper, float | int) else "",
                                "paper_range": "" if not isinstance(c.paper, tuple) else f"{c.paper[0]};{c.paper[1]}"}
        for a, b in rep.comparisons:
            st = rep.pooled(a, b, variants, c.metric)
            mark = verdict(c.sign, st)
            md[f"ours: {a} vs {b} [95% CI]"] = _ci_pct(st)
            md[f"{b}: mark"] = mark + ("" if not math.isfinite(st.p) else f" (p {_fp(st.p)})")
            if (a, b) == ("ppo-attn", "ppo"):
                md["paper in CI"] = _paper_in_ci(c, st)
                data["paper_in_ci"] = md["paper in CI"]
            data.update(_stat_fields(f"{a}_vs_{b}", st))
            data.update({f"{a}_vs_{b}_change_lo": st.change_lo, f"{a}_vs_{b}_change_hi": st.change_hi,
                         f"{a}_vs_{b}_verdict": mark, f"mean_{a}": st.mean_a, f"mean_{b}": st.mean_b})
        if ("ppo-attn", "ppo") not in rep.comparisons:
            md["ours: ppo-attn vs ppo"] = "n/a (the plan lacks " + (
                "ppo)" if "ppo-attn" in p.algos else "ppo-attn)")
        md["note"] = c.note
        data["note"] = c.note
        table.add(md, data)
    return table


def _paper_in_ci(c: Claim, st: Stat) -> str:
    if c.paper is None or not (math.isfinite(st.change_lo) and math.isfinite(st.change_hi)):
        return "-"
    lo, hi = (c.paper, c.paper) if isinstance(c.paper, float | int) else c.paper
    return "yes" if lo <= st.change_hi and hi >= st.change_lo else "no"


def write_report(plan: Plan, out: Path) -> str:
    """Write OUT/tables/*, OUT/plots/* and OUT/claims.{md,csv}; return the claims table as Markdown."""
    rep = Report(plan, out)
    cmp_note = (f"Means over the evaluation seeds ({len(plan.eval_seeds)}); an algo's value on a seed is the mean "
                "over its checkpoints there. Differences are paired by evaluation seed, with 95% t-intervals and "
                "paired t-test p-values; % is the change against the other system's mean.")
    pooled_note = ("Pooled: each system's mean over the variants of its per-variant means; differences are the mean "
                   "over variants of the paired differences (95% interval from the per-variant paired variances, "
                   "Welch-Satterthwaite df).")
    tables = [
        variants_table(rep),
        comparison_table(rep, "table04_rq1_overall", "Table 4: RQ1, the seen variants pooled", plan.seen,
                         ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "ttr_s",
                          "inflow_vph", "outflow_vph"), pooled_note, pooled=True),
        comparison_table(rep, "table05_nsr", "Table 5: successful recoveries (NSR) per seen variant", plan.seen,
                         ("nsr", "unrecovered"), cmp_note),
        comparison_table(rep, "table06_rq1_seen", "Table 6: RQ1 per seen variant", plan.seen, SEEN_METRICS,
                         cmp_note + " TI (eq. 13) is the % change of the outflow."),
        comparison_table(rep, "table08_rq2_unseen", "Table 8: RQ2 per unseen variant", plan.unseen, UNSEEN_METRICS,
                         cmp_note),
        preservation_table(rep),
        comparison_table(rep, "table10_rq2_overall", "Table 10: RQ2, the unseen variants pooled", plan.unseen,
                         ("crashes", "mean_speed_kmh", "episode_return", "outflow_vph"), pooled_note, pooled=True),
        ttest_table(rep),
        comparison_table(rep, "table12_rq3_emissions", "Table 12: RQ3 emissions and fuel per variant", plan.variants,
                         ("co2_g_per_km", "fuel_ml_per_km"), cmp_note + " SUMO's HBEFA4 model, per vehicle-km."),
        equity_table(rep),
        recovered_table(rep),
    ]
    folder = out / "tables"
    for t in tables:
        t.write(folder)
    systems = ", ".join(rep.systems) or "none yet"
    index = [f"# Study tables: {plan.name}", "", f"Plan: `{plan.path}`. Systems: {systems}.", ""]
    index += [t.markdown() for t in tables]
    atomic_write(folder / "all_tables.md", "\n".join(index))
    claims = claims_table(rep)
    claims.name = "claims"
    claims.write(out)
    write_plots(rep)
    return claims.markdown()


# -------------------------------------------------------------------------------------------- plots

PLOT_METRICS = ("crashes", "mean_speed_kmh", "outflow_vph", "ttr_s", "co2_g_per_km", "speed_cv")
COLOURS = {"ppo-attn": "#1f77b4", "ppo": "#ff7f0e", "none": "#7f7f7f", "expert": "#2ca02c"}


def write_plots(rep: Report) -> list[Path]:
    """Per-family bars with 95% intervals and learning curves per seen variant (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = rep.out / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    p = rep.plan
    for fam in p.plan_families:
        variants = p.family_variants(fam)
        fig, axes = plt.subplots(2, 3, figsize=(13, 7))
        width = 0.8 / max(1, len(rep.systems))
        for ax, m in zip(axes.flat, PLOT_METRICS):
            for i, s in enumerate(rep.systems):
                stats_ = [rep.mean(s, v, m) for v in variants]
                means = [x[0] for x in stats_]
                halves = [x[1] if math.isfinite(x[1]) else 0.0 for x in stats_]
                xs = [j + (i - (len(rep.systems) - 1) / 2) * width for j in range(len(variants))]
                ax.bar(xs, [x if math.isfinite(x) else 0.0 for x in means], width, yerr=halves, capsize=3,
                       label=s, color=COLOURS.get(s))
            if not any(math.isfinite(rep.mean(s, v, m)[0]) for s in rep.systems for v in variants):
                ax.text(0.5, 0.5, "no defined values", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks(range(len(variants)))
            ax.set_xticklabels(variants, rotation=20, fontsize=8)
            ax.set_title(LABELS.get(m, m), fontsize=10)
        if rep.systems:
            axes.flat[0].legend(fontsize=8)
        fig.suptitle(f"{fam}: means over {len(p.eval_seeds)} evaluation seeds, 95% intervals")
        written.append(_save_figure(plt, fig, folder / f"family_{fam}.png"))
    for v in p.seen:
        fig, ax = plt.subplots(figsize=(6, 4))
        drawn = 0
        for algo in p.algos:
            for seed in p.train_seeds:
                xs, ys = learning_curve(rep.out / "runs" / f"{algo}__{v}__s{seed}" / "log.csv")
                if len(xs):
                    ax.plot(xs, ys, marker="." if len(xs) < 20 else None, label=f"{algo} seed {seed}",
                            color=COLOURS.get(algo))
                    drawn += 1
        if not drawn:
            ax.text(0.5, 0.5, "no finished training episodes logged\n(log.csv: frames, mean_return)",
                    ha="center", va="center", transform=ax.transAxes)
        else:
            ax.legend(fontsize=8)
        ax.set_xlabel("frames")
        ax.set_ylabel("mean return (last 10 episodes)")
        ax.set_title(f"learning curves: {v}")
        written.append(_save_figure(plt, fig, folder / f"learning_{v}.png"))
    return written


def _save_figure(plt, fig, path: Path) -> Path:
    """Lay out, write (PNG, 90 dpi) and close ``fig``; return ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def learning_curve(path: Path) -> tuple[list[float], list[float]]:
    """(frames, mean_return) from a run's log.csv, finite values only; empty when absent."""
    if not path.is_file():
        return [], []
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or "frames" not in reader.fieldnames or "mean_return" not in reader.fieldnames:
                return [], []
            xs, ys = [], []
            for row in reader:
                try:
                    x, y = float(row["frames"]), float(row["mean_return"])
                except (TypeError, ValueError):
                    continue
                if math.isfinite(x) and math.isfinite(y):
                    xs.append(x)
                    ys.append(y)
            return xs, ys
    except (OSError, csv.Error):
        return [], []


# ---------------------------------------------------------------------------------------------- cli


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pz-study", description="Rerun the TS2RLA paper's study on the suite and "
                                     "mark each of its claims held, not held or contradicted.")
    parser.add_argument("--plan", default="paper", help="a plan TOML, or the name of one in configs/study/ "
                        "(paper: the full study; smoke: a tiny one). Default: paper")
    parser.add_argument("--out", type=Path, help="output folder (default: the plan's 'output')")
    parser.add_argument("--workers", type=int, default=1, help="subprocesses at once (default 1)")
    parser.add_argument("--resume", action="store_true", help="continue the study in --out: finished runs and "
                        "complete evaluation files are kept")
    parser.add_argument("--dry-run", action="store_true", help="print the plan's CPU estimate and exit")
    parser.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS", help="spread over a Ray cluster: "
                        "'auto' (a running one, else a local one) or HOST:PORT of a Ray head; every pz-train collects "
                        f"on {RAY_TRAIN_WORKERS} Ray workers and every pz-eval runs its episodes as Ray tasks")
    parser.add_argument("--report", action="store_true", help="only write the tables, plots and claims from what "
                        "--out holds now (e.g. of a study still under way), run nothing")
    parser.add_argument("--references-only", action="store_true", help="evaluate only the references (none, "
                        "expert), no training; a later --resume keeps their files")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    return args


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> None:
    """The pz-study command."""
    args = parse_args(argv)
    try:
        plan = load_plan(args.plan)
        out = args.out if args.out is not None else Path(plan.output)
        ray = None
        if args.ray is not None and not args.dry_run:
            from mixedautonomy_env.scaleout import connect

            ray = connect(args.ray)  # 'auto' may start a local cluster: the subprocesses join this one
        study = Study(plan, out, args.workers, echo=lambda s: print(s, flush=True), ray=ray)
        if args.dry_run:
            print(f"pz-study: plan {plan.path} -> {out}")
            print(study.describe_estimate(study.estimate(), "estimate of the whole plan"))
            if (out / "study.json").is_file():
                print(study.describe_estimate(study.estimate(remaining=True), "left to do in " + str(out)))
            return
        if args.report:
            if not (out / "study.json").is_file():
                raise PlanError(f"--report: {out} holds no study (no study.json); run one first")
            print(write_report(plan, out))
            return
        previous = signal.signal(signal.SIGTERM, _interrupt)  # a terminated study stops its subprocesses too
        try:
            rc = study.run(resume=args.resume, references_only=args.references_only)
        finally:
            signal.signal(signal.SIGTERM, previous)
    except (PlanError, ScaleOutError) as exc:
        print(f"pz-study: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    raise SystemExit(rc)


if __name__ == "__main__":
    main()
