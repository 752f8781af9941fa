"""pz-eval: score a checkpoint (or the no-recovery reference) on scenarios and fixed seeds.

    pz-eval CHECKPOINT --scenario ID [ID ...] [--episodes K] [--seed S] [--out FILE.jsonl]
            [--noise SIGMA] [--render FILE.gif] [--device cpu|cuda]
    pz-eval --algo none|expert --scenario ID [ID ...] ...
    pz-eval POLICY.pt2 ... [--workers N | --ray auto|HOST:PORT]

Each episode runs the scenario's default fault schedule plus the paper's sensor noise (sigma 0.01
m/s^2; ``--noise 0`` switches it off) under the act-only-on-faults gate, with deterministic actions.
A policy trained on one variant evaluates on any variant of its family (the paper's unseen
scenarios). ``--algo none`` is the no-recovery reference: CAVs on SUMO's car-following, lights on
their own programmes. ``--algo expert`` runs the hand-written expert references
(``mixedautonomy_env.experts``: max-pressure lights, incident-aware CAVs) under the same gate.
Writes one JSON record per episode and prints a summary table. ``--workers N`` runs the episodes in
N local processes and ``--ray ADDRESS`` as Ray tasks; the records are the same as with one process.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mixedautonomy_env as ma
from agents import ALGOS
from agents.checkpoint import CheckpointError, actor_from_checkpoint, checkpoint_hold, load_checkpoint
from agents.cli import parse_eval_args
from agents.export import META
from agents.policy import ExportablePolicy, actions_from_tensors, observations_to_tensors
from mixedautonomy_env.config import ConfigError
from mixedautonomy_env.experts import expert_for
from mixedautonomy_env.protocol import Policy, evaluation_overrides, run_episode
from mixedautonomy_env.scaleout import ScaleOutError, run_tasks

SUMMARY = ("crashes", "ttr_s", "nsr", "unrecovered", "mean_speed_kmh", "outflow_vph", "co2_g_per_km",
           "episode_return")


class CheckpointPolicy:
    """A trained actor as a PettingZoo policy: observation dict -> action dict, deterministic.

    ``source`` is a :func:`load_policy_source` result: a checkpoint's state, or an exported ``.pt2``
    program (its bytes), which gives the same actions. ``hold`` is the decision interval it was
    trained with (env steps; the protocol's ``run_episode(..., hold=...)``)."""

    def __init__(self, source: dict, device: str = "cpu") -> None:
        self.device = torch.device(device)
        if source.get("kind") == "pt2":
            self.module = torch.export.load(io.BytesIO(source["program"])).module().to(self.device)
            self.hold = int(source.get("hold", 1))
        else:  # a load_policy_source() result, or a checkpoint's state itself
            state = source["state"] if source.get("kind") == "checkpoint" else source
            self.module = ExportablePolicy(actor_from_checkpoint(state), *state["action_bounds"]).to(self.device)
            self.hold = checkpoint_hold(state)

    @torch.no_grad()
    def __call__(self, obs: dict[str, np.ndarray], n_cav: int, n_tl: int) -> dict:
        cav, tl = observations_to_tensors(obs, n_cav, n_tl)
        accel, switch = self.module(cav.to(self.device), tl.to(self.device))
        return actions_from_tensors(accel.cpu(), switch.cpu(), n_cav, n_tl)


def load_policy_source(path: str | Path, algo: str | None = None) -> dict[str, Any]:
    """A trained policy to evaluate, as plain data that travels to worker processes: a pz-train
    checkpoint (``.pt``) or a ``pz-export`` program (``.pt2``). Keys: ``kind`` ("checkpoint" or "pt2"),
    ``algo``, ``family``, ``scenario`` and ``state`` or ``program`` (the file's bytes). ``algo``, when
    given, must match the policy's; :class:`CheckpointError` says what is wrong otherwise."""
    path = Path(path)
    if path.suffix == ".pt2":
        try:
            extra = {META: ""}
            torch.export.load(path, extra_files=extra)
            meta = json.loads(extra[META])
        except Exception as exc:  # noqa: BLE001 - any unreadable program
            raise CheckpointError(f"{path} is not a pz-export program ({type(exc).__name__}: {exc}); "
                                  "export one with: pz-export CHECKPOINT OUT.pt2") from None
        if algo is not None and meta["algo"] != algo:
            raise CheckpointError(f"{path} holds a {meta['algo']} policy, not {algo}")
        return {"kind": "pt2", "algo": meta["algo"], "family": meta["family"], "scenario": meta["scenario"],
                "hold": int(meta.get("hold", 1)), "program": path.read_bytes()}
    state = load_checkpoint(path, algo=algo)
    return {"kind": "checkpoint", "algo": state["algo"], "family": state["family"], "scenario": state["scenario"],
            "state": state}


def episode_policy(env: ma.MixedAutonomyEnv, policy: CheckpointPolicy | None, expert: bool) -> Policy | None:
    """The policy in the protocol's form (observations -> actions) for one env: a checkpoint's, the
    expert reference's, or None (no recovery)."""
    if expert:
        return expert_for(env)
    if policy is None:
        return None
    n_cav = env.config.control.cav_slots
    n_tl = len(env.possible_agents) - n_cav
    return lambda obs: policy(obs, n_cav, n_tl)


def evaluate(checkpoint: str | Path | None, scenarios: Iterable[str], seeds: Iterable[int], *,
             algo: str | None = None, noise: float = 0.01, render: Path | None = None,
             device: str = "cpu", workers: int = 1, ray: str | None = None,
             progress: Callable[[int], None] | None = None) -> list[dict]:
    """Per-episode records of a checkpoint or ``.pt2`` program (or ``checkpoint=None``: the
    no-recovery reference, or the expert reference with ``algo="expert"``), in (scenario, seed) order.

    ``workers`` > 1 spreads the episodes over that many local processes, ``ray`` over a Ray cluster
    (see :mod:`mixedautonomy_env.scaleout`); the records are the same either way. ``render`` needs
    the episodes in this process (``workers=1``, no ``ray``); it animates the first scenario's first
    episode with a recovery window (see :class:`RenderChoice`). ``progress(n)`` is called as blocks of
    ``n`` episodes finish (blocks of a few episodes, one with ``render``), e.g. to move a progress bar."""
    source = load_policy_source(checkpoint, algo) if checkpoint is not None else None
    scenarios, seeds = list(scenarios), list(seeds)
    for sid in scenarios:
        family = ma.load_scenario(sid).family
        if source is not None and source["family"] != family:
            raise CheckpointError(f"{checkpoint} was trained on the {source['family']} family ({source['scenario']});"
                                  f" it cannot drive {sid} ({family})")
    if render is not None and (workers > 1 or ray is not None):
        raise ValueError("--render picks and writes an episode from this process: use it without --workers/--ray")
    base = {"source": source, "expert": algo == "expert", "noise": noise, "device": device,
            "checkpoint": str(checkpoint) if checkpoint else None}
    tasks = [{**base, "scenario": sid, "seeds": chunk, "render": render if i == 0 and j == 0 else None}
             for i, sid in enumerate(scenarios)
             for j, chunk in enumerate(_chunks(seeds, workers, ray, whole=render is not None and i == 0))]
    out: dict[int, list[dict]] = {}
    for outcome in run_tasks(evaluate_task, tasks, workers=workers, ray=ray):
        if outcome.error is not None:
            t = tasks[outcome.index]
            raise RuntimeError(f"evaluating {t['scenario']} seeds {t['seeds'][0]}-{t['seeds'][-1]} failed: "
                               f"{outcome.error}")
        out[outcome.index] = outcome.value
        if progress is not None:
            progress(len(outcome.value))
    return [r for i in range(len(tasks)) for r in out[i]]


CHUNKS_PER_WORKER = 4  # local blocks per worker: progress every few episodes, one env start-up each (~0.02 s)


def _chunks(seeds: list[int], workers: int, ray: str | None, whole: bool = False) -> list[list[int]]:
    """Consecutive blocks of seeds: one per episode on Ray, about :data:`CHUNKS_PER_WORKER` per worker
    locally; a single block if ``whole`` (a render picks its episode from one block's episodes)."""
    if whole:
        return [list(seeds)]
    parts = len(seeds) if ray is not None else max(1, min(workers * CHUNKS_PER_WORKER, len(seeds)))
    return [c.tolist() for c in np.array_split(np.asarray(seeds, dtype=np.int64), parts) if len(c)]


def evaluate_task(task: dict[str, Any]) -> list[dict]:
    """One scenario's episodes for a block of seeds (runs in any process; see :func:`evaluate`)."""
    # one torch thread while it runs (restored after): the policy's batches are one step of a few
    # agents, and a second thread only spins against SUMO and any process beside this one (measured:
    # a figure-eight checkpoint's episodes ran ~10x slower beside a pz-train on 2 cores)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _episodes(task)
    finally:
        torch.set_num_threads(threads)


def _episodes(task: dict[str, Any]) -> list[dict]:
    source, expert, sid = task["source"], task["expert"], task["scenario"]
    policy = CheckpointPolicy(source, task["device"]) if source is not None else None
    render = task["render"]
    env = ma.parallel_env(sid, render_mode="rgb_array" if render else None,
                          **evaluation_overrides(sid, task["noise"], "on_faults" if policy or expert else "never"))
    name = source["algo"] if source else "expert" if expert else "none"
    records = []
    choice = RenderChoice() if render is not None else None
    try:
        act = episode_policy(env, policy, expert)
        for seed in task["seeds"]:
            frames = [] if choice is not None and not choice.done else None
            metrics = run_episode(env, act, int(seed), frames, hold=policy.hold if policy is not None else 1)
            if frames:
                choice.offer(int(seed), frames, env)
            records.append({"scenario": sid, "seed": int(seed), "algo": name, "checkpoint": task["checkpoint"],
                            "noise": task["noise"], **metrics})
    finally:
        env.close()
    if choice is not None and choice.frames:
        fps = env.metadata["render_fps"]
        save_gif(choice.frames, render, fps)
        mp4 = render.with_suffix(".mp4")
        also = f" and {mp4}" if render.suffix.lower() != ".mp4" and save_mp4(choice.frames, mp4, fps) else ""
        print(f"animation: {render}{also}: {sid} {choice.message()}")
    return records


class RenderChoice:
    """Which evaluated episode ``--render`` animates: the first with a recovery window; where none
    has one, the first with an injected fault (the evaluation's sensor noise, on in every episode,
    aside); where none has either, the first. Episodes are offered in seed order; ``done`` once one
    with a window is found (later episodes need no frames)."""

    def __init__(self) -> None:
        self.seeds: list[tuple[int, int]] = []  # (seed, rank) of every episode offered
        self.seed: int | None = None
        self.rank = -1
        self.frames: list[np.ndarray] = []

    @property
    def done(self) -> bool:
        return self.rank == 2

    def offer(self, seed: int, frames: list[np.ndarray], env: ma.MixedAutonomyEnv) -> None:
        """An episode just run on ``env`` (its windows and injections are still there) and its frames."""
        faults = any(i.detail == "start" and i.kind != "sensor_noise" for i in env.injection_log)
        rank = 2 if env.recovery_windows else 1 if faults else 0
        self.seeds.append((seed, rank))
        if rank > self.rank:
            self.seed, self.rank, self.frames = seed, rank, frames

    def message(self) -> str:
        """Which seed was picked and why, in words."""
        offered = [s for s, _ in self.seeds]
        earlier = offered[:offered.index(self.seed)]
        if self.rank == 2 and not earlier:
            return f"seed {self.seed}, the first evaluated episode, has a recovery window"
        if self.rank == 2:
            return (f"seed {self.seed} is the first evaluated episode with a recovery window "
                    f"({_seed_list(earlier)}: no window)")
        if self.rank == 1:
            return (f"no evaluated episode ({_seed_list(offered)}) opened a recovery window; seed {self.seed} "
                    "is the first with an injected fault")
        return (f"no evaluated episode ({_seed_list(offered)}) had a recovery window or an injected fault: "
                f"seed {self.seed}, the first")


def _seed_list(seeds: list[int]) -> str:
    """'seed 3', 'seeds 0-2' (consecutive) or 'seeds 0, 4, 9'."""
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def save_gif(frames: list[np.ndarray], path: Path, fps: int) -> None:
    """Write rgb frames as an animated GIF."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def save_mp4(frames: list[np.ndarray], path: Path, fps: int) -> bool:
    """Write rgb frames as an H.264 MP4 where imageio and its ffmpeg are installed (optional, not in
    any extra); return whether it was written (False, quietly, otherwise)."""
    try:
        import imageio.v2 as imageio
    except ImportError:
        return False
    h, w = frames[0].shape[:2]
    even = [np.pad(f, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge") for f in frames]  # yuv420p: even sides
    try:
        imageio.mimwrite(path, even, fps=fps, codec="libx264", macro_block_size=1)
    except Exception:  # noqa: BLE001 - no ffmpeg backend (imageio-ffmpeg) or no encoder: skip it
        path.unlink(missing_ok=True)
        return False
    return True


def write_records(records: list[dict], path: Path) -> None:
    """JSON lines, NaN written as null."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for r in records:
            f.write(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
                    + "\n")


def summary_table(records: list[dict]) -> str:
    """Means per scenario (and algo) of the main metrics."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["scenario"], r["algo"]), []).append(r)
    lines = [f"{'scenario':20s} {'algo':9s} {'n':>3s} " + " ".join(f"{m:>14s}" for m in SUMMARY)]
    for (sid, algo), rows in groups.items():
        means = [_mean([r[m] for r in rows]) for m in SUMMARY]
        lines.append(f"{sid:20s} {algo:9s} {len(rows):3d} " + " ".join(f"{v:14.3g}" for v in means))
    return "\n".join(lines)


def _mean(values: list) -> float:
    """Mean of the defined values (None and NaN left out); NaN if there are none."""
    defined = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(defined)) if defined else math.nan


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """pz-eval's arguments (:func:`agents.cli.parse_eval_args`)."""
    return parse_eval_args(argv)


def main(argv: list[str] | None = None) -> None:
    """The pz-eval command."""
    run_cli(parse_args(argv))


def run_cli(args: argparse.Namespace) -> None:
    """Evaluate as pz-eval's parsed arguments say (a progress bar over episodes on stderr unless
    ``--quiet``); print the summary and where the files went."""
    from tqdm import tqdm

    bar = tqdm(total=len(args.scenario) * args.episodes, unit="episode", disable=args.quiet, dynamic_ncols=True)
    try:
        records = evaluate(None if args.algo in ("none", "expert") else args.checkpoint, args.scenario,
                           range(args.seed, args.seed + args.episodes),
                           algo=args.algo if args.algo in (*ALGOS, "expert") else None,
                           noise=args.noise, render=args.render, device=args.device, workers=args.workers,
                           ray=args.ray, progress=bar.update)
    except (ConfigError, CheckpointError, ScaleOutError, ValueError) as exc:
        print(f"pz-eval: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    finally:
        bar.close()
    write_records(records, args.out)
    print(summary_table(records))
    print(f"records: {args.out}")


if __name__ == "__main__":
    main()
