"""Training configuration: a frozen dataclass loaded from ``configs/train/<algo>.toml``.

Defaults follow the paper's Table 2 (GAE lambda 0.9, clip 0.3, entropy 0.01, 10 SGD epochs,
learning rate 5e-4, minibatch 64, Adam). The table gives no discount for the recovery policy; we use
0.99 (the 0.5 in section IV-C is for pre-training the CAV driving policies).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agents.models import ModelConfig
from mixedautonomy_env.config import ConfigError, build_config, expand_dotted, merge_tables
from mixedautonomy_env.scenarios import config_dir

ALGOS = ("ppo-attn", "ppo")


@dataclass(frozen=True)
class TrainConfig:
    """One training run's settings (frames are env steps)."""

    algo: Literal["ppo-attn", "ppo"]
    frames: int = 187_500  # total env steps collected (Table 2: horizon x 250 episodes; merge: 750 x 250)
    frames_per_batch: int = 1500
    epochs: int = 10  # SGD passes per batch (Table 2's num_sgd_iter)
    minibatch: int = 64  # Table 2's batch size
    lr: float = 5e-4
    gamma: float = 0.99
    lmbda: float = 0.9
    clip_epsilon: float = 0.3
    entropy_coeff: float = 0.01
    critic_coeff: float = 1.0
    max_grad_norm: float = 1.0
    act_only_on_faults: bool = True  # the env's gate: actions apply only inside recovery windows
    recovery_steps_only: bool = True  # updates use only the steps under recovery control
    checkpoint_every: int = 5  # batches between checkpoints
    eval_episodes: int = 5  # final evaluation episodes
    eval_seed: int = 10_000  # their first seed
    model: ModelConfig = field(default_factory=ModelConfig)


def load_train_config(algo: str, path: str | Path | None = None, overrides: dict[str, Any] | None = None
                      ) -> TrainConfig:
    """The defaults of ``algo``, then the TOML file at ``path``, then ``overrides`` (dotted or nested).

    Unknown keys and wrong types raise :class:`ConfigError`; ``algo`` must match the file's.
    """
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r}; choose one of {', '.join(ALGOS)}")
    data = _read(config_dir() / "train" / f"{algo.replace('-', '_')}.toml")
    if path is not None:
        extra = _read(Path(path))
        if extra.get("algo", algo) != algo:
            raise ConfigError(f"{path} is a config for {extra['algo']!r}, not {algo!r}")
        data = merge_tables(data, extra)
    if overrides:
        data = merge_tables(data, expand_dotted(overrides))
    data["algo"] = algo
    data.setdefault("model", {})["attention"] = algo == "ppo-attn"
    cfg = build_config(TrainConfig, data)
    for name in ("frames", "frames_per_batch", "epochs", "minibatch", "checkpoint_every"):
        if getattr(cfg, name) <= 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(cfg, name)}")
    if not 0 < cfg.gamma <= 1 or not 0 <= cfg.lmbda <= 1 or cfg.lr <= 0:
        raise ConfigError("gamma must be in (0, 1], lmbda in [0, 1] and lr > 0")
    return cfg


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
