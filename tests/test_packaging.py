"""The package: configs ship inside the wheel, and the env package never imports torch."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_env_package_imports_without_torch():
    code = ("import sys, mixedautonomy_env as ma; e = ma.parallel_env('merge_0', horizon=3); e.reset(seed=0); "
            "e.step({}); e.close(); assert not any(m.split('.')[0] in ('torch', 'torchrl', 'tensordict') "
            "for m in sys.modules), 'torch was imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_wheel_contains_the_configs(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(ROOT)], check=True)
    wheel = next(tmp_path.glob("mixedautonomy-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for sid in ("grid_1", "merge_unseen", "bottleneck_0"):
        assert f"mixedautonomy_env/configs/scenarios/{sid}.toml" in names
    assert "mixedautonomy_env/configs/families/grid.toml" in names
    assert "mixedautonomy_env/configs/leaderboard/suite.toml" in names
    assert "mixedautonomy_env/configs/train/ppo_attn.toml" in names
    assert "leaderboard/baselines/ppo-attn/grid.pt2" in names and "leaderboard/baselines/ppo/submission.toml" in names
    assert "leaderboard/examples/heuristic/heuristic_policy.py" in names
