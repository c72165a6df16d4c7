#!/usr/bin/env bash
# Rerun every full study and benchmark of the paper into out/ (hours on 2 cores).
# Usage: bash studies/run_all.sh [DATA_DIR]   (DATA_DIR: learning-rom .mat folder)
set -euo pipefail
cd "$(dirname "$0")/.."
data="${1:-../shared/data/learning_rom}"
rd=".venv/bin/reach-drake"
$rd bench field --out out/field
$rd study capacity --data-dir "$data" --out out/capacity
$rd study representation --out out/representation
$rd bench speed --out out/speed
# reference users from DATA_DIR's recordings (bench active leaves each real user's own
# subject out of them)
$rd references --data-dir "$data" --out out/references.npz
$rd bench active --data-dir "$data" --out out/active --references out/references.npz
$rd study rom-text --data-dir "$data" --out out/rom_text
$rd study prior --data-dir "$data" --out out/prior
$rd calibrate --out out/calibration --record out/calibration/session.html
.venv/bin/python studies/diagram_gap.py --out out/diagram_gap --data-dir "$data"
$rd study sandwich --out out/sandwich --record-one out/sandwich/participant0.html
$rd study arat --out out/arat --record out/arat/participant.html
