"""Scoring: the trusted process owns the envs, scenarios and seeds; the policy only sees observations.

Each scenario of a split is one task (run in parallel processes with ``workers`` > 1). A task runs
the scenario's default fault schedule plus the suite's sensor noise under the act-only-on-faults
gate, for every seed of the split; the policy is asked for actions at the steps whose actions apply
(inside recovery windows). Every episode gets a fresh sandboxed policy process (see
:mod:`leaderboard.sandbox`), told only the episode's index in the split, never its seed. Episodes go
to the database as they finish. The first failure of a submission stops it and is recorded with a
fixed category and a short detail (:mod:`leaderboard.reasons`); the raw detail goes to the operator's
log next to the database. Any exception while scoring an episode is that episode's failure, never a
crash of the scorer; nothing else in the database is affected.
"""

from __future__ import annotations

import contextlib
import io
import logging
import multiprocessing
import shutil
import tarfile
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import mixedautonomy_env as ma
from leaderboard import reasons, store
from leaderboard.reasons import ScoringError
from leaderboard.sandbox import Jail, PolicyWorker, jail
from leaderboard.stats import composite
from leaderboard.submission import Submission, SubmissionError, folder_digest, load_submission, stage
from leaderboard.suite import Suite, load_suite
from mixedautonomy_env.config import ConfigError, merge_tables
from mixedautonomy_env.networks import cache_root
from mixedautonomy_env.observations import CAV_FEATURES, LIGHT_FEATURES
from mixedautonomy_env.protocol import ActionRejectedError, evaluation_overrides, run_episode
from mixedautonomy_env.scaleout import connect, run_tasks

logger = logging.getLogger(__name__)

def env_overrides(suite: Suite, scenario: str) -> dict[str, Any]:
    """The evaluation protocol's overrides (default faults, the suite's noise, the gate) plus the suite's
    own overrides for the scenario."""
    return merge_tables(evaluation_overrides(scenario, suite.noise, "on_faults"), suite.overrides.get(scenario, {}))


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
    """Score one scenario for one run, writing each episode as it finishes (runs in any process).
    Never raises: a failure of the submission or of the scorer is the task's recorded result."""
    sid, db, done = task["scenario"], task["db"], 0
    index = 0
    conn = None
    try:
        suite = load_suite(task["suite"])
        conn = store.connect(db)
        env = ma.parallel_env(sid, **env_overrides(suite, sid))
    except Exception as exc:  # noqa: BLE001 - the scorer's own failure, recorded
        if conn is not None:
            conn.close()
        return _failed(task, ScoringError("scorer-error", f"{_name(exc)} while building the scenario",
                                     traceback.format_exc()), None, done)
    box = Jail(**task["jail"]) if task.get("jail") else None
    try:
        for index, seed in enumerate(task["seeds"]):
            try:
                metrics = _episode(env, task["submission"], box, suite, index, seed)
            except ScoringError as failure:
                return _failed(task, failure, index, done)
            except Exception as exc:  # noqa: BLE001 - the scorer's own failure, recorded
                return _failed(task, ScoringError("scorer-error", f"{_name(exc)} while scoring the episode",
                                             traceback.format_exc()), index, done)
            store.add_episode(conn, task["run_id"], sid, seed, composite(metrics), metrics)
            done += 1
        return {"scenario": sid, "status": "complete", "reason": None, "episodes": done}
    except Exception as exc:  # noqa: BLE001 - e.g. the database refused the episode
        return _failed(task, ScoringError("scorer-error", f"{_name(exc)} while recording the episode",
                                     traceback.format_exc()), index, done)
    finally:
        env.close()
        conn.close()


def _name(exc: BaseException) -> str:
    return reasons.token(type(exc).__name__)


def _failed(task: dict[str, Any], failure: ScoringError, index: int | None, done: int) -> dict[str, Any]:
    sid = task["scenario"]
    where = f"scenario {sid}" + (f", episode {index}" if index is not None else "")
    reasons.log(task["db"], run_id=task["run_id"], scenario=sid, episode=index, category=failure.category,
                reason=failure.reason(where), raw=failure.raw, output=getattr(failure, "output", ""))
    return {"scenario": sid, "status": "failed", "reason": failure.reason(where), "episodes": done}


