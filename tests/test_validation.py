"""Learning curves (issue 10): pz-train's periodic deterministic evaluation on the validation seeds,
with the no-recovery and expert levels on the same seeds drawn as lines."""

from __future__ import annotations

import csv
import json
import math

import pytest

pytest.importorskip("torch")

from agents.train import main as pz_train  # noqa: E402
from agents.validation import VALIDATION_SEED  # noqa: E402


def test_curves_log_validation_points_and_reference_levels(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("frames_per_batch = 200\nminibatch = 100\nepochs = 1\neval_episodes = 1\n"
                   "curve_every = 2\ncurve_episodes = 1\n")
    out = tmp_path / "run"
    pz_train(["--algo", "ppo-attn", "--scenario", "grid_0", "--frames", "600", "--seed", "1", "--config", str(cfg),
              "--out", str(out), "--quiet"])
    rows = list(csv.DictReader((out / "log.csv").open()))
    speed = [float(r["val_mean_speed_kmh"]) for r in rows]
    assert [math.isnan(v) for v in speed] == [True, False, False]  # batch 2 (every 2) and the last one
    refs = json.loads((out / "validation.json").read_text())
    assert refs["seeds"] == [VALIDATION_SEED] and refs["metric"] == "mean_speed_kmh"
    assert refs["expert"]["val_mean_speed_kmh"] != refs["none"]["val_mean_speed_kmh"]
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
