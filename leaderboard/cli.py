"""pz-leaderboard: score submissions, score the references, show and render the leaderboard.

    pz-leaderboard score SUBMISSION_DIR [--split dev|test|unseen] [--workers N | --ray ADDRESS] [--trusted]
    pz-leaderboard baselines [--split ...] [--workers N | --ray ADDRESS] [--only none ppo ppo-attn]
    pz-leaderboard show [--split dev]
    pz-leaderboard render --out DIR [--splits dev unseen] [--records DIR]
    pz-leaderboard export --out DIR [--splits dev unseen]
    pz-leaderboard validate SUBMISSION_DIR

Common options: ``--db FILE`` (default leaderboard.sqlite), ``--suite FILE`` (default
configs/leaderboard/suite.toml), ``--test-seeds FILE`` (or $MIXEDAUTONOMY_TEST_SEEDS).

``export`` writes the board's inputs (the runs it shows and their scored episodes, public fields only;
never the test split) as files to commit, e.g. ``leaderboard/records/``; ``render --records DIR``
rebuilds the board from such a folder instead of the database, byte for byte the same
(:mod:`leaderboard.records`).

``score`` runs the submission in the bubblewrap sandbox (``leaderboard/README.md``); it stops with
exit status 2 before recording anything when bwrap is missing or cannot build the sandbox here.
``--trusted`` skips the sandbox: only for a submission you trust (your own, on your machine). The
references (``baselines``) are the suite's own code and always run trusted. ``--ray auto|HOST:PORT``
runs every episode as a Ray task (``mixedautonomy_env.scaleout``); only this process writes the database.

Exit status: 0 on success; 1 when a scored run failed (``score``, ``baselines``: the run is still
recorded in the database, its reason is printed to stderr; the raw detail is in the operator log,
``DB.operator.log``); 2 for a bad config or submission folder, no sandbox, or an unreachable --ray address.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from leaderboard import board, reasons, records, scoring, store
from leaderboard.sandbox import SandboxUnavailableError
from leaderboard.submission import SubmissionError, load_submission
from leaderboard.suite import SPLITS, Suite, load_suite, read_test_seeds
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.scaleout import ScaleOutError


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", type=Path, default=Path("leaderboard.sqlite"), help="the results database")
    p.add_argument("--suite", type=Path, help="a suite TOML (default: configs/leaderboard/suite.toml)")
    p.add_argument("--test-seeds", type=Path, help="the operator's private test-split seeds (leaderboard/README.md)")


def _ray(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", metavar="ADDRESS", help="score every episode as a Ray task: 'auto' (a running cluster, "
                   "else a local one) or HOST:PORT of a Ray head (pip install 'mixedautonomy[ray]')")


def _quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar (episodes scored, on stderr)")


@contextlib.contextmanager
def _bar(args: argparse.Namespace, episodes: int) -> Iterator[Callable[[int], None]]:
    """A progress bar over ``episodes`` episodes (tqdm, on stderr; off with --quiet)."""
    from tqdm import tqdm

    bar = tqdm(total=episodes, unit="episode", disable=args.quiet, dynamic_ncols=True)
    try:
        yield bar.update
    finally:
        bar.close()


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="pz-leaderboard", description="The mixedautonomy leaderboard.")
    sub = top.add_subparsers(dest="command", required=True)
    p = sub.add_parser("score", help="score a submission folder")
    p.add_argument("submission", type=Path)
    p.add_argument("--split", choices=SPLITS, default="dev")
    p.add_argument("--workers", type=int, default=1)
    _ray(p)
    p.add_argument("--trusted", action="store_true",
                   help="run the policy without the sandbox (only for a submission you trust)")
    _quiet(p)
    _common(p)
    p = sub.add_parser("baselines", help="score the references (no recovery, ppo, ppo-attn)")
    p.add_argument("--split", choices=SPLITS, default="dev")
    p.add_argument("--workers", type=int, default=1)
    _ray(p)
    p.add_argument("--only", nargs="+", default=())
    _quiet(p)
    _common(p)
    p = sub.add_parser("show", help="print the ranked table")
    p.add_argument("--split", choices=SPLITS, default="dev")
    _common(p)
    p = sub.add_parser("render", help="write leaderboard.md, index.html and plots")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--splits", nargs="+", choices=SPLITS, default=["dev", "unseen"])
    p.add_argument("--records", type=Path, help="render from a folder written by 'export' instead of the database")
    _common(p)
    p = sub.add_parser("export", help="write the board's runs and episodes as files (for render --records)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--splits", nargs="+", choices=records.EXPORTABLE, default=["dev", "unseen"])
    _common(p)
    p = sub.add_parser("validate", help="check a submission's manifest and files")
    p.add_argument("submission", type=Path)
    return top


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # each scenario as it finishes
    try:
        failed = _dispatch(args)
    except (ConfigError, SubmissionError, SandboxUnavailableError, ScaleOutError) as exc:
        print(f"pz-leaderboard: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    if failed:
        for run_id, reason in failed:
            print(f"pz-leaderboard: error: run {run_id} failed: {reason}", file=sys.stderr)
        raise SystemExit(1)


def _dispatch(args: argparse.Namespace) -> list[tuple[int, str]]:
    """Run a command; return the (run id, reason) of every scored run that failed."""
    failed: list[tuple[int, str]] = []
    if args.command == "validate":
        sub = load_submission(args.submission)
        print(f"{sub.name}: valid {sub.kind} submission ({', '.join(sub.families())})")
        return failed
    suite = load_suite(args.suite)
    seeds = read_test_seeds(args.test_seeds) or None
    if args.command == "score":
        if not args.submission.is_dir():  # a mistyped path: nothing recorded, no database created
            what = "a file, not a folder" if args.submission.exists() else "no such folder"
            raise SubmissionError(args.submission, [f"{what}; pass the folder that holds submission.toml"])
        with _bar(args, _episodes(suite, args.split, seeds)) as progress:
            run = scoring.score(args.submission, suite=suite, split=args.split, db=args.db, workers=args.workers,
                                test_seeds=seeds, trusted=args.trusted, ray=args.ray, progress=progress)
        failed += _report(args.db, run)
    elif args.command == "baselines":
        names = tuple(args.only) or tuple(suite.references)
        with _bar(args, len(names) * _episodes(suite, args.split, seeds)) as progress:
            runs = scoring.score_references(suite=suite, split=args.split, db=args.db, workers=args.workers,
                                            test_seeds=seeds, only=tuple(args.only), ray=args.ray,
                                            progress=progress)
        for run in runs.values():
            failed += _report(args.db, run)
    elif args.command == "show":
        conn = store.connect(args.db)
        store.reap_dead(conn)
        print(board.text_table(board.standings(conn, suite, args.split)))
    elif args.command == "export":
        if not args.db.is_file():  # store.connect would create an empty one
            raise ConfigError(f"export: no database {args.db}")
        conn = store.connect(args.db)
        store.reap_dead(conn)
        for path in records.export(conn, suite, tuple(args.splits), args.out):
            print(path)
    else:
        if args.records is not None:
            conn = records.load(args.records, suite, tuple(args.splits))
        else:
            conn = store.connect(args.db)
            store.reap_dead(conn)
        for path in board.render(conn, suite, tuple(args.splits), args.out):
            print(path)
    return failed


def _episodes(suite: Suite, split: str, seeds: tuple[int, ...] | None) -> int:
    """Episodes one run of the split scores: its scenarios x its seeds."""
    return len(suite.scenarios(split)) * len(suite.seeds(split, seeds))


def _report(db: Path, run_id: int) -> list[tuple[int, str]]:
    """Print one run's outcome; return [(run id, reason)] if it did not complete, else []."""
    conn = store.connect(db)
    name, status, reason = conn.execute("SELECT name, status, reason FROM runs WHERE id = ?", (run_id,)).fetchone()
    n = conn.execute("SELECT COUNT(*) FROM episodes WHERE run_id = ?", (run_id,)).fetchone()[0]
    reason = reasons.public(reason)
    print(f"run {run_id}: {name} {status}, {n} episodes" + (f" - {reason}" if reason else ""))
    if status != "complete":
        reason = f"{reason} (details: {reasons.log_path(db)})"
    return [] if status == "complete" else [(run_id, f"{name}: {reason or status}")]


if __name__ == "__main__":
    main()
