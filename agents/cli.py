"""The ``pz-train`` and ``pz-eval`` command lines, torch-free: ``--help`` and argument errors answer
at once, and torch is imported only once the arguments are good (it takes seconds to load).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from agents import ALGOS

RUN_FILES = ("log.csv", "config.json", "checkpoints")  # what marks a folder as a pz-train run
# what a run writes, removed by --overwrite (nothing else in the folder is touched)
RUN_OUTPUTS = (*RUN_FILES, "imitation.json", "validation.json", "curves.png", "eval.jsonl", "policy.pt2",
               "render.gif", "render.mp4")


def parse_train_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pz-train", description="Train the TS2RLA recovery controller.")
    parser.add_argument("--algo", required=True, choices=ALGOS)
    parser.add_argument("--scenario", required=True, help="a scenario id, e.g. merge_1 (see list_scenarios())")
    parser.add_argument("--frames", type=int, help="total frames to collect: env steps, or decisions with hold > 1 "
                        "(default: the config's, per family)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="env processes collecting in parallel")
    parser.add_argument("--ray", metavar="ADDRESS", help="collect on --workers Ray workers: 'auto' (a running "
                        "cluster, else a local one) or HOST:PORT of a Ray head (pip install 'mixedautonomy[ray]')")
    parser.add_argument("--out", type=Path, help="run folder (default: runs/<scenario>__<algo>__<seed>__<time>)")
    parser.add_argument("--config", type=Path, help="a TOML file overriding configs/train/<algo>.toml and the "
                        "family's configs/train/families/<family>.toml")
    parser.add_argument("--no-family-defaults", action="store_true", help="leave out the scenario family's "
                        "training defaults (configs/train/families/<family>.toml): the algo's alone")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (falls back to the CPU without CUDA)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint "
                        "(same --config, --frames and --seed; a finished run is not trained again)")
    parser.add_argument("--overwrite", action="store_true", help="train afresh in an --out that holds a run, "
                        "deleting that run's files (" + ", ".join(RUN_OUTPUTS) + "); other files stay")
    args = parser.parse_args(argv)
    if args.resume and args.out is None:
        parser.error("--resume needs --out: the run folder to continue")
    if args.resume and args.overwrite:
        parser.error("--resume continues the run in --out, --overwrite deletes it: give one of them")
    held = [name for name in RUN_FILES if args.out is not None and (args.out / name).exists()]
    if held and not (args.resume or args.overwrite):  # refused before anything is written: nothing is lost
        parser.error(f"{args.out} already holds a run ({', '.join(held)}); pass --resume to continue it, "
                     "--overwrite to replace it, or choose another --out")
    if args.frames is not None and args.frames <= 0:
        parser.error(f"--frames must be a positive number of env steps, got {args.frames}")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    return args


def parse_eval_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="pz-eval", description="Evaluate a recovery controller.")
    parser.add_argument("checkpoint", nargs="?", type=Path,
                        help="a pz-train checkpoint (.pt) or pz-export program (.pt2); omit with --algo none/expert")
    parser.add_argument("--algo", choices=(*ALGOS, "none", "expert"),
                        help="check the checkpoint's algo; 'none' is the no-recovery reference, 'expert' the "
                             "hand-written expert reference")
    parser.add_argument("--scenario", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="first seed; episodes use seed, seed+1, ...")
    parser.add_argument("--out", type=Path, default=Path("eval.jsonl"))
    parser.add_argument("--noise", type=float, default=0.01, help="sensor noise sigma in m/s^2 (paper: 0.01)")
    parser.add_argument("--render", type=Path, help="write the first episode with a recovery window (else the first "
                        "with a fault, else the first) as an animated GIF, and an MP4 beside it with imageio-ffmpeg")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--workers", type=int, default=1, help="local processes running episodes in parallel")
    parser.add_argument("--ray", metavar="ADDRESS", help="run the episodes as Ray tasks: 'auto' (a running "
                        "cluster, else a local one) or HOST:PORT of a Ray head (pip install 'mixedautonomy[ray]')")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.algo in ("none", "expert") and args.checkpoint is not None:
        parser.error(f"--algo {args.algo} evaluates a reference controller: give no checkpoint")
    if args.algo not in ("none", "expert") and args.checkpoint is None:
        parser.error("give a checkpoint, or --algo none / --algo expert for a reference controller")
    if args.episodes <= 0:
        parser.error(f"--episodes must be > 0, got {args.episodes}")
    return args


def _quiet_known_warnings() -> None:
    """TorchRL warns on every run that it was tested with another PettingZoo version; ours is pinned
    in requirements/lock.txt and tested here (a process-wide filter: the commands' own, not the library's)."""
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested using version", category=UserWarning)


def train_main(argv: list[str] | None = None) -> None:
    """The pz-train command."""
    args = parse_train_args(argv)
    _quiet_known_warnings()
    from agents.train import train

    train(args)


def eval_main(argv: list[str] | None = None) -> None:
    """The pz-eval command."""
    args = parse_eval_args(argv)
    _quiet_known_warnings()
    from agents.evaluate import run_cli

    run_cli(args)
