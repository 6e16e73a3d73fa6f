#!/usr/bin/env bash
# Fresh-machine test command: sets up .venv, then runs ruff and the whole pytest suite.
set -euo pipefail
cd "$(dirname "$0")"
. scripts/bootstrap.sh
ruff check .
exec python -m pytest -q "$@"
