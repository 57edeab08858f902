"""Cut the first 8 s of real trial 11 into data-samples/ (see scripts/make_real_sample.sh).

Arm sensors only (the forearm sensor holds the file's earliest time stamp, so time_s is the
same as in the full trial), no magnetometers (the lab's field is disturbed; the sample's
config does not use them), the optical angles and their ref_ok flags of the same 8 s.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from armtrack.io.opal import RawSensor, read_raw_sensors, write_opal

KEEP_US = 8_000_000


def main(real: str, dest: str) -> int:
    conv = Path(real) / "converted"
    out = Path(dest)
    sens = read_raw_sensors(conv / "11_elbowFlexion.h5")
    t0 = min(int(s.time_us[0]) for s in sens)
    arm = [s for s in sens if s.label != "Sternum"]
    if min(int(s.time_us[0]) for s in arm) != t0:
        raise SystemExit("the arm sensors do not hold the file's earliest time stamp")
    cut = []
    for s in arm:
        k = (s.time_us.astype(np.int64) - t0) < KEEP_US
        cut.append(RawSensor(s.sensor_id, s.label, s.fs, s.time_us[k], s.acc[k], s.gyro[k],
                             None))
    write_opal(out / "real_elbow_flexion.h5", cut)
    opt = pd.read_csv(conv / "11_elbowFlexion.optical.csv")
    opt[opt.time_s < KEEP_US / 1e6].to_csv(out / "real_elbow_flexion.optical.csv", index=False,
                                           float_format="%.6f")
    extra = pd.read_csv(conv / "11_elbowFlexion.optical_extra.csv")
    extra = extra[extra.time_s < KEEP_US / 1e6][["time_s", "ref_ok"]]
    extra.to_csv(out / "real_elbow_flexion.optical_extra.csv", index=False, float_format="%.6f")
    cfg = (conv / "11_elbowFlexion.toml").read_text().replace(
        "# armtrack config for 11_elbowFlexion (trial 11)",
        "# armtrack config for real_elbow_flexion (the first 8 s of trial 11)").replace(
        "[arm]\n", "[arm]\n# a real elbow: its carrying angle changes with the movement "
        "(docs/real-data.md)\ncarrying_joint = true\n")
    cfg += ("\n[filter]\n# the lab's magnetic field is disturbed (its magnitude varies by 5-15 % "
            "across the room):\n# the magnetometers would pull the heading the wrong way, so "
            "they are not used\nuse_magnetometer = false\n")
    (out / "real_elbow_flexion.toml").write_text(cfg)
    (out / "LICENSE-real-arm-dot").write_text((Path(real) / "LICENSE").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:3]))
