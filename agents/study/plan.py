"""A study's plan: the TOML that fixes what a study trains and evaluates (variants, algos, seeds, frames,
references, output folder, train config), validated strictly so that every error names its key, and the
cost model of its CPU-time estimate (per-family default rates measured on the development machine).

Algo variants compare two train configs of one algo: ``algos = ["ppo-attn", "ppo-attn+per_agent"]``
with a table ``[algo_variants.per_agent]`` trains the second as ``pz-train --algo ppo-attn`` with that
table merged over the plan's ``train_config`` (and its family's table); ``ALGO+NAME`` is the system's
name in run folders, records and tables (``+``: a name every file system takes).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import ALGOS
from mixedautonomy_env.families import FAMILIES as FAMILY_REGISTRY

REFERENCES = ("none", "expert")
SYSTEM_ORDER = ALGOS + REFERENCES
VARIANT_SEP = "+"  # "ppo-attn+per_agent": ppo-attn with the plan's [algo_variants.per_agent] table


def base_algo(algo: str) -> str:
    """The pz-train algo of a plan's algo: ``ppo-attn`` for ``ppo-attn`` and ``ppo-attn+per_agent``."""
    return algo.partition(VARIANT_SEP)[0]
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
DEFAULT_TRAIN_EVAL_EPISODES = 5  # pz-train's own final evaluation (agents.config.TrainConfig.eval_episodes)


class PlanError(ValueError):
    """A study plan that cannot run: an unknown key, a wrong type or a value out of range (named)."""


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
    algo_variants: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)  # NAME -> its table

    @property
    def variants(self) -> tuple[str, ...]:
        return self.seen + self.unseen

    def family_train_config(self, family: str) -> dict[str, Any]:
        """The train config of a family's runs: ``train_config`` with its ``[train_config.<family>]``
        table (if any) merged over it."""
        from mixedautonomy_env.config import merge_tables

        base = {k: v for k, v in self.train_config.items() if k not in FAMILIES}
        return merge_tables(base, self.train_config.get(family, {}))

    def algo_train_config(self, family: str, algo: str) -> dict[str, Any]:
        """The train config of ``algo``'s runs on ``family``: :meth:`family_train_config`, with the
        ``[algo_variants.NAME]`` table merged over it for an algo variant ``ALGO+NAME``."""
        from mixedautonomy_env.config import merge_tables

        name = algo.partition(VARIANT_SEP)[2]
        return merge_tables(self.family_train_config(family), self.algo_variants[name]) if name else (
            self.family_train_config(family))

    @property
    def system_order(self) -> tuple[str, ...]:
        """The plan's algos (each variant after its algo) then its references, in SYSTEM_ORDER."""
        algos = sorted(self.algos, key=lambda a: (ALGOS.index(base_algo(a)), self.algos.index(a)))
        return (*algos, *(r for r in REFERENCES if r in self.references))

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
                **({"family_defaults": True} if self.family_defaults else {}),
                **({"algo_variants": self.algo_variants} if self.algo_variants else {})}


PLAN_KEYS = ("name", "description", "seen", "unseen", "algos", "train_seeds", "frames", "eval_seeds",
             "references", "output", "train_config", "family_defaults", "cost", "algo_variants")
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
    algo_variants = data.get("algo_variants", {})
    if not isinstance(algo_variants, dict) or not all(isinstance(v, dict) for v in algo_variants.values()):
        raise fail(f"'algo_variants' must be a table of tables (NAME = keys of configs/train/<algo>.toml), "
                   f"got {algo_variants!r}")
    for name, table in algo_variants.items():
        if not name.replace("_", "").isalnum() or not name.isascii():
            raise fail(f"'algo_variants.{name}': a variant's name is letters, digits and '_'")
        for key in ("algo", "frames", *FAMILIES):
            if key in table:
                raise fail(f"'algo_variants.{name}.{key}' is not allowed (a variant is one flat train config "
                           "over the plan's)")
    allowed = (*ALGOS, *(f"{a}{VARIANT_SEP}{n}" for a in ALGOS for n in algo_variants))
    algos = names("algos", allowed, empty=False)
    if unused := sorted(set(algo_variants) - {a.partition(VARIANT_SEP)[2] for a in algos}):
        raise fail(f"'algo_variants' defines {', '.join(unused)} but no 'algos' entry uses it")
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
                train_config=train_config, cost=cost, families=families, family_defaults=family_defaults,
                algo_variants=algo_variants)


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


def check_train_config(plan: Plan, path: Path, family: str | None = None, algo: str | None = None) -> None:
    """The plan's train_config (of ``family``'s runs - of ``algo``'s only, given one - written to
    ``path``) must load for every algo (pz-train would reject it otherwise)."""
    from agents.config import load_train_config
    from mixedautonomy_env.config import ConfigError

    name = "train_config" if family is None or family not in plan.train_config else f"train_config.{family}"
    if algo is not None and VARIANT_SEP in algo:
        name = f"algo_variants.{algo.partition(VARIANT_SEP)[2]}"
    for a in plan.algos if algo is None else (algo,):
        try:
            load_train_config(base_algo(a), path, family=family if plan.family_defaults else None)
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