def _episode(env: ma.MixedAutonomyEnv, submission: dict | None, box: Jail | None, suite: Suite, index: int,
             seed: int) -> dict[str, Any]:
    """One episode with a fresh policy process, told the episode's index (not its seed). A program
    with a ``hold`` (the submission's ``holds`` for the family) is asked once per decision, its
    actions held in between (the evaluation protocol's :func:`run_episode`, which this calls)."""
    if submission is None:
        return run_episode(env, None, seed)
    hold = submission.get("holds", {}).get(env.config.family, 1)
    limits = suite.limits
    worker = PolicyWorker(submission, policy_spec(env), limits, jail=box)
    spent = 0.0

    def policy(obs: dict, infos: dict) -> dict:
        nonlocal spent
        t0 = time.perf_counter()
        present = {a: bool(i["present"]) for a, i in infos.items()}
        actions = worker.act(obs, present, env.state() if worker.wants_state else None)
        spent += time.perf_counter() - t0
        if spent > limits.episode_seconds:
            raise ScoringError("timeout", f"the policy's calls took more than {limits.episode_seconds:g} s in "
                                     "one episode (limits.episode_seconds)")
        return actions

    try:
        worker.reset(index)
        return run_episode(env, policy, seed, hold=hold, with_infos=True)
    except ActionRejectedError as exc:  # the env's checks of actions
        raise ScoringError("bad-action", "the env rejected an action", str(exc)) from exc
    finally:
        worker.close()


def private_paths(db: str | Path, suite: Suite) -> list[Path]:
    """The scorer's files that the sandbox must not show (the jail refuses to start if it would)."""
    import leaderboard

    return [Path(db), reasons.log_path(db), cache_root(), Path(ma.__file__).parent, Path(leaderboard.__file__).parent,
            Path(suite.path) if suite.path else Path(db), Path.home()]


def score(folder: str | Path | None, *, suite: Suite | None = None, split: str = "dev", db: str | Path,
          workers: int = 1, test_seeds: tuple[int, ...] | None = None, reference: str | None = None,
          trusted: bool = False, ray: str | None = None, progress: Callable[[int], None] | None = None) -> int:
    """Score a submission folder (or, with ``reference``, one of the suite's references); return the run id.

    ``workers`` > 1 scores the scenarios in that many local processes; ``ray`` (an address, see
    :mod:`mixedautonomy_env.scaleout`) runs every episode as a Ray task instead, and this process
    alone writes the database. The numbers are the same either way.

    The submission is copied (regular files only, within the size cap) and runs in the sandbox unless
    ``trusted``; :class:`leaderboard.sandbox.SandboxUnavailableError` (raised before anything is recorded)
    says when the sandbox cannot run here. Invalid submissions are recorded as failed runs.
    ``progress(n)`` is called from a watching thread as ``n`` more of the run's episodes are recorded
    (:func:`watch_episodes`), e.g. to move a progress bar.
    """
    suite = suite or load_suite()
    scenarios, seeds = suite.scenarios(split), suite.seeds(split, test_seeds)
    if ray is not None:  # before anything is recorded: an unreachable address is the caller's error
        connect(ray)
    box = jail(private_paths(db, suite)) if folder is not None and not trusted else None
    conn = store.connect(db)
    store.reap_dead(conn)
    staging = Path(tempfile.mkdtemp(prefix="lb-stage-"))
    try:
        sub, problem, staged = _prepare(folder, staging, suite)
        name = reference or (sub.name if sub else Path(folder).name)
        info = {"authors": list(sub.authors), "contact": sub.contact, "description": sub.description} if sub else {}
        run_id = store.start_run(conn, name=name, kind="reference" if reference else "submission",
                                 algorithm=sub.algorithm if sub else ("none" if reference == "none" else "?"),
                                 digest=folder_digest(staged) if staged else "-", split=split,
                                 suite_version=suite.version, versions=versions(), info=info)
        try:
            if problem:
                reasons.log(db, run_id=run_id, category=problem.category, reason=problem.reason(), raw=problem.raw)
                store.finish_run(conn, run_id, "failed", problem.reason())
                return run_id
            shared = {"suite": suite.path, "db": str(db), "run_id": run_id, "seeds": list(seeds),
                      "submission": _payload(sub) if sub else None,
                      "jail": {"bwrap": box.bwrap, "mode": box.mode} if box else None}
            with watch_episodes(db, run_id, progress):
                if ray is not None:
                    results = _run_ray(shared, suite, scenarios, seeds, staged, conn, ray)
                else:
                    results = score_tasks([{**shared, "scenario": sid} for sid in scenarios], workers)
            failed = [r["reason"] for r in results if r["status"] != "complete"]
            store.finish_run(conn, run_id, "failed" if failed else "complete", reasons.join(failed) or None)
        except BaseException as exc:
            why = ("interrupted: the scoring process was stopped" if isinstance(exc, KeyboardInterrupt)
                   else f"scorer-error: {_name(exc)} in the scorer")
            reasons.log(db, run_id=run_id, category=why.split(":")[0], reason=why, raw=traceback.format_exc())
            with contextlib.suppress(Exception):
                store.finish_run(conn, run_id, "failed", why)
            raise
        return run_id
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        conn.close()


