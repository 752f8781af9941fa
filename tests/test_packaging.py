"""The package: configs ship inside the wheel, the env package never imports torch, and
requirements/lock.txt pins every dependency."""

from __future__ import annotations

import platform
import re
import subprocess
import sys
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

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
    assert "leaderboard/baselines/expert/expert_policy.py" in names
    # every package of the source tree ships (an undeclared sub-package imports from a checkout only)
    for top in ("mixedautonomy_env", "agents", "leaderboard"):
        for init in (ROOT / top).glob("**/__init__.py"):
            rel = init.relative_to(ROOT).as_posix()
            assert rel in names, f"{rel} is not in the wheel: add its package to pyproject's packages"


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_lock_pins_every_installed_dependency():
    """Walk the project's requirements (pyproject's dependencies and the agents, leaderboard and test
    extras) through the installed distributions' metadata: each one reached must be pinned in the
    lock with ==, at a version its requirers accept. Where Python is the lock's, no pin may be
    left over either. A dependency added without relocking fails here."""
    lock = (ROOT / "requirements" / "lock.txt").read_text()
    pins = {}
    for line in lock.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, eq, version = line.partition("==")
            assert eq and version.strip(), f"lock line not pinned with ==: {line!r}"
            pins[_canonical(name)] = version.strip()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    todo = [(Requirement(r), "pyproject.toml") for r in project["dependencies"]]
    todo += [(Requirement(r), f"pyproject.toml [{extra}]") for extra in ("agents", "leaderboard", "ray", "test", "docs")
             for r in project["optional-dependencies"][extra]]
    problems, walked, complete = [], set(), True
    while todo:
        req, by = todo.pop()
        key = _canonical(req.name)
        if key not in pins:
            problems.append(f"{req} (required by {by}) has no pin in the lock")
        elif not req.specifier.contains(pins[key], prereleases=True):
            problems.append(f"{req} (required by {by}) does not accept the lock's {pins[key]}")
        if (key, frozenset(req.extras)) in walked:
            continue
        walked.add((key, frozenset(req.extras)))
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            complete = False  # not installed here: its own requirements cannot be read
            continue
        for r in dist.requires or ():
            sub = Requirement(r)
            if sub.marker is None or any(sub.marker.evaluate({"extra": e}) for e in ("", *req.extras)):
                todo.append((sub, f"{dist.metadata['Name']} {dist.version}"))
    assert not problems, "relock (bash requirements/relock.sh):\n" + "\n".join(problems)
    made_on = re.search(r"on Python (\d+\.\d+)", lock)
    if complete and made_on and made_on[1] == ".".join(platform.python_version_tuple()[:2]):
        left_over = pins.keys() - {key for key, _ in walked}
        assert not left_over, f"pins that nothing requires (relock): {sorted(left_over)}"
