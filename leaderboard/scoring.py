"""Scoring: the trusted process owns the envs, scenarios and seeds; the policy only sees observations.

Each scenario of a split is one task (run in parallel processes with ``workers`` > 1). A task runs
the scenario's default fault schedule plus the suite's sensor noise under the act-only-on-faults
gate, for every seed of the split; the policy is asked for actions at the steps whose actions apply
(inside recovery windows). Episodes go to the database as they finish. The first failure of a
submission stops it and is recorded with its reason; nothing else is affected.
"""

from __future__ import annotations

import math
import multiprocessing
import shutil
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

import mixedautonomy_env as ma
from leaderboard import store
from leaderboard.sandbox import PolicyWorker, SandboxError
from leaderboard.stats import composite
from leaderboard.submission import Submission, SubmissionError, folder_digest, load_submission
from leaderboard.suite import Suite, load_suite
from mixedautonomy_env.config import ConfigError, config_to_dict, merge_tables
from mixedautonomy_env.observations import CAV_FEATURES, LIGHT_FEATURES


def env_overrides(suite: Suite, scenario: str) -> dict[str, Any]:
    """The scenario's default faults plus the suite's noise, the gate, and the suite's own overrides."""
    faults = config_to_dict(ma.load_scenario(scenario))["faults"]
    if suite.noise > 0:
        faults.append({"kind": "sensor_noise", "duration": math.inf, "sigma": suite.noise})
    base = {"faults": faults, "control": {"actions": "on_faults"}}
    return merge_tables(base, suite.overrides.get(scenario, {}))


