#!/usr/bin/env bash
# Rebuilds data-samples/real_* from ../shared/real-arm-dot (MIT, alexbonf/Biomechanics-joint-angle-analysis).
# The trimmed trial (first 8 s of trial 11, arm sensors only) is cut by scripts/trim_real_trial.py;
# the session calibration comes from the N-pose (trial 1) and the pronation trial (trial 3).
set -euo pipefail
cd "$(dirname "$0")/.."
REAL=${REAL:-../shared/real-arm-dot}
A=".venv/bin/armtrack"
mkdir -p out/real
.venv/bin/python scripts/trim_real_trial.py "$REAL" data-samples
$A import xsens-dot "$REAL"/raw/IMU/*_20230110_155153.csv.gz -o out/real/03_eProCali.h5
$A calibrate "$REAL/converted/01_N_cali.h5" -c data-samples/real_elbow_flexion.toml \
   --initial-pose-from "$REAL/converted/01_N_cali.optical.csv" \
   --functional out/real/03_eProCali.h5 -o data-samples/real_session.calib.json
# the same, with the forearm reported as the optical reference builds it: the static trial's
# landmarks about the elbow centre found from the clusters of trials 3 and 6 (SCoRE)
$A calibrate "$REAL/converted/01_N_cali.h5" -c data-samples/real_elbow_flexion.toml \
   --initial-pose-from "$REAL/converted/01_N_cali.optical.csv" \
   --functional out/real/03_eProCali.h5 --landmarks-from "$REAL/raw/OPTO/1.N_cali.c3d" \
   --elbow-centre-from "$REAL/raw/OPTO/3.eProCali.c3d" \
   --elbow-centre-from "$REAL/raw/OPTO/6.eFlexCali.c3d" \
   -o data-samples/real_session_landmarks.calib.json
