"""The package's layering: ``config`` at the bottom, no import cycle among its modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mixedautonomy_env"


def _imports() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its file (function-level included)."""
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {name: set() for name in names}
    for name, path in names.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            # the package itself is always imported first; an edge to it is no cycle
            graph[name] |= {t for t in targets if t in names and t not in (name, PACKAGE.name)}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (a list of modules, first = last), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt, [*path, nxt])):
                return found
        state[node] = 2
        return None

    return next((c for n in sorted(graph) if n not in state and (c := visit(n, [n]))), None)


# config.py's own parts (it re-exports their names): with it, the bottom layer
CONFIG_PARTS = {"mixedautonomy_env.config_networks", "mixedautonomy_env.config_tables"}


def test_config_is_the_bottom_layer_and_there_is_no_import_cycle():
    graph = _imports()
    for name in ("mixedautonomy_env.config", *sorted(CONFIG_PARTS)):
        assert graph[name] <= CONFIG_PARTS, f"{name} must import nothing of the package but config's parts, " \
            f"imports {sorted(graph[name] - CONFIG_PARTS)}"
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_the_command_lines_answer_without_importing_torch():
    """pz-train / pz-eval parse (and answer --help or an argument error) before torch is imported."""
    import subprocess
    import sys

    code = ("import sys; from agents import cli; cli.parse_train_args(['--algo', 'ppo', '--scenario', 'merge_1']); "
            "cli.parse_eval_args(['--algo', 'none', '--scenario', 'merge_1']); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent)
