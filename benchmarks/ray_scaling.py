"""Ray scale-out against the local paths, side by side in one run (issue 13).

Scoring: the leaderboard's scoring of a Python submission (the heuristic example, trusted, so the
sandbox is not what is measured) on a suite, in episodes/s: local ``workers`` 1 and 2 against a
local Ray cluster of 1 and 2 CPUs (``ray`` = its address; every episode a Ray task). Collection:
``pz-train``'s collector alone (no PPO updates), in frames/s: local ``--workers`` 1 and 2 against
``--ray`` with 1 and 2 Ray actors. Medians over ``--reps`` after one warm-up run each. Then the
per-task costs, and what a cluster of k nodes would give from them: the driver's own per-episode
cost (receiving a result and one SQLite transaction) and the learner's update time bound the scaling. Usage::

    python benchmarks/ray_scaling.py [--reps 3] [--suite tests/data/suite_small.toml] [--seeds 6]
                                     [--scenario grid_0] [--batches 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

import ray
import torch

from agents.config import load_train_config
from agents.train import Trainer
from leaderboard import scoring, store
from leaderboard.suite import load_suite

ROOT = Path(__file__).resolve().parent.parent
HEURISTIC = ROOT / "leaderboard" / "examples" / "heuristic"


def scoring_rate(suite, workers: int, ray_address: str | None) -> tuple[float, int]:
    """(episodes/s, episodes) of one scoring run of the heuristic example."""
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "b.sqlite"
        t0 = time.perf_counter()
        run = scoring.score(HEURISTIC, suite=suite, db=db, workers=workers, trusted=True, ray=ray_address)
        wall = time.perf_counter() - t0
        n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM episodes WHERE run_id = ?", (run,)).fetchone()[0]
    return n / wall, n


def collection_rate(scenario: str, workers: int, ray_address: str | None, batches: int,
                    per_batch: int) -> tuple[float, float]:
    """(frames/s of collection alone after the first batch, seconds of one PPO update on a batch)."""
    cfg = load_train_config("ppo-attn", overrides={"frames": per_batch * (batches + 1),
                                                   "frames_per_batch": per_batch})
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, scenario, 0, Path(tmp), workers=workers, quiet=True, ray=ray_address)
        collector = trainer.collector()
        it = iter(collector)
        data = next(it)  # start-up (workers, envs, twins of the first seeds) not counted
        t0 = time.perf_counter()
        frames = 0
        for _ in range(batches):
            frames += next(it).numel()
        rate = frames / (time.perf_counter() - t0)
        t1 = time.perf_counter()
        trainer.update(data)
        update_s = time.perf_counter() - t1
        collector.shutdown()
    return rate, update_s


def driver_cost_s(n: int = 200) -> float:
    """Seconds the driver spends per episode on the database (one transaction, as in scoring)."""
    with tempfile.TemporaryDirectory() as tmp:
        conn = store.connect(Path(tmp) / "b.sqlite")
        run = store.start_run(conn, name="bench", kind="submission", algorithm="-", digest="-", split="dev",
                              suite_version="-", versions={}, info={})
        metrics = {"mean_speed_kmh": 40.0, "crashes": 0, "outflow_vph": 1000.0}
        t0 = time.perf_counter()
        for i in range(n):
            store.add_episode(conn, run, "grid_0", i, 0.5, metrics)
        return (time.perf_counter() - t0) / n


def median_of(fn, reps: int) -> float:
    """Median of ``reps`` calls after one warm-up call (process pools, Ray workers, network caches)."""
    fn()
    return statistics.median(fn() for _ in range(reps))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--suite", type=Path, default=ROOT / "tests" / "data" / "suite_small.toml")
    parser.add_argument("--scenario", default="grid_0", help="the collection benchmark's scenario")
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--frames-per-batch", type=int, default=1000)
    parser.add_argument("--seeds", type=int, default=6, help="dev seeds per scenario (1..N)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    suite = dataclasses.replace(load_suite(args.suite), dev_seeds=tuple(range(1, args.seeds + 1)))
    rows = []
    for k in (1, 2):
        local = median_of(lambda k=k: scoring_rate(suite, k, None)[0], args.reps)
        local_c = median_of(lambda k=k: collection_rate(args.scenario, k, None, args.batches,
                                                         args.frames_per_batch)[0], args.reps)
        ray.init(num_cpus=k, include_dashboard=False, logging_level="WARNING")
        try:
            on_ray = median_of(lambda k=k: scoring_rate(suite, 1, "auto")[0], args.reps)
            on_ray_c = median_of(lambda k=k: collection_rate(args.scenario, k, "auto", args.batches,
                                                              args.frames_per_batch)[0], args.reps)
        finally:
            ray.shutdown()
        rows.append((k, local, on_ray, local_c, on_ray_c))
    _, update_s = collection_rate(args.scenario, 1, None, 1, args.frames_per_batch)
    episodes = scoring_rate(suite, 1, None)[1]
    db_s = driver_cost_s()
    print(f"suite {suite.path}: {episodes} episodes per scoring run; collection on {args.scenario}, "
          f"{args.batches} batches of {args.frames_per_batch} frames; medians of {args.reps}\n")
    print("| workers | scoring local ep/s | scoring Ray ep/s | local / Ray | collection local frames/s "
          "| collection Ray frames/s | local / Ray |")
    print("|---|---|---|---|---|---|---|")
    for k, a, b, c, d in rows:
        print(f"| {k} | {a:.2f} | {b:.2f} | {a / b:.2f} | {c:.0f} | {d:.0f} | {c / d:.2f} |")
    per_task = 1 / rows[0][2]
    per_frame = 1 / rows[0][4]
    print(f"\nper Ray task (1 CPU): {per_task:.2f} s per scoring episode, {per_frame * 1e3:.2f} ms per collected "
          f"frame; driver: {db_s * 1e3:.2f} ms per episode written; learner: {update_s:.2f} s per "
          f"{args.frames_per_batch}-frame update")
    print("\nprojection for k nodes of c CPUs (n = k*c tasks at once), from these costs:")
    print(f"  scoring: n / {per_task:.2f} episodes/s, until the driver's {db_s * 1e3:.2f} ms per episode binds at "
          f"n = {per_task / db_s:.0f} CPUs")
    bound = args.frames_per_batch / update_s
    print(f"  training (sync: collect, then update): frames/s = B / (B*{per_frame * 1e3:.2f} ms / n + {update_s:.2f} s)"
          f" -> at most {bound:.0f} frames/s however many CPUs (the learner); half of that at "
          f"n = {per_frame * args.frames_per_batch / update_s:.1f}")


if __name__ == "__main__":
    main()