@contextlib.contextmanager
def watch_episodes(db: str | Path, run_id: int, progress: Callable[[int], None] | None,
                   every_s: float = 0.5) -> Iterator[None]:
    """While the block runs, call ``progress(n)`` from a thread (its own database connection) each
    time ``n`` more episodes of ``run_id`` are recorded, by whichever process writes them; once more
    at the end. Nothing happens with ``progress=None``."""
    if progress is None:
        yield
        return
    stop = threading.Event()

    def loop() -> None:
        conn, seen = store.connect(db), 0
        try:
            while True:
                last = stop.is_set()
                n = conn.execute("SELECT COUNT(*) FROM episodes WHERE run_id = ?", (run_id,)).fetchone()[0]
                if n > seen:
                    progress(n - seen)
                    seen = n
                if last:
                    return
                stop.wait(every_s)
        finally:
            conn.close()

    thread = threading.Thread(target=loop, name="episode-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _prepare(folder: str | Path | None, staging: Path, suite: Suite
             ) -> tuple[Submission | None, ScoringError | None, Path | None]:
    """(submission, problem, staged copy): the copy scored, and why it cannot be scored if so."""
    if folder is None:
        return None, None, None
    try:
        staged = stage(folder, staging / "submission", suite.limits.submission_mb, suite.limits.submission_files)
    except ScoringError as failure:
        return None, failure, None
    try:
        return load_submission(staged), None, staged
    except SubmissionError as exc:
        return None, ScoringError("invalid-submission", reasons.sanitise_problems(exc.problems),
                             "; ".join(exc.problems)), staged


def _payload(sub: Submission) -> dict[str, Any]:
    return {"kind": sub.kind, "folder": str(sub.folder), "policies": sub.policies, "entry_point": sub.entry_point,
            "holds": sub.holds}


def score_tasks(tasks: list[dict[str, Any]], workers: int, task_fn=score_task) -> list[dict[str, Any]]:
    """Run scoring tasks (one per scenario; in ``workers`` processes), ``task_fn`` each (default
    :func:`score_task`); stop starting new ones after the first failure. A worker
    process that dies (``BrokenProcessPool``) is its task's recorded failure."""
    if workers <= 1:
        results = []
        for task in tasks:
            results.append(task_fn(task))
            _log_done(results[-1], len(results), len(tasks))
            if results[-1]["status"] != "complete":
                break
        return results
    results: list[dict[str, Any]] = []
    pending: dict[Any, dict[str, Any]] = {}
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        queue = list(tasks)
        while queue or pending:
            while queue and len(pending) < workers and not any(r["status"] != "complete" for r in results):
                task = queue.pop(0)
                pending[pool.submit(task_fn, task)] = task
            if not pending:
                break
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                task = pending.pop(future)
                try:
                    results.append(future.result())
                except Exception as exc:  # noqa: BLE001 - e.g. BrokenProcessPool
                    failure = ScoringError("scorer-error", f"a scoring worker process failed ({_name(exc)})",
                                      traceback.format_exc())
                    results.append(_failed(task, failure, None, 0))
                _log_done(results[-1], len(results), len(tasks))
            if any(r["status"] != "complete" for r in results):
                queue.clear()
    return results


def _log_done(result: dict[str, Any], k: int, n: int) -> None:
    logger.info("scenario %d/%d %s: %s, %d episodes", k, n, result["scenario"], result["status"], result["episodes"])


