"""The pz-study command line: its arguments, SIGTERM taken as an interrupt (the study stops its
subprocesses), and a plan or Ray error as exit status 2."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from agents.study.plan import PlanError, load_plan
from agents.study.report import write_report
from agents.study.runner import RAY_TRAIN_WORKERS, Study
from mixedautonomy_env.scaleout import ScaleOutError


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
