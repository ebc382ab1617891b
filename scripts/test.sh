#!/usr/bin/env bash
# The whole test suite, with what the tests need: mbpoll (Debian) for the Modbus master tests.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v mbpoll >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq >/dev/null && $SUDO apt-get install -y -qq mbpoll >/dev/null
fi
python -m pip install --quiet -e '.[test]'
exec python -m pytest "$@"
