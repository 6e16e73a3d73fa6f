#!/usr/bin/env bash
# Fresh-machine main job. Sets up .venv, then reports the paper's model and the torque
# requirement of its motions, with plots in output/.
set -euo pipefail
cd "$(dirname "$0")"
. scripts/bootstrap.sh
OUT="${SPINE_OUTPUT:-output}"
mkdir -p "$OUT"
spine_analyze model
for motion in "4.5 2 0 swing_4p5deg_2hz" "4.5 2 60 phase_4p5deg_2hz" "3 1 0 swing_3deg_1hz" "3 1 60 phase_3deg_1hz"; do
  set -- $motion
  echo
  spine_analyze requirement --amplitude-deg "$1" --frequency-hz "$2" --phase-deg "$3" --plot "$OUT/requirement_$4.png"
done