def policy_spec(env: ma.MixedAutonomyEnv) -> dict[str, Any]:
    """What a submitted policy is told about the scenario it drives."""
    cfg = env.config
    return {"scenario": cfg.id, "family": cfg.family, "agents": list(env.possible_agents),
            "cav_features": list(CAV_FEATURES), "light_features": list(LIGHT_FEATURES),
            "accel_bounds": [-cfg.control.max_decel, cfg.control.max_accel], "horizon": cfg.horizon,
            "step_length_s": cfg.step_length, "state_size": int(env.state_space.shape[0])}


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("mixedautonomy", "eclipse-sumo", "torch", "torchrl", "pettingzoo", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


def score_task(task: dict[str, Any]) -> dict[str, Any]:
    """Score one scenario for one run, writing each episode as it finishes (runs in any process)."""
    suite = load_suite(task["suite"])
    sid = task["scenario"]
    conn = store.connect(task["db"])
    env = ma.parallel_env(sid, **env_overrides(suite, sid))
    worker = None
    done = 0
    scratch = Path(tempfile.mkdtemp(prefix="sandbox-"))
    try:
        if task["submission"] is not None:
            worker = PolicyWorker({**task["submission"], "spec": policy_spec(env)}, scratch, suite.limits.memory_mb,
                                  suite.limits.startup_seconds, suite.limits.step_seconds)
        for seed in task["seeds"]:
            metrics = _episode(env, worker, seed, suite.limits.episode_seconds)
            store.add_episode(conn, task["run_id"], sid, seed, composite(metrics), metrics)
            done += 1
        return {"scenario": sid, "status": "complete", "reason": None, "episodes": done}
    except (SandboxError, ValueError, TypeError) as exc:  # the env rejects bad actions with these
        return {"scenario": sid, "status": "failed", "reason": f"{sid}: {exc}", "episodes": done}
    finally:
        if worker is not None:
            worker.close()
        shutil.rmtree(scratch, ignore_errors=True)
        env.close()
        conn.close()


def _episode(env: ma.MixedAutonomyEnv, worker: PolicyWorker | None, seed: int, limit_s: float) -> dict[str, Any]:
    obs, infos = env.reset(seed=seed)
    if worker is not None:
        worker.reset(seed)
    spent = 0.0
    while env.agents:
        actions = {}
        if worker is not None and next(iter(infos.values()))["fault_active"]:
            t0 = time.perf_counter()
            present = {a: bool(i["present"]) for a, i in infos.items()}
            actions = worker.act(obs, present, env.state() if worker.wants_state else None)
            spent += time.perf_counter() - t0
            if spent > limit_s:
                raise SandboxError(f"the policy used more than {limit_s:g} s in one episode (time limit)")
            _check_finite(actions)
        obs, _, _, _, infos = env.step(actions)
    return dict(next(iter(infos.values()))["episode"])


def _check_finite(actions: dict[str, Any]) -> None:
    for agent, value in actions.items():
        if isinstance(value, np.ndarray) and not np.all(np.isfinite(value)):
            raise SandboxError(f"act() returned {value.tolist()} for {agent}: actions must be finite numbers")


def score(folder: str | Path | None, *, suite: Suite | None = None, split: str = "dev", db: str | Path,
          workers: int = 1, test_seeds: tuple[int, ...] | None = None, reference: str | None = None) -> int:
    """Score a submission folder (or, with ``reference``, one of the suite's references); return the run id.

    Invalid submissions are recorded as failed runs with the validation report as the reason.
    """
    suite = suite or load_suite()
    scenarios, seeds = suite.scenarios(split), suite.seeds(split, test_seeds)
    conn = store.connect(db)
    sub, problem = _load(folder)
    name = reference or (sub.name if sub else Path(folder).name)
    info = {"authors": list(sub.authors), "contact": sub.contact, "description": sub.description} if sub else {}
    run_id = store.start_run(conn, name=name, kind="reference" if reference else "submission",
                             algorithm=sub.algorithm if sub else ("none" if reference == "none" else "?"),
                             digest=folder_digest(Path(folder)) if folder and Path(folder).is_dir() else "-",
                             split=split, suite_version=suite.version, versions=versions(), info=info)
    if problem:
        store.finish_run(conn, run_id, "failed", problem)
        return run_id
    shared = {"suite": suite.path, "db": str(db), "run_id": run_id, "seeds": list(seeds),
              "submission": _payload(sub) if sub else None}
    tasks = [{**shared, "scenario": sid} for sid in scenarios]
    results = _run(tasks, workers)
    failed = [r["reason"] for r in results if r["status"] != "complete"]
    store.finish_run(conn, run_id, "failed" if failed else "complete", "; ".join(failed) or None)
    conn.close()
    return run_id


def _load(folder: str | Path | None) -> tuple[Submission | None, str | None]:
    if folder is None:
        return None, None
    try:
        return load_submission(folder), None
    except SubmissionError as exc:
        return None, "invalid submission: " + "; ".join(exc.problems)


def _payload(sub: Submission) -> dict[str, Any]:
    return {"kind": sub.kind, "folder": str(sub.folder.resolve()), "policies": sub.policies,
            "entry_point": sub.entry_point}


def _run(tasks: list[dict[str, Any]], workers: int) -> list[dict[str, Any]]:
    """Run tasks (in ``workers`` processes); stop starting new ones after the first failure."""
    if workers <= 1:
        results = []
        for task in tasks:
            results.append(score_task(task))
            if results[-1]["status"] != "complete":
                break
        return results
    results, pending = [], []
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        queue = list(tasks)
        while queue or pending:
            while queue and len(pending) < workers and not any(r["status"] != "complete" for r in results):
                pending.append(pool.submit(score_task, queue.pop(0)))
            if not pending:
                break
            finished, rest = wait(pending, return_when=FIRST_COMPLETED)
            pending = list(rest)
            results += [f.result() for f in finished]
            if any(r["status"] != "complete" for r in results):
                queue.clear()
    return results


def score_references(*, suite: Suite | None = None, split: str = "dev", db: str | Path, workers: int = 1,
                     test_seeds: tuple[int, ...] | None = None, only: tuple[str, ...] = ()) -> dict[str, int]:
    """Score the suite's references (the no-recovery reference and the trained baselines)."""
    suite = suite or load_suite()
    out = {}
    for name in only or tuple(suite.references):
        if name not in suite.references:
            raise ConfigError(f"no reference {name!r} in the suite; references: {', '.join(suite.references)}")
        folder = suite.reference_dir(name)
        out[name] = score(folder, suite=suite, split=split, db=db, workers=workers, test_seeds=test_seeds,
                          reference=name)
    return out