def _run_ray(shared: dict[str, Any], suite: Suite, scenarios: tuple[str, ...], seeds: tuple[int, ...],
             staged: Path | None, conn, address: str) -> list[dict[str, Any]]:
    """Every (scenario, seed) episode as a Ray task (:func:`episode_task`); this process writes each
    finished episode to the database in its own transaction, as :func:`score_task` does. The first
    failure stops the run (the tasks not yet finished are cancelled); a task whose worker dies or
    that runs past :func:`task_timeout` is run once more, then recorded as that episode's failure."""
    archive = _pack(staged) if staged is not None else None
    tasks = [{"suite": suite, "scenario": sid, "seed": seed, "index": i, "submission": shared["submission"],
              "archive": archive, "jail": shared["jail"]} for sid in scenarios for i, seed in enumerate(seeds)]
    done = dict.fromkeys(scenarios, 0)
    base = {k: shared[k] for k in ("db", "run_id")}
    outcomes = run_tasks(episode_task, tasks, ray=address, retries=1, timeout_s=task_timeout(suite))
    try:
        for outcome in outcomes:
            task = tasks[outcome.index]
            sid, result = task["scenario"], outcome.value
            if outcome.error is not None:
                result = {"status": "failed", "category": "scorer-error",
                          "detail": "a scoring task failed on the Ray cluster", "raw": outcome.error}
            if result["status"] != "complete":
                failure = ScoringError(result["category"], result["detail"], result.get("raw", ""))
                failure.output = result.get("output", "")
                return [_failed({**base, "scenario": sid}, failure, task["index"], done[sid])]
            store.add_episode(conn, shared["run_id"], sid, task["seed"], composite(result["metrics"]),
                              result["metrics"])
            done[sid] += 1
    finally:
        outcomes.close()
    return [{"scenario": sid, "status": "complete", "reason": None, "episodes": n} for sid, n in done.items()]


def task_timeout(suite: Suite) -> float:
    """Wall seconds one episode task may run on Ray: the policy's budget plus its start-up, plus
    10 minutes for the simulation itself."""
    return suite.limits.episode_seconds + suite.limits.startup_seconds + 600.0


def episode_task(task: dict[str, Any]) -> dict[str, Any]:
    """One episode (runs in any process, e.g. a Ray worker): ``{"status": "complete", "metrics": ...}``
    or ``{"status": "failed", "category", "detail", "raw", "output"}``. The submission travels as an
    archive of its staged copy, unpacked into a private temporary folder; nothing is written to the
    database here."""
    sid, suite = task["scenario"], task["suite"]
    scratch = Path(tempfile.mkdtemp(prefix="lb-task-"))
    env = None
    try:
        submission = task["submission"]
        if task["archive"] is not None:
            submission = {**submission, "folder": str(_unpack(task["archive"], scratch / "submission"))}
        env = ma.parallel_env(sid, **env_overrides(suite, sid))
        box = Jail(**task["jail"]) if task.get("jail") else None
        metrics = _episode(env, submission, box, suite, task["index"], task["seed"])
        return {"status": "complete", "metrics": metrics}
    except ScoringError as failure:
        return {"status": "failed", "category": failure.category, "detail": failure.detail, "raw": failure.raw,
                "output": getattr(failure, "output", "")}
    except Exception as exc:  # noqa: BLE001 - the scorer's own failure, recorded
        return {"status": "failed", "category": "scorer-error", "detail": f"{_name(exc)} while scoring the episode",
                "raw": traceback.format_exc()}
    finally:
        if env is not None:
            env.close()
        shutil.rmtree(scratch, ignore_errors=True)


def _pack(folder: Path) -> bytes:
    """The staged submission (regular files only) as an uncompressed tar archive."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(folder, arcname=".")
    return buf.getvalue()


def _unpack(archive: bytes, dest: Path) -> Path:
    dest.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r") as tar:
        tar.extractall(dest, filter="data")
    return dest


def score_references(*, suite: Suite | None = None, split: str = "dev", db: str | Path, workers: int = 1,
                     test_seeds: tuple[int, ...] | None = None, only: tuple[str, ...] = (),
                     ray: str | None = None, progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Score the suite's references (the no-recovery reference and the frozen baselines). References
    are the suite's own code (the expert imports this project), so they run trusted: unsandboxed,
    under the same limits. ``progress`` as in :func:`score`, over all of them."""
    suite = suite or load_suite()
    out = {}
    for name in only or tuple(suite.references):
        if name not in suite.references:
            raise ConfigError(f"no reference {name!r} in the suite; references: {', '.join(suite.references)}")
        folder = suite.reference_dir(name)
        out[name] = score(folder, suite=suite, split=split, db=db, workers=workers, test_seeds=test_seeds,
                          reference=name, trusted=True, ray=ray, progress=progress)
    return out
