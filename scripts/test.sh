#!/usr/bin/env bash
# The whole test suite, with what the tests need: mbpoll (Debian) for the Modbus master tests, the
# project with its test extras. Then the gates: ruff, mypy, the import contracts, and pytest
# (tests/unit in seconds, tests/integration against the plant FMU, tests/system whole processes).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v mbpoll >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq >/dev/null && $SUDO apt-get install -y -qq mbpoll >/dev/null
fi
python -m pip install --quiet -e '.[test]'
echo "== ruff"; ruff check plc fmu hw tests benchmarks scripts
echo "== mypy"; mypy
echo "== import contracts"; lint-imports --no-cache
echo "== pytest"; exec python -m pytest "$@"
