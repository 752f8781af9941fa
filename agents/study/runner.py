"""Running a study: a plan's training and evaluation tasks, the subprocess scheduler (:class:`Study`:
``--workers`` pz-train / pz-eval processes at once, resumable) and its CPU-time accounting (the estimate,
each subprocess's CPU time from ``os.wait4``, ``OUT/cost.json``)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from agents.records import candidates, read_records, remove_records
from agents.study.files import atomic_write
from agents.study.plan import (
    DEFAULT_TRAIN_EVAL_EPISODES,
    VARIANT_SEP,
    Plan,
    PlanError,
    base_algo,
    check_train_config,
    toml_dumps,
)
from agents.study.report import write_report

RAY_TRAIN_WORKERS = 1  # Ray actors per pz-train under --ray: one, so that trainings running at once can never
                       # each hold part of what they need on a small cluster and wait for the rest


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
        """Where the study writes a (system, variant)'s records; committed ones are this path + ``.gz``
        (``agents.records``: the readers and :meth:`eval_done` take either, the plain file first)."""
        return self.eval_dir / variant / f"{system}.jsonl"

    def eval_done(self, system: str, variant: str, checkpoint: Path | None = None) -> bool:
        """Complete: every planned seed once, this variant only, and (with ``checkpoint``) the checkpoint
        exists; the records plain or gzipped. A retrained run deletes its evaluation files in both forms
        first (:meth:`train_task`), so a file never scores an older checkpoint; file times are not
        compared, as a fresh clone sets them all anew."""
        try:
            records = read_records(self.eval_file(system, variant))
        except (OSError, ValueError, EOFError):  # missing, unreadable, not JSON, a truncated .gz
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
        cmd = [sys.executable, "-m", "agents.train", "--algo", base_algo(run.algo), "--scenario", run.variant,
               "--frames", str(frames), "--seed", str(run.seed), "--out", str(self.run_dir(run)), "--quiet", "--resume"]
        config = self.train_config_path(p.families[run.variant], run.algo)
        if config is not None:
            cmd += ["--config", str(config)]
        if not p.family_defaults:
            cmd.append("--no-family-defaults")
        if self.ray is not None:
            cmd += ["--ray", self.ray, "--workers", str(RAY_TRAIN_WORKERS)]
        fam = p.families[run.variant]
        own_eval = int(p.algo_train_config(fam, run.algo).get("eval_episodes", DEFAULT_TRAIN_EVAL_EPISODES))
        est = (p.cost.train_startup_s + frames / p.cost.frames_per_s(run.variant, fam)
               + own_eval * p.cost.episode(run.variant, fam))

        def prepare() -> None:  # a run killed half-way continues from its last checkpoint (--resume), unscored
            if self.run_dir(run).exists() and not (self.run_dir(run) / "checkpoints" / "last.pt").is_file():
                shutil.rmtree(self.run_dir(run))
            for variant in self.eval_targets(run):  # the old checkpoint's scores, plain or gzipped
                remove_records(self.eval_file(run.system, variant))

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
            head = [str(checkpoint), "--algo", base_algo(algo)] if checkpoint is not None else ["--algo", algo]
            cmds.append([sys.executable, "-m", "agents.evaluate", *head, "--scenario", *variants,
                         "--episodes", str(count), "--seed", str(first), "--out", str(tmp), "--quiet",
                         *(["--ray", self.ray] if self.ray is not None else [])])
            tmp_files.append(tmp)
        fam = p.families[variants[0]]
        episodes = len(variants) * len(p.eval_seeds)
        est = len(cmds) * p.cost.eval_startup_s + sum(len(p.eval_seeds) * p.cost.episode(v, fam) for v in variants)

        def prepare() -> None:
            for t in tmp_files:
                t.unlink(missing_ok=True)

        def finish() -> None:
            records = [r for t in tmp_files for r in read_records(t)]
            for v in variants:
                rows = [r for r in records if r.get("scenario") == v]
                if sorted(r["seed"] for r in rows) != sorted(p.eval_seeds):
                    raise RuntimeError(f"pz-eval gave {len(rows)} records for {v}, expected {len(p.eval_seeds)}")
                atomic_write(self.eval_file(system, v), "".join(json.dumps({**r, "system": system}) + "\n"
                                                               for r in rows))
                candidates(self.eval_file(system, v))[1].unlink(missing_ok=True)  # no stale .gz beside it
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

    def train_config_path(self, family: str, algo: str | None = None) -> Path | None:
        """The --config file of a family's pz-train runs: ``train_config.toml``, or
        ``train_config__<family>.toml`` where the plan has a ``[train_config.<family>]`` table; None
        when the plan sets nothing. An algo variant ``ALGO+NAME`` has its own,
        ``train_config__<family>__<NAME>.toml``."""
        if algo is not None and (name := algo.partition(VARIANT_SEP)[2]):
            return self.out / f"train_config__{family}__{name}.toml"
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
        configs = {(f, a): self.train_config_path(f, a) for f in self.plan.plan_families for a in self.plan.algos}
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:  # checked before anything is written
            for (family, algo), path in configs.items():
                if path is not None:
                    probe = Path(tmp) / path.name
                    probe.write_text(toml_dumps(self.plan.algo_train_config(family, algo)))
                    check_train_config(self.plan, probe, family, algo)
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write(marker, json.dumps(record, indent=2) + "\n")
        for (family, algo), path in configs.items():
            if path is not None:
                atomic_write(path, toml_dumps(self.plan.algo_train_config(family, algo)))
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
