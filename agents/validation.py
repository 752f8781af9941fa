"""Learning curves: the current actor evaluated, deterministically, on fixed validation seeds.

Every ``curve_every`` batches ``pz-train`` asks :class:`Validation` for the mean episode return and
the family's headline metric (mean speed in km/h; outflow in veh/h for the bottleneck) over
``curve_episodes`` whole episodes under the evaluation protocol (default faults, sensor noise, the
gate). The no-recovery and expert levels on the same seeds are computed once and written to
``validation.json``, so ``curves.png`` draws them as lines. The seeds start at
:data:`VALIDATION_SEED`, disjoint from the training pool (100000+), the held-out evaluation seeds
(10000-10049), the headroom seeds (1000-1049) and the expert's tuning seeds (0-9): the curves are
for watching a run, never for claims.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import mixedautonomy_env as ma
from mixedautonomy_env import families
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.protocol import PAPER_NOISE, evaluation_overrides, run_episode

VALIDATION_SEED = 90_000


def headline_metric(family: str) -> str:
    """The metric a family's recovery is judged by (the study's and the learning check's): the
    family's own (:attr:`mixedautonomy_env.families.Family.headline`)."""
    return families.get(family).headline


class Validation:
    """Deterministic evaluation of checkpoint states on ``episodes`` validation seeds of ``scenario``.

    The env is built at the first call, after the training collector holds this process's libsumo,
    so it runs SUMO in a worker process (identical results)."""

    def __init__(self, scenario: str, episodes: int, out: Path) -> None:
        self.scenario, self.out = scenario, out
        self.family = ma.load_scenario(scenario).family
        self.metric = headline_metric(self.family)
        self.seeds = range(VALIDATION_SEED, VALIDATION_SEED + episodes)
        self._env: ma.MixedAutonomyEnv | None = None

    @property
    def keys(self) -> tuple[str, str]:
        """The log.csv columns this adds (NaN on batches without an evaluation)."""
        return "val_return", f"val_{self.metric}"

    def __call__(self, state: dict[str, Any]) -> dict[str, float]:
        """Mean return and headline metric of the checkpoint ``state`` over the validation seeds."""
        from agents.evaluate import CheckpointPolicy, episode_policy

        env = self._open()
        actor = CheckpointPolicy(state)
        return self._means(episode_policy(env, actor, expert=False), actor.hold)

    def _open(self) -> ma.MixedAutonomyEnv:
        if self._env is None:
            with warnings.catch_warnings():  # the worker-process notice (the first reset opens SUMO): intended
                warnings.simplefilter("ignore", RuntimeWarning)
                self._env = ma.parallel_env(self.scenario, **evaluation_overrides(self.scenario, PAPER_NOISE))
                refs = {"none": self._means(None), "expert": self._means(expert_for(self._env)),
                        "seeds": list(self.seeds), "metric": self.metric}
            (self.out / "validation.json").write_text(json.dumps(refs, indent=2))
        return self._env

    def _means(self, policy, hold: int = 1) -> dict[str, float]:
        records = [run_episode(self._env, policy, seed, hold=hold) for seed in self.seeds]
        return {"val_return": float(np.mean([r["episode_return"] for r in records])),
                f"val_{self.metric}": float(np.mean([r[self.metric] for r in records]))}

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
