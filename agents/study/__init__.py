"""pz-study: rerun the TS2RLA paper's study on our suite and mark each of its claims.

    pz-study [--plan FILE|NAME] [--out DIR] [--workers N] [--ray [ADDRESS]] [--resume] [--dry-run]

A plan (``configs/study/paper.toml``, the full study; ``configs/study/smoke.toml``, a tiny one) fixes
the seen and unseen variants, the algos, training seeds, frames per run, held-out evaluation seeds,
the references and the output folder (and ``[algo_variants.NAME]`` tables: ``ALGO+NAME`` in ``algos``
trains ALGO with that table over the plan's train config, to compare two configs of one algo). The study

1. trains every (algo, seen variant, training seed) with ``pz-train`` (a subprocess each; ``--workers``
   run at once); a run whose folder holds ``checkpoints/final.pt`` is done and never repeated;
2. evaluates every trained checkpoint on its variant and its family's unseen variants, and the
   references (``none``, ``expert``) on every variant, with ``pz-eval`` on the plan's evaluation
   seeds: one JSON-lines file per (system, variant) under ``OUT/eval/<variant>/<system>.jsonl``,
   written atomically and skipped when complete (a committed study's files are gzipped,
   ``<system>.jsonl.gz``: every reader takes either, ``agents.records``);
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

Modules, one concern each: :mod:`~agents.study.plan` (the plan and its cost model),
:mod:`~agents.study.runner` (tasks, the subprocess scheduler, CPU-time accounting),
:mod:`~agents.study.stats` (results and paired / pooled statistics), :mod:`~agents.study.claims` (the
paper's claims), :mod:`~agents.study.report` (tables and the claims table), :mod:`~agents.study.plots`,
:mod:`~agents.study.files` (atomic writes) and :mod:`~agents.study.cli` (the command). This package
re-exports their public names.
"""

from __future__ import annotations

from agents.study.claims import CLAIMS, LABELS, SEEN_METRICS, UNSEEN_METRICS, Claim
from agents.study.cli import main, parse_args
from agents.study.files import atomic_write
from agents.study.plan import (
    COST_KEYS,
    DEFAULT_EPISODE_S,
    DEFAULT_EVAL_STARTUP_S,
    DEFAULT_TRAIN_EVAL_EPISODES,
    DEFAULT_TRAIN_FRAMES_PER_S,
    DEFAULT_TRAIN_STARTUP_S,
    FAMILIES,
    PLAN_KEYS,
    REFERENCES,
    REQUIRED_KEYS,
    SYSTEM_ORDER,
    VARIANT_SEP,
    CostModel,
    Plan,
    PlanError,
    base_algo,
    check_train_config,
    load_plan,
    parse_plan,
    resolve_plan_path,
    toml_dumps,
)
from agents.study.plots import COLOURS, PLOT_METRICS, learning_curve, write_plots
from agents.study.report import (
    Report,
    Table,
    claims_table,
    comparison_table,
    equity_table,
    preservation_table,
    recovered_table,
    ttest_table,
    variants_table,
    write_report,
)
from agents.study.runner import RAY_TRAIN_WORKERS, Outcome, Study, Task, TrainRun, child_env, contiguous
from agents.study.stats import Stat, load_results, paired_arrays, paired_stat, pooled_stat, verdict

__all__ = [
    "CLAIMS", "COLOURS", "COST_KEYS", "DEFAULT_EPISODE_S", "DEFAULT_EVAL_STARTUP_S", "DEFAULT_TRAIN_EVAL_EPISODES",
    "DEFAULT_TRAIN_FRAMES_PER_S", "DEFAULT_TRAIN_STARTUP_S", "FAMILIES", "LABELS", "PLAN_KEYS", "PLOT_METRICS",
    "RAY_TRAIN_WORKERS", "REFERENCES", "REQUIRED_KEYS", "SEEN_METRICS", "SYSTEM_ORDER", "UNSEEN_METRICS", "VARIANT_SEP",
    "Claim", "CostModel", "Outcome", "Plan", "PlanError", "Report", "Stat", "Study", "Table", "Task", "TrainRun",
    "atomic_write", "base_algo", "check_train_config", "child_env", "claims_table", "comparison_table", "contiguous",
    "equity_table", "learning_curve", "load_plan", "load_results", "main", "paired_arrays", "paired_stat",
    "parse_args", "parse_plan", "pooled_stat", "preservation_table", "recovered_table", "resolve_plan_path",
    "toml_dumps", "ttest_table", "variants_table", "verdict", "write_plots", "write_report",
]
