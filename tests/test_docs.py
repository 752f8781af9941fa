"""The documentation site builds strictly, and the code of its pages runs.

Every ```python block of every docs/*.md page runs, a page's blocks in order in one namespace (a
later block may use what an earlier one defined). Blocks that are not Python, or that need what the
tests do not have (a training run, a Ray cluster, the leaderboard's sandbox, a package outside the
extras), are ```bash, ```text or untagged. What a page includes from another file with
pymdownx.snippets (docs/getting_started.md: the README's set-up and quick start) is tested where it
lives (tests/test_readme.py). Plug-ins a page registers are unregistered after it, and envs it left
open are closed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mixedautonomy_env import faults, observations, rewards

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


def registered() -> dict[str, set]:
    return {"reward": set(rewards.reward_kinds()), "fault": set(faults.fault_kinds()),
            **{f"observation {agent}": set(observations.observation_kinds(agent))
               for agent in observations.AGENT_KINDS}}


def unregister(kind: str, name: str) -> None:
    if kind == "reward":
        rewards.unregister_reward(name)
    elif kind == "fault":
        faults.unregister_fault(name)
    else:
        observations.unregister_observation(name, kind.split()[1])


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)], ids=lambda p: p.name)
def test_python_blocks_of_the_page_run(page):
    before, namespace = registered(), {"__name__": f"docs_{page.stem}"}
    try:
        for index, block in enumerate(python_blocks(page)):
            exec(compile(block, f"docs/{page.name} python block {index}", "exec"), namespace)
    finally:
        for value in namespace.values():  # libsumo runs one simulation per process: free it
            if hasattr(value, "close") and type(value).__module__.startswith("mixedautonomy_env"):
                value.close()
        for kind, names in registered().items():
            for name in names - before[kind]:
                unregister(kind, name)
    assert registered() == before


def test_some_pages_have_python_blocks():
    assert {"plugins.md", "faults.md", "single_agent.md"} <= {p.name for p in PAGES if python_blocks(p)}


def test_mkdocs_builds_strictly(tmp_path):
    """`mkdocs build --strict`: broken links between pages, nav entries without a page, missing
    snippet files and mkdocstrings' warnings all fail it."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for page in ("index.html", "getting_started/index.html", "leaderboard/index.html",
                 "api/mixedautonomy_env/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    assert 'id="the-sandbox"' in (tmp_path / "site" / "leaderboard" / "index.html").read_text()  # leaderboard/README.md
    started = (tmp_path / "site" / "getting_started" / "index.html").read_text()
    assert "requirements/relock.sh" in started and "mixedautonomy/merge_1-v0" in started  # the README's sections
    assert not (tmp_path / "site" / "study").exists()
