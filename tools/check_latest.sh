#!/usr/bin/env bash
# The next upstream break, found before a user finds it: a fresh virtual environment with the
# newest versions pyproject allows (no lock), a smoke run of the paths new releases tend to
# break, and the versions that differ from constraints.txt. Not part of .ci/run: it tests
# what PyPI serves today, not what the lock pins. Exit status: the smoke run's.
#   bash tools/check_latest.sh [VENV_DIR]     (default .venv-latest, removed first)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-.venv-latest}"
rm -rf "$venv"
python3 -m venv "$venv"
py="$(cd "$venv" && pwd)/bin/python"
"$py" -m pip install --quiet --upgrade pip
# Not editable, no -c: what `pip install pgjax-rl` would resolve to today.
"$py" -m pip install --quiet --upgrade ".[test]" 2>&1 | grep -v "^WARNING: Location" || true
"$py" -c "import pgjax" >/dev/null || { echo "check_latest: install failed"; exit 1; }
"$py" tools/check_latest.py report
status=0
"$py" tools/check_latest.py smoke || status=$?
echo "check_latest: smoke $([ "$status" = 0 ] && echo passed || echo FAILED)"
exit "$status"
