#!/usr/bin/env bash
# Regenerate data-samples/ with the simulator. Deterministic: the same commands and seeds give
# byte-identical files (see data-samples/README.md for what each sample holds).
# The samples leave out the sternum sensor and the magnetometers to stay small; a plain
# `armtrack simulate` writes both.
set -euo pipefail
cd "$(dirname "$0")/.."
ARMTRACK=${ARMTRACK:-.venv/bin/armtrack}
OUT=data-samples

# Elbow flexion/extension, right arm, 3 repetitions of 0-120 deg at 180 deg/s; white noise only.
"$ARMTRACK" simulate planar --joint elbow --speed-dps 180 --seed 1 \
    --no-sternum --no-mag -o "$OUT/elbow_flexion_right"

# Touch the nose twice, right arm, realistic sensors (bias + walk, mounting, lengths,
# positions, accelerometer bias, soft tissue).
"$ARMTRACK" simulate touch-nose --repetitions 2 --speed-dps 150 --realistic --seed 2 \
    --no-sternum --no-mag -o "$OUT/touch_nose_right"

# Shoulder abduction 0-80 deg, left arm, 4 repetitions at 180 deg/s; white noise only.
"$ARMTRACK" simulate planar --side left --joint abduction --repetitions 4 --speed-dps 180 \
    --seed 3 --no-sternum --no-mag -o "$OUT/planar_left"
