#!/usr/bin/env bash
# Fresh-machine main job: sets up .venv, then the simulated spine (MuJoCo plant, lockstep)
# performs the paper's experiment — 3 deg / 1 Hz in-phase swing, then the pi/3
# phase-shifted motion — while bag_recorder records it into a rosbag2 bag; prints per-joint
# tracking error, peak coil currents and limit hits, and writes the report of that run from
# its bag (Fig. 15, 16, 10/11 views) plus the model-only figures.
# Options go to spine_demo, e.g. ./run_demo.sh --viewer: watch it live in Foxglove
# (ws://localhost:8765, layout config/foxglove_layout.json; README, 'Seeing the spine live').
set -euo pipefail
cd "$(dirname "$0")"
. scripts/bootstrap.sh
OUT="${SPINE_OUTPUT:-output}"
mkdir -p "$OUT"
# --replace-bag: the bag of the previous run of this script is replaced, like demo_run.npz.
spine_demo --output "$OUT/demo_run.npz" --bag "$OUT/demo_bag" --replace-bag "$@"
echo
spine_analyze report "$OUT/demo_bag" --out "$OUT/demo_report"
echo
spine_analyze report --out "$OUT/model_report"
