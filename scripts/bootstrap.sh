#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment in .venv and install everything the
# package needs from PyPI, then the package itself in editable mode. Idempotent: a stamp of
# requirements.txt + setup.py skips the install when nothing changed.
# Source it (`. scripts/bootstrap.sh`) to get the environment in your shell.
SPINE_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_spine_install() (
  set -euo pipefail
  local venv="$SPINE_ROOT/.venv"
  if [ ! -x "$venv/bin/python" ]; then
    echo "[bootstrap] creating virtual environment in $venv"
    "${PYTHON:-python3}" -m venv "$venv"
  fi
  local stamp="$venv/.spine_control_stamp" want
  want="$(cat "$SPINE_ROOT/requirements.txt" "$SPINE_ROOT/setup.py" "$SPINE_ROOT/setup.cfg" | sha256sum | cut -d' ' -f1)"
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "[bootstrap] installing dependencies from requirements.txt (first run takes a minute or two)"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$SPINE_ROOT/requirements.txt" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e "$SPINE_ROOT" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
    echo "$want" > "$stamp"
  fi
)
_spine_install || { echo "[bootstrap] environment set-up failed; see the pip output above" >&2; return 1 2>/dev/null || exit 1; }
# ament-index look-ups (message type support, our share/ directory) resolve from the venv.
export AMENT_PREFIX_PATH="$SPINE_ROOT/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export PATH="$SPINE_ROOT/.venv/bin:$PATH"
export MPLBACKEND="${MPLBACKEND:-Agg}"
