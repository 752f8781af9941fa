"""Export a trained policy with ``torch.export``: a file that loads and runs without this package.

    pz-export CHECKPOINT OUT.pt2

The program maps padded observations to deterministic actions::

    program = torch.export.load("policy.pt2").module()
    accel, switch = program(cav_obs, tl_obs)   # [B, Nc, 9], [B, Nt, 11] -> [B, Nc] m/s^2, [B, Nt] int64

``accel`` is the CAV residual (exactly 0.0 for a policy at nominal), ``switch`` the light action
(0 follow / 1 extend / 2 end green; 0 keep / 1 switch for ``light_action = "switch"``).

Batch size and agent counts are dynamic (at least ``agents.policy.MIN_AGENTS`` = 2 agents per
kind: pad with zero rows, which are read as empty CAV slots). ``meta.json`` inside the file holds the
algo, family, action bounds, observation layout (feature names) and ``min_agents``: the contract
the leaderboard's policy host reads instead of its own copy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from torch.export import Dim

from agents.checkpoint import CheckpointError, actor_from_checkpoint, checkpoint_hold, load_checkpoint
from agents.models import FEATURES
from agents.policy import MIN_AGENTS, ExportablePolicy
from mixedautonomy_env.observations import CAV_FEATURES, LIGHT_FEATURES

META = "meta.json"


def export_policy(checkpoint: str | Path, out: str | Path) -> Path:
    """Export the checkpoint's actor as a ``torch.export`` program at ``out``."""
    state = load_checkpoint(checkpoint)
    module = ExportablePolicy(actor_from_checkpoint(state), *state["action_bounds"]).eval()
    example = (torch.zeros(3, 4, FEATURES["cav"]), torch.zeros(3, 4, FEATURES["tl"]))
    batch = Dim("batch", min=1, max=65536)
    shapes = ({0: batch, 1: Dim("cavs", min=MIN_AGENTS, max=4096)},
              {0: batch, 1: Dim("lights", min=MIN_AGENTS, max=4096)})
    program = torch.export.export(module, example, dynamic_shapes=shapes)
    meta = {"algo": state["algo"], "family": state["family"], "scenario": state["scenario"],
            "action_bounds": state["action_bounds"], "cav_features": list(CAV_FEATURES),
            "light_features": list(LIGHT_FEATURES), "min_agents": MIN_AGENTS, "format": 1,
            "hold": checkpoint_hold(state)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.export.save(program, out, extra_files={META: json.dumps(meta)})
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="pz-export", description="Export a checkpoint with torch.export.")
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    try:
        print(export_policy(args.checkpoint, args.out))
    except CheckpointError as exc:
        print(f"pz-export: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc


if __name__ == "__main__":
    main()
