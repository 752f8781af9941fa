"""Checkpoints: written atomically, loaded with ``torch.load(weights_only=True)``, checked on load."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

from agents.models import ModelConfig, RecoveryActor

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or does not fit what it is used for."""


def save_checkpoint(path: Path, *, algo: str, scenario: str, family: str, model: ModelConfig,
                    action_bounds: tuple[float, float], actor: torch.nn.Module, critic: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None, frames: int, train: dict[str, Any]) -> None:
    """Write a checkpoint so that a crash during the write never leaves a broken file behind."""
    state = checkpoint_state(algo=algo, scenario=scenario, family=family, model=model, action_bounds=action_bounds,
                             actor=actor, critic=critic, optimizer=optimizer, frames=frames, train=train)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, dir=path.parent)
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def checkpoint_state(*, algo: str, scenario: str, family: str, model: ModelConfig,
                     action_bounds: tuple[float, float], actor: torch.nn.Module, critic: torch.nn.Module,
                     optimizer: torch.optim.Optimizer | None, frames: int, train: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint file holds, in memory (``load_checkpoint`` returns the same)."""
    return {
        "format": FORMAT, "algo": algo, "scenario": scenario, "family": family,
        "model": dataclasses.asdict(model), "action_bounds": list(action_bounds), "frames": frames,
        "train": train, "actor": actor.state_dict(), "critic": critic.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
    }


def load_checkpoint(path: str | Path, *, algo: str | None = None, family: str | None = None) -> dict[str, Any]:
    """Read a checkpoint; ``algo``/``family`` (when given) must match what it was trained with."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with warnings.catch_warnings():  # PyTorch's pickle-protocol notice on a file that is not ours
            warnings.simplefilter("ignore", UserWarning)
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # PyTorch's own text (weights_only advice, "file an issue") would mislead here
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        detail = f"{type(exc).__name__}: {first[:160]}" if first and "weights_only" not in first else type(exc).__name__
        raise CheckpointError(f"{path} is not a readable checkpoint ({detail}); give a checkpoint that "
                              "pz-train wrote (run/checkpoints/final.pt)") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a mixedautonomy checkpoint (format {FORMAT})")
    if algo is not None and state["algo"] != algo:
        raise CheckpointError(f"{path} was trained with --algo {state['algo']}, not {algo}")
    if family is not None and state["family"] != family:
        raise CheckpointError(f"{path} was trained on the {state['family']} family ({state['scenario']}); "
                              f"it cannot drive a {family} scenario")
    return state


def actor_from_checkpoint(state: dict[str, Any]) -> RecoveryActor:
    """The trained actor network (eval mode) of a loaded checkpoint."""
    prefix = "module.0.module.net."  # ProbabilisticActor -> TensorDictModule(ActorParams) -> net
    weights = {k[len(prefix):]: v for k, v in state["actor"].items() if k.startswith(prefix)}
    if not weights:
        raise CheckpointError("the checkpoint holds no actor weights")
    net = RecoveryActor(model_config(state["model"], weights))
    net.load_state_dict(weights)
    return net.eval()


def checkpoint_hold(state: dict[str, Any]) -> int:
    """The decision interval (env steps per decision) a checkpoint's policy was trained with; 1 for
    checkpoints older than the ``hold`` setting."""
    return int((state.get("train") or {}).get("hold", 1))


def model_config(saved: dict[str, Any], weights: dict[str, torch.Tensor] | None = None) -> ModelConfig:
    """The :class:`ModelConfig` of a checkpoint: fields it lacks (older checkpoints) take their
    defaults - ``light_actions`` read from the light head's weights when there are any - and fields
    this version does not know are left out."""
    known = {f.name for f in dataclasses.fields(ModelConfig)}
    kwargs = {k: v for k, v in saved.items() if k in known}
    head = (weights or {}).get("tl_head.2.weight")
    if "light_actions" not in kwargs and head is not None:
        kwargs["light_actions"] = int(head.shape[0])
    return ModelConfig(**kwargs)
