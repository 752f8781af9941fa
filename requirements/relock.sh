#!/usr/bin/env bash
# Regenerates requirements/lock.txt: every direct and transitive dependency of
# ".[agents,leaderboard,ray,test,docs]", pinned with ==, as pip resolves them today in a fresh venv
# (torch held to the CPU build by requirements/cpu.txt). Usage: bash requirements/relock.sh
# Then run the tests (README, "Set-up") and commit the new lock if they pass.
set -euo pipefail
cd "$(dirname "$0")/.."
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
py="$tmp/venv/bin/python"
"$py" -m pip install -q --upgrade pip
"$py" -m pip install -q -c requirements/cpu.txt ".[agents,leaderboard,ray,test,docs]"
{
    echo "# Every direct and transitive dependency of \".[agents,leaderboard,ray,test,docs]\", pinned; a pip constraints file:"
    echo "#     pip install -c requirements/lock.txt \".[agents,leaderboard,ray,test,docs]\""
    echo "# Generated $(date -u +%Y-%m-%d) on Python $("$py" -c 'import platform; print(platform.python_version())')" \
         "($(uname -s | tr A-Z a-z) $(uname -m)) by: bash requirements/relock.sh"
    echo "# which, in a fresh venv, runs"
    echo "#     python -m pip install -c requirements/cpu.txt \".[agents,leaderboard,ray,test,docs]\""
    echo "#     python -m pip freeze --all --exclude pip --exclude mixedautonomy"
    echo "# keeping setuptools and wheel only where an installed package requires them."
    echo "# .ci/check_lock.py fails CI when the installed versions differ from these. Do not edit by hand."
    "$py" -m pip freeze --all --exclude pip --exclude mixedautonomy | while read -r line; do
        name="${line%%==*}"
        case "$name" in
            setuptools|wheel)
                "$py" -m pip show "$name" | grep -Eq '^Required-by: *[^ ]' || continue ;;
        esac
        echo "$line"
    done
} > "$tmp/lock.txt"
mv "$tmp/lock.txt" requirements/lock.txt
echo "wrote requirements/lock.txt ($(grep -vc '^#' requirements/lock.txt) pins)"
