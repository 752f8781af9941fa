"""The scenario registry: ids, their TOML configs and their PettingZoo registration.

Ids are the 11 seen variants of the paper's Table 1 and the 4 unseen ones of Table 7. Each is
registered as ``mixedautonomy/<id>-v<VERSION>``; bump ``VERSION`` whenever behaviour changes.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mixedautonomy_env.calibration import complete
from mixedautonomy_env.config import (
    ConfigError,
    ScenarioConfig,
    build_config,
    expand_dotted,
    merge_tables,
    validate_scenario,
)
from mixedautonomy_env.faults import target_problem
from mixedautonomy_env.faults.base import close_match
from mixedautonomy_env.observations import observation_kinds
from mixedautonomy_env.rewards import reward_kinds

NAMESPACE = "mixedautonomy"
VERSION = 0
_FULL_ID = re.compile(rf"^{NAMESPACE}/(?P<id>[a-z0-9_]+)-v(?P<version>\d+)$")


class UnknownScenarioError(ConfigError, KeyError):
    """No scenario has this id."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


def config_dir() -> Path:
    """The folder holding ``families/``, ``scenarios/``, ``train/`` and ``leaderboard/`` configs.

    ``$MIXEDAUTONOMY_CONFIGS`` wins; then the copy installed inside the package; then the
    repository's ``configs/`` (source checkouts and editable installs).
    """
    env = os.environ.get("MIXEDAUTONOMY_CONFIGS")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    for candidate in (here / "configs", here.parent / "configs"):
        if (candidate / "scenarios").is_dir():
            return candidate
    raise FileNotFoundError(f"no scenario configs next to {here}; reinstall the package")


def scenario_dirs() -> tuple[Path, ...]:
    """The folders of scenario TOMLs: ``configs/scenarios`` (:func:`config_dir`), then each folder
    named in ``$MIXEDAUTONOMY_SCENARIOS`` (separated by ``os.pathsep``): your own scenarios, e.g. a
    ``family = "sumo"`` TOML naming your network's files (docs/from_sumo.md), which every tool that
    takes a scenario id (``pz-train``, ``pz-eval``) then finds. An id already taken by an earlier
    folder keeps that folder's file."""
    extra = [Path(d).expanduser() for d in os.environ.get("MIXEDAUTONOMY_SCENARIOS", "").split(os.pathsep) if d]
    return (config_dir() / "scenarios", *extra)


def _scenario_files() -> dict[str, Path]:
    files: dict[str, Path] = {}
    for folder in scenario_dirs():
        for path in sorted(folder.glob("*.toml")):
            files.setdefault(path.stem, path)
    return files


def scenario_ids() -> tuple[str, ...]:
    """All scenario ids, seen variants first, each family in order (your own, from
    ``$MIXEDAUTONOMY_SCENARIOS``, sorted among them)."""
    return tuple(sorted(_scenario_files(), key=lambda s: (s.endswith("_unseen"), s)))


def registered_id(scenario_id: str) -> str:
    """The PettingZoo id of a scenario, e.g. ``mixedautonomy/grid_1-v0``."""
    return f"{NAMESPACE}/{scenario_id}-v{VERSION}"


def short_id(scenario: str) -> str:
    """Accept ``grid_1`` or ``mixedautonomy/grid_1-v0``; return ``grid_1``."""
    match = _FULL_ID.match(scenario)
    if match:
        if int(match["version"]) != VERSION:
            raise UnknownScenarioError(
                f"{scenario!r}: this release provides version v{VERSION}, not v{match['version']}"
            )
        return match["id"]
    return scenario


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc


def load_scenario(scenario: str, overrides: Mapping[str, Any] | None = None) -> ScenarioConfig:
    """The validated config of a scenario id, with optional overrides.

    Overrides are nested tables or dotted keys (``{"horizon": 50, "demand.inflow": 1000}``) and
    are checked exactly like the TOML files: an unknown key or a wrong type is a ConfigError.
    """
    if not isinstance(scenario, str):
        raise ConfigError(f"scenario must be an id string, got {type(scenario).__name__}")
    sid = short_id(scenario)
    path = config_dir() / "scenarios" / f"{sid}.toml"
    if not path.is_file():
        path = _scenario_files().get(sid, path)
    if not path.is_file():
        known = ", ".join(scenario_ids())
        raise UnknownScenarioError(f"unknown scenario {scenario!r}; known scenarios: {known}")
    variant = dict(_read_toml(path), id=sid)
    return compose_scenario(variant, overrides, base=path.parent, source=str(path))


def compose_scenario(variant: Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
                     base: Path | None = None, source: str = "scenario") -> ScenarioConfig:
    """The validated config of a scenario table ``variant`` (``id``, ``family`` and what differs from
    the family's ``configs/families/<family>.toml``) with optional ``overrides`` (as in
    :func:`load_scenario`). A family that derives values from its network (a user network's
    horizon, CAV slots, fault schedule and fault-free calibrated detector thresholds) fills in those
    the variant and overrides leave out (:func:`mixedautonomy_env.calibration.complete`; relative
    file paths are read from ``base``). ``source`` names the variant in errors."""
    family = variant.get("family")
    family_file = config_dir() / "families" / f"{family}.toml"
    if not isinstance(family, str) or not family_file.is_file():
        raise ConfigError(f"{source}: unknown family {family!r}")
    data = merge_tables(_read_toml(family_file), variant)
    if overrides:
        extra = expand_dotted(overrides)
        for fixed in ("id", "family"):
            if fixed in extra:
                raise ConfigError(f"{fixed!r} cannot be overridden; pick another scenario id instead")
        data = merge_tables(data, extra)
    return checked_scenario(build_config(ScenarioConfig, complete(data, base)))


def checked_scenario(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` once it passes :func:`~mixedautonomy_env.config.validate_scenario` (types and limits)
    and every fault's target can match something in its network and demand
    (:func:`~mixedautonomy_env.faults.target_problem`); else :class:`ConfigError`."""
    cfg = validate_scenario(cfg)
    problem = plugin_problem(cfg) or (target_problem(cfg) if cfg.faults else None)
    if problem:
        raise ConfigError(f"scenario {cfg.id!r}: {problem}")
    return cfg


def plugin_problem(cfg: ScenarioConfig) -> str | None:
    """What is wrong with the scenario's registered names (reward kind, observation functions), or None."""
    names = [("reward.kind", cfg.reward.kind, reward_kinds())]
    names += [(f"observation.{agent}", getattr(cfg.observation, agent), observation_kinds(agent))
              for agent in ("cav", "light")]
    for key, name, known in names:
        if name not in known:
            how = "rewards.register_reward" if key == "reward.kind" else "observations.register_observation"
            return (f"{key} {name!r} is not registered{close_match(name, known)}. Registered: {', '.join(known)} "
                    f"(add your own with mixedautonomy_env.{how})")
    return None


def register_all() -> None:
    """Register every scenario with PettingZoo (parallel and AEC); safe to call twice."""
    import pettingzoo

    for sid in scenario_ids():
        rid = registered_id(sid)
        if rid not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", rid, "mixedautonomy_env.env:parallel_env", kwargs={"scenario": sid})
        if rid not in pettingzoo.aec_registry:
            pettingzoo.register("aec", rid, "mixedautonomy_env.env:env", kwargs={"scenario": sid})
