"""The README's code runs, and CI runs the README's test command word for word."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.S)


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_examples_run(index, capsys):
    exec(compile(blocks("python")[index], f"README.md python block {index}", "exec"), {})
    assert capsys.readouterr().out


def test_ci_runs_the_readme_test_command():
    commands = [b.strip() for b in blocks("bash") if "pytest" in b]
    assert len(commands) == 1
    assert commands[0] in (ROOT / ".ci" / "run").read_text()
