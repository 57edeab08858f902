"""`make accuracy-real`: real trials 11 and 13 from the raw files, end to end.

raw DOT CSV -> `armtrack import xsens-dot` -> `armtrack optical` (C3D, landmark repair from
the N-pose) -> `armtrack calibrate` on the N-pose (trial 1), with and without the functional
pronation axis from trial 3, or with the carrying angle the N-pose's optical reference shows
-> `armtrack track` -> `armtrack compare --align --ref-ok`.
Prints a table of RMSE, r and peak error per angle, and writes out/real/accuracy-real.md.
Needs ../shared/real-arm-dot (or REAL=path).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REAL = Path(os.environ.get("REAL", ROOT.parent / "shared" / "real-arm-dot"))
OUT = ROOT / "out" / "real"
STAMP = {1: "154846", 3: "155153", 11: "155835", 13: "160121"}
C3D = {1: "1.N_cali.c3d", 11: "11._elbowFlexion.c3d", 13: "13.shoulderFlexion.c3d"}
NAME = {1: "01_N_cali", 11: "11_elbowFlexion", 13: "13_shoulderFlexion"}
# optical start on the imported files' time base, s (docs/real-data.md, "time base")
START = {1: -0.812337, 11: -0.434833, 13: 1.830998}
# (label, calibration file, trunk sensor, carrying joint, smoother): before and after each
# model change; magnetometers off (the session config) unless the label says otherwise
RUNS = (("plain", "plain", False, False, False),
        ("functional", "functional", False, False, False),
        ("functional + trunk", "functional", True, False, False),
        ("functional + trunk, smoothed", "functional", True, False, True),
        ("carrying angle + trunk", "carrying", True, False, False),
        ("carrying angle + trunk, smoothed", "carrying", True, False, True),
        ("functional + trunk + carrying joint", "functional", True, True, False),
        ("functional + trunk + carrying joint, smoothed", "functional", True, True, True),
        # the trial's config as it comes, magnetometers left on: the field survey
        # ([filter] mag_disturbed_max_fraction) has to find the lab's field disturbed by itself
        ("functional + trunk + carrying joint, magnetometers on", "functional",
         True, True, False),
        ("functional + trunk + carrying joint, smoothed, magnetometers on", "functional",
         True, True, True))
COLS = ("shoulder_flexion_deg", "shoulder_abduction_deg", "shoulder_rotation_deg",
        "elbow_flexion_deg", "forearm_pronation_deg")


def arm(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "armtrack", *map(str, args)], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    conv = REAL / "converted"
    for t in (1, 3, 11, 13):
        arm("import", "xsens-dot", *sorted((REAL / "raw" / "IMU").glob(f"*_{STAMP[t]}.csv.gz")),
            "-o", OUT / f"{t:02d}.h5")
    for t in (1, 11, 13):
        arm("optical", REAL / "raw" / "OPTO" / C3D[t], "-o", OUT / f"{t:02d}.optical.csv",
            "--start-s", START[t], "--repair-from", REAL / "raw" / "OPTO" / C3D[1])
    cfg = OUT / "session.toml"
    cfg.write_text((conv / "01_N_cali.toml").read_text()
                   + "\n[filter]\nuse_magnetometer = false\n")
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "-o", OUT / "plain.calib.json")
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "--functional", OUT / "03.h5", "-o", OUT / "functional.calib.json")
    # the carrying angle the N-pose's optical reference shows (10.4 deg), contract axes
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "--carrying-from", OUT / "01.optical.csv", "-o", OUT / "carrying.calib.json")
    lines = ["# armtrack on the real trials (ref_ok rows, after --align)", "",
             "| trial | calibration | " + " | ".join(f"{c[:-4]} RMSE (r, peak)" for c in COLS)
             + " |", "|---|---|" + "---|" * 5]
    for t in (11, 13):
        for kind, calib, trunk, joint, smooth in RUNS:
            # the trial's config: magnetometers off (disturbed lab) or left on, trunk sensor
            # on or off, the carrying angle a filter joint or not
            mag = "magnetometers on" in kind
            tcfg = OUT / f"{t:02d}.trunk-{str(trunk).lower()}{'-cj' * joint}{'-mag' * mag}.toml"
            tcfg.write_text((conv / f"{NAME[t]}.toml").read_text().replace(
                "[arm]\n", f"[arm]\ncarrying_joint = {str(joint).lower()}\n")
                + f"\n[filter]\nuse_magnetometer = {str(mag).lower()}\n"
                f"trunk_sensor = {str(trunk).lower()}\n")
            tag = kind.replace(" + ", "-").replace(", ", "-").replace(" ", "-")
            ang = OUT / f"{t:02d}.{tag}.angles.csv"
            arm("track", OUT / f"{t:02d}.h5", "-c", tcfg, "--calibration",
                OUT / f"{calib}.calib.json", "--initial-pose-from", OUT / f"{t:02d}.optical.csv",
                "-o", ang, "--no-progress", *(["--smooth"] if smooth else []))
            rep = OUT / f"{t:02d}.{tag}.report"
            arm("compare", ang, conv / f"{NAME[t]}.optical.csv", "--align", "--skip-s", "0",
                "--ref-ok", conv / f"{NAME[t]}.optical_extra.csv", "-o", rep, "--no-figures")
            m = json.loads((rep / "report.json").read_text())["angles"]
            cells = [f"{m[c]['rmse']:.1f} ({m[c]['r']:.3f}, {m[c]['peak']:.0f})" for c in COLS]
            lines.append(f"| {t} | {kind} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    lines += ["", "plain: N-pose biases and tilt, contract axes, the thorax taken as still. "
              "functional: plus the pronation axis from trial 3 (hinge fit). carrying "
              "angle: plain, plus `[arm] carrying_angle_deg` from the N-pose's optical "
              "reference (`calibrate --carrying-from`, 10.4 deg). + carrying joint: "
              "`[arm] carrying_joint = true`, the carrying angle a filter joint (a third "
              "elbow degree of freedom). + trunk: the "
              "thorax tracked as a moving frame with the sternum sensor (armtrack.trunk). "
              "smoothed: `track --smooth`. Magnetometers off (`use_magnetometer = "
              "false`) except on the rows \"magnetometers on\", which leave the default on: "
              "the field survey (`[filter] mag_disturbed_max_fraction`) then finds 53 % of "
              "trial 13's upper-arm readings off the N-pose's magnitude and leaves them out "
              "there; trial 11 keeps them. "
              "Tracking uses the converted trial's config (its "
              "mountings); the optical reference is the converted one (the C3D chain above "
              "reproduces it within 3e-4 deg on ref_ok rows, see tests/test_optical.py)."]
    lines += relative_orientation_table(conv)
    (OUT / "accuracy-real.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def relative_orientation_table(conv: Path) -> list[str]:
    """The elbow's three rotations from the gyroscopes alone, against the optical ones.

    R_HF(t) = R_H,s1 R_s1,s2(t) R_s2,F with the N-pose calibration's mountings and biases:
    R_s1,s2 starts at the optical R_HF of the trial's first sample and is integrated from
    both gyros (no accelerometer, no kinematic model). Decomposed as the contract does
    (Z-X-Y), on ref_ok rows, without clock alignment. It shows what the sensors' relative
    motion says about elbow flexion, the carrying angle and pronation.
    """
    import numpy as np
    import pandas as pd
    from scipy.spatial.transform import Rotation

    from armtrack.io.calibfile import read_calibration
    from armtrack.io.opal import read_recording
    from armtrack.optical import zxy_angles

    cal = read_calibration(OUT / "plain.calib.json")
    cols = ("elbow_flexion_deg", "elbow_carrying_deg", "forearm_pronation_deg")
    out = ["", "## The elbow from the gyroscopes alone", "",
           "RMSE (bias) in degrees on ref_ok rows of the relative orientation integrated "
           "from both gyroscopes, started at the optical one (see `relative_orientation_"
           "table` in scripts/accuracy_real.py):", "",
           "| trial | elbow flexion | carrying angle | pronation |", "|---|---|---|---|"]
    for t in (11, 13):
        rec = read_recording(OUT / f"{t:02d}.h5", "Right Upper Arm", "Right Wrist")
        opt = pd.read_csv(OUT / f"{t:02d}.optical.csv")
        t_ok = pd.read_csv(conv / f"{NAME[t]}.optical.csv")["time_s"].to_numpy()
        ok = np.interp(rec.time_s, t_ok, pd.read_csv(conv / f"{NAME[t]}.optical_extra.csv")
                       ["ref_ok"].to_numpy()) > 0.5
        M1, M2 = cal.upper_arm.mounting, cal.forearm.mounting  # R_H,s1 and R_F,s2
        w1 = (rec.upper_arm.gyro - cal.upper_arm.gyro_bias) * rec.dt  # rad, sensor frames
        w2 = (rec.forearm.gyro - cal.forearm.gyro_bias) * rec.dt
        ref = np.column_stack([np.interp(rec.time_s, opt["time_s"], opt[c]) for c in cols])
        S = M1.T @ Rotation.from_euler("ZXY", ref[0], degrees=True).as_matrix() @ M2
        R_HF = np.empty((len(rec), 3, 3))
        for k in range(len(rec)):
            R_HF[k] = M1 @ S @ M2.T
            S = Rotation.from_rotvec(-w1[k]).as_matrix() @ S \
                @ Rotation.from_rotvec(w2[k]).as_matrix()
        e = np.rad2deg(zxy_angles(R_HF))[ok] - ref[ok]
        out.append(f"| {t} | " + " | ".join(
            f"{np.sqrt(np.mean(e[:, i] ** 2)):.1f} ({e[:, i].mean():+.1f})" for i in range(3))
            + " |")
    return out


if __name__ == "__main__":
    raise SystemExit(main())
