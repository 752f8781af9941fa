"""Fail when this interpreter's installed distributions differ from requirements/lock.txt.

Usage: python .ci/check_lock.py [LOCK]. Every pin must be installed at exactly its version, and every
installed distribution must be pinned, except the project itself (mixedautonomy) and pip, which the
lock leaves out, and setuptools and wheel unless the lock pins them (a venv brings its own). Prints
the differences and exits 1, or prints one line and exits 0. Standard library only.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

LOCK = Path(__file__).resolve().parent.parent / "requirements" / "lock.txt"
ALWAYS_UNPINNED = {"mixedautonomy", "pip"}
UNPINNED_UNLESS_LOCKED = {"setuptools", "wheel"}


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path) -> dict[str, tuple[str, str]]:
    """Canonical name -> (name as written, version), from ``name==version`` lines."""
    pins = {}
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*(\S+)", line)
        if not m:
            sys.exit(f"{path}:{n}: not a 'name==version' pin: {raw!r}")
        pins[canonical(m[1])] = (m[1], m[2])
    return pins


def installed() -> dict[str, tuple[str, str]]:
    """Canonical name -> (name, version) of what this interpreter imports (first on sys.path wins)."""
    found = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            found.setdefault(canonical(name), (name, dist.version))
    return found


def main(argv: list[str]) -> int:
    lock = Path(argv[0]) if argv else LOCK
    pins, have = read_lock(lock), installed()
    ignored = ALWAYS_UNPINNED | (UNPINNED_UNLESS_LOCKED - pins.keys())
    problems = []
    for key in sorted(pins.keys() | have.keys()):
        if key in ignored:
            continue
        if key not in have:
            problems.append(f"  missing   {pins[key][0]}=={pins[key][1]} (in the lock, not installed)")
        elif key not in pins:
            problems.append(f"  unlocked  {have[key][0]}=={have[key][1]} (installed, not in the lock)")
        elif have[key][1] != pins[key][1]:
            problems.append(f"  differs   {pins[key][0]}: lock {pins[key][1]}, installed {have[key][1]}")
    if problems:
        print(f"{sys.executable}: the installed packages differ from {lock}:", *problems,
              "Install with `pip install -c requirements/lock.txt ...`, or regenerate the lock with"
              " `bash requirements/relock.sh`, run the tests and commit it.", sep="\n", file=sys.stderr)
        return 1
    print(f"installed packages match {lock.name} ({len(pins)} pins)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
