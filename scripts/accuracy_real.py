"""`make accuracy-real`: real trials 11 and 13 from the raw files, end to end.

raw DOT CSV -> `armtrack import xsens-dot` -> `armtrack optical` (C3D, landmark repair from
the N-pose) -> `armtrack calibrate` on the N-pose (trial 1), with and without the functional
pronation axis from trial 3, or with the carrying angle the N-pose's optical reference shows
-> `armtrack track` -> `armtrack compare --align --ref-ok`.
Prints a table of RMSE, r and peak error per angle, and writes out/real/accuracy-real.md.
Two tables without the filter follow: the angles from the gyroscopes alone
(:func:`relative_orientation_table`) and from perfectly known sensor orientations, the
landmarks carried by the marker clusters on the sensors (:func:`rigid_sensor_table`).
Needs ../shared/real-arm-dot (or REAL=path).
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REAL = Path(os.environ.get("REAL", ROOT.parent / "shared" / "real-arm-dot"))


def require_real() -> None:
    """Exit 2 with one line when the session's folder is not there (a clone elsewhere)."""
    if not (REAL / "raw").is_dir() or not (REAL / "converted").is_dir():
        print(f"{Path(sys.argv[0]).name}: the real-arm-dot session is not at {REAL} (it "
              "needs raw/ and converted/); give its folder: make ... REAL=/path/to/"
              "real-arm-dot", file=sys.stderr)
        raise SystemExit(2)
OUT = ROOT / "out" / "real"
STAMP = {1: "154846", 3: "155153", 6: "155427", 11: "155835", 13: "160121"}
C3D = {1: "1.N_cali.c3d", 3: "3.eProCali.c3d", 6: "6.eFlexCali.c3d",
       11: "11._elbowFlexion.c3d", 13: "13.shoulderFlexion.c3d"}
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
         True, True, True),
        # the forearm reported as the reference builds it (the epicondyles on the humerus),
        # about the elbow centre that trials 3 and 6's marker clusters show
        ("functional + trunk + carrying joint + landmark forearm, magnetometers on",
         "landmarks", True, True, False),
        ("functional + trunk + carrying joint + landmark forearm, smoothed, magnetometers on",
         "landmarks", True, True, True),
        # and each sensor's mounting tilt re-aligned on the trial's first 0.25 s in the optical
        # start pose, as the orientation pipeline aligns (track --realign-at-start)
        ("functional + trunk + carrying joint + landmark forearm, magnetometers on, "
         "re-aligned at the start", "landmarks", True, True, False),
        ("functional + trunk + carrying joint + landmark forearm, smoothed, magnetometers on, "
         "re-aligned at the start", "landmarks", True, True, True))
ELEVATION = "humeral_elevation_deg"  # compare's derived angle (report.json "derived")
COLS = ("shoulder_flexion_deg", "shoulder_abduction_deg", "shoulder_rotation_deg",
        "elbow_flexion_deg", "forearm_pronation_deg")


def arm(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "armtrack", *map(str, args)], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)


def session_calibration(out: Path = OUT, trials: tuple[int, ...] = ()) -> Path:
    """The session's calibration of the recommended settings, from the raw files: trials 1,
    3 and 6 (and ``trials``) imported, the N-pose's optical angles, and the N-pose
    calibrated with the functional pronation axis (trial 3) and the landmark forearm (the
    elbow centre from trials 3 and 6). Returns out/landmarks.calib.json."""
    out.mkdir(parents=True, exist_ok=True)
    for t in (1, 3, 6, *trials):
        arm("import", "xsens-dot", *sorted((REAL / "raw" / "IMU").glob(f"*_{STAMP[t]}.csv.gz")),
            "-o", out / f"{t:02d}.h5")
    arm("optical", REAL / "raw" / "OPTO" / C3D[1], "-o", out / "01.optical.csv",
        "--start-s", START[1], "--repair-from", REAL / "raw" / "OPTO" / C3D[1])
    cfg = out / "session.toml"
    cfg.write_text((REAL / "converted" / "01_N_cali.toml").read_text()
                   + "\n[filter]\nuse_magnetometer = false\n")
    opto = REAL / "raw" / "OPTO"
    arm("calibrate", out / "01.h5", "-c", cfg, "--initial-pose-from", out / "01.optical.csv",
        "--functional", out / "03.h5", "--landmarks-from", opto / C3D[1],
        "--elbow-centre-from", opto / C3D[3], "--elbow-centre-from", opto / C3D[6],
        "-o", out / "landmarks.calib.json")
    return out / "landmarks.calib.json"


def main() -> int:
    require_real()
    conv = REAL / "converted"
    session_calibration(OUT, trials=(11, 13))
    for t in (11, 13):
        arm("optical", REAL / "raw" / "OPTO" / C3D[t], "-o", OUT / f"{t:02d}.optical.csv",
            "--start-s", START[t], "--repair-from", REAL / "raw" / "OPTO" / C3D[1])
    cfg = OUT / "session.toml"
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "-o", OUT / "plain.calib.json")
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "--functional", OUT / "03.h5", "-o", OUT / "functional.calib.json")
    # the carrying angle the N-pose's optical reference shows (10.4 deg), contract axes
    arm("calibrate", OUT / "01.h5", "-c", cfg, "--initial-pose-from", OUT / "01.optical.csv",
        "--carrying-from", OUT / "01.optical.csv", "-o", OUT / "carrying.calib.json")
    lines = ["# armtrack on the real trials (ref_ok rows, after --align)", "",
             "| trial | calibration | " + " | ".join(f"{c[:-4]} RMSE (r, peak)" for c in COLS)
             + " | humeral elevation (ISB) RMSE (r, peak) |", "|---|---|" + "---|" * 6]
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
                "-o", ang, "--no-progress", *(["--smooth"] if smooth else []),
                *(["--realign-at-start"] if "re-aligned" in kind else []))
            rep = OUT / f"{t:02d}.{tag}.report"
            arm("compare", ang, conv / f"{NAME[t]}.optical.csv", "--align", "--skip-s", "0",
                "--ref-ok", conv / f"{NAME[t]}.optical_extra.csv", "-o", rep, "--no-figures")
            report = json.loads((rep / "report.json").read_text())
            m = {**report["angles"], **report["derived"]}
            cells = [f"{m[c]['rmse']:.1f} ({m[c]['r']:.3f}, {m[c]['peak']:.0f})"
                     for c in (*COLS, ELEVATION)]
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
    lines += rigid_sensor_table(conv)
    lines += calibration_trials_table(conv)
    (OUT / "accuracy-real.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def relative_orientation_table(conv: Path) -> list[str]:
    """The five angles (and the carrying angle) from the gyroscopes alone.

    R_TH(t) = R_T,s3 R_s3,s1(t) R_s1,H and R_HF(t) = R_H,s1 R_s1,s2(t) R_s2,F with the
    N-pose calibration's mountings and biases (s1, s2, s3: the upper-arm, forearm and
    sternum sensors): the relative orientations R_s3,s1 and R_s1,s2 start at the optical
    pose of the trial's first sample and are integrated from the gyros (no accelerometer, no
    kinematic model). Decomposed as the contract does (Z-X-Y), on ref_ok rows, without clock
    alignment. It shows what the sensors' own motion says about each angle.
    """
    import numpy as np
    import pandas as pd
    from scipy.spatial.transform import Rotation

    from armtrack.io.calibfile import read_calibration
    from armtrack.io.opal import read_recording
    from armtrack.optical import joint_angles

    cal = read_calibration(OUT / "plain.calib.json")
    cols = COLS + ("elbow_carrying_deg",)
    out = ["", "## The angles from the gyroscopes alone", "",
           "RMSE (bias) in degrees on ref_ok rows of the relative orientations integrated "
           "from the gyroscopes, started at the optical ones (see `relative_orientation_"
           "table` in scripts/accuracy_real.py):", "",
           "| trial | " + " | ".join(c[:-4].replace("_", " ") for c in cols) + " |",
           "|---|" + "---|" * len(cols)]
    for t in (11, 13):
        rec = read_recording(OUT / f"{t:02d}.h5", "Right Upper Arm", "Right Wrist",
                             thorax_label="Sternum")
        opt = pd.read_csv(OUT / f"{t:02d}.optical.csv")
        t_ok = pd.read_csv(conv / f"{NAME[t]}.optical.csv")["time_s"].to_numpy()
        ok = np.interp(rec.time_s, t_ok, pd.read_csv(conv / f"{NAME[t]}.optical_extra.csv")
                       ["ref_ok"].to_numpy()) > 0.5
        # R_T,s3, R_H,s1 and R_F,s2
        M3, M1, M2 = cal.thorax.mounting, cal.upper_arm.mounting, cal.forearm.mounting
        # rad per sample, sensor frames; the sternum starts a few samples late (NaN: still)
        w1, w2, w3 = (np.nan_to_num((s.gyro - c.gyro_bias) * rec.dt) for s, c in (
            (rec.upper_arm, cal.upper_arm), (rec.forearm, cal.forearm),
            (rec.thorax, cal.thorax)))
        ref = np.column_stack([np.interp(rec.time_s, opt["time_s"], opt[c]) for c in cols])
        a, b, c, d, e, g = np.deg2rad(ref[0])
        S31 = M3.T @ Rotation.from_euler("ZXY", [a, -b, c]).as_matrix() @ M1
        S12 = M1.T @ Rotation.from_euler("ZXY", [d, g, e]).as_matrix() @ M2
        R_TH, R_HF = np.empty((len(rec), 3, 3)), np.empty((len(rec), 3, 3))
        for k in range(len(rec)):
            R_TH[k], R_HF[k] = M3 @ S31 @ M1.T, M1 @ S12 @ M2.T
            R1 = Rotation.from_rotvec(w1[k]).as_matrix()
            S31 = Rotation.from_rotvec(-w3[k]).as_matrix() @ S31 @ R1
            S12 = R1.T @ S12 @ Rotation.from_rotvec(w2[k]).as_matrix()
        ang, carrying = joint_angles(R_TH, R_HF)
        err = np.column_stack([ang, carrying])[ok] - ref[ok]
        out.append(f"| {t} | " + " | ".join(
            f"{np.sqrt(np.mean(err[:, i] ** 2)):.1f} ({err[:, i].mean():+.1f})"
            for i in range(len(cols))) + " |")
    return out


@functools.cache
def _markers(t: int) -> dict:
    """Landmarks and cluster markers of trial t's C3D file: name -> (N, 3) mm (read once;
    the callers do not modify the arrays)."""
    from armtrack.io.c3d import DEFAULT_CLUSTERS, marker_arrays, read_c3d_markers
    from armtrack.optical import LANDMARKS

    c3d = read_c3d_markers(REAL / "raw" / "OPTO" / C3D[t])
    names = list(LANDMARKS) + [m for ms in DEFAULT_CLUSTERS.values() for m in ms]
    return dict(zip(names, marker_arrays(c3d, names), strict=True))


def _landmark_sensor_angles(t: int, static: dict):
    """(N, 5) deg: perfect sensors with the landmark forearm, as track reports it with the
    landmark calibration. The thorax and the humerus (GHJC, EL, EM) are carried by their
    clusters; the styloids by the wrist cluster's rotation about the elbow centre, which the
    upper-arm cluster carries (the centre from trials 3 and 6's clusters, as `calibrate
    --elbow-centre-from` finds it). Orientations and that one shared point, nothing else:
    what a sensor method with exact orientations and the model's elbow would report."""
    import numpy as np

    from armtrack.io.c3d import DEFAULT_CLUSTERS
    from armtrack.optical import cluster_motion, elbow_centre, joint_angles, segment_frames

    up, fo, th = (DEFAULT_CLUSTERS[k] for k in ("upper_arm", "forearm", "thorax"))
    stat = {k: np.stack([static[m] for m in v]) for k, v in
            (("up", up), ("fo", fo), ("th", th))}
    moves = [_markers(m) for m in (3, 6)]
    o, _, _ = elbow_centre([(np.stack([mk[m] for m in up], 1), np.stack([mk[m] for m in fo], 1))
                            for mk in moves], stat["up"], stat["fo"])
    mk = _markers(t)

    def pose(names, ref):
        return cluster_motion(ref, np.stack([mk[m] for m in names], 1))

    (Rt, dt), (Ru, du), (Rf, _) = pose(th, stat["th"]), pose(up, stat["up"]), pose(fo, stat["fo"])
    by = lambda R, d, k: np.einsum("nij,j->ni", R, static[k]) + d  # noqa: E731
    o_t = np.einsum("nij,j->ni", Ru, o) + du  # the centre, carried by the upper arm
    pts = {k: by(Rt, dt, k) for k in ("IJ", "C7", "PX", "T8")}
    pts.update({k: by(Ru, du, k) for k in ("GHJC", "EL", "EM")})
    pts.update({k: np.einsum("nij,j->ni", Rf, static[k] - o) + o_t for k in ("US", "RS")})
    fr = segment_frames(pts)
    return joint_angles(np.swapaxes(fr.thorax, 1, 2) @ fr.humerus,
                        np.swapaxes(fr.humerus, 1, 2) @ fr.forearm)[0]


def _rigid_cells(t: int, frames, ref, ok, landmark: bool = False) -> str:
    """Table cells "RMSE (bias, r)" of the perfect-sensor angles of trial t's C3D frames
    ``frames`` (M,) against ``ref`` (M, 5) deg on the rows ``ok`` (M,) bool; landmark: with
    the landmark forearm (:func:`_landmark_sensor_angles`)."""
    import numpy as np

    from armtrack.angles import humerothoracic_deg
    from armtrack.io.c3d import DEFAULT_CLUSTERS
    from armtrack.optical import rigid_cluster_angles, static_reference

    static = static_reference(_markers(1))  # the N-pose, mm
    ang = (_landmark_sensor_angles(t, static) if landmark else
           rigid_cluster_angles(_markers(t), static, DEFAULT_CLUSTERS).angles_deg)
    a, r = ang[frames][ok], np.asarray(ref, dtype=float)[ok]
    fin = np.all(np.isfinite(a - r), axis=1)
    a, r = a[fin], r[fin]
    # the five angles, then the humeral elevation of the shoulder angles (as compare derives it)
    a = np.c_[a, humerothoracic_deg(a[:, :3])[:, 1]]
    r = np.c_[r, humerothoracic_deg(r[:, :3])[:, 1]]
    e = a - r
    return " | ".join(f"{np.sqrt(np.mean(e[:, i] ** 2)):.1f} ({e[:, i].mean():+.1f}, "
                      f"{np.corrcoef(a[:, i], r[:, i])[0, 1]:.3f})" for i in range(6))


def rigid_sensor_table(conv: Path) -> list[str]:
    """What perfectly tracked sensors would score: the landmarks carried by the clusters.

    The optical marker clusters sit on the DOT housings (data README), so a cluster moves as
    its sensor does. Every landmark's N-pose position is carried rigidly by each segment's
    cluster (:func:`armtrack.optical.rigid_cluster_angles`); the thorax, humerus and forearm
    frames are built from the landmarks their own cluster carries and decomposed as the
    reference is. That is what a sensor-orientation method (any filter, any pipeline) would
    report with perfect orientations and the N-pose alignment. Scored against the converted
    reference on its ref_ok rows (matched by ``omc_frame``, same clock: no alignment).
    """
    import pandas as pd

    out = ["", "## What perfectly tracked sensors would score", "",
           "RMSE (bias, r) in degrees on ref_ok rows of the angles of the N-pose landmarks "
           "carried rigidly by each segment's marker cluster, which sits on its sensor "
           "(`armtrack.optical.rigid_cluster_angles`):", "",
           "| trial | " + " | ".join(c[:-4].replace("_", " ") for c in COLS)
           + " | humeral elevation (ISB) |", "|---|" + "---|" * 6]
    for t in (11, 13):
        ref = pd.read_csv(conv / f"{NAME[t]}.optical.csv")
        extra = pd.read_csv(conv / f"{NAME[t]}.optical_extra.csv")
        for landmark in (False, True):
            out.append(f"| {t}{', landmark forearm' * landmark} | " + _rigid_cells(
                t, extra["omc_frame"].to_numpy(), ref[list(COLS)].to_numpy(),
                extra["ref_ok"].to_numpy() == 1, landmark) + " |")
    return out


def calibration_trials_table(conv: Path) -> list[str]:
    """Trials 3 and 6, the session's calibration movements, tracked like 11 and 13.

    Their optical start is not in the data's README: ``optical --sync-to`` finds it. They
    have no ref_ok flags, so every frame with landmarks is scored. Trial 3 is the functional
    calibration's own input (its pronation axis); trial 6 is used by nothing (its elbow axis
    was refused) except, with trial 3, for the landmark calibration's elbow centre (so both
    are in-sample there). Tracked with the best run's settings (functional calibration,
    sternum sensor, carrying joint, magnetometers as the survey decides), with and without
    the landmark forearm, and the perfect-sensor angles for comparison.
    """
    import pandas as pd

    out = ["", "## Trials 3 and 6: the calibration movements", "",
           "RMSE (r) in degrees on every frame (no ref_ok flags), after --align; the optical "
           "start from `armtrack optical --sync-to`. Trial 3 is the functional calibration's "
           "input, and both trials the landmark calibration's elbow centre (in-sample on "
           "those rows). Perfect sensors: RMSE (bias, r), as above.", "",
           "| trial | run | " + " | ".join(c[:-4].replace("_", " ") for c in COLS)
           + " | humeral elevation (ISB) |", "|---|---|" + "---|" * 6]
    tcfg = OUT / "calibration-trials.toml"
    tcfg.write_text((conv / f"{NAME[11]}.toml").read_text().replace(
        "[arm]\n", "[arm]\ncarrying_joint = true\n") + "\n[filter]\nuse_magnetometer = true\n")
    notes = []
    for t in (3, 6):
        opt = OUT / f"{t:02d}.optical.csv"
        arm("optical", REAL / "raw" / "OPTO" / C3D[t], "-o", opt, "--sync-to",
            OUT / f"{t:02d}.h5", "--repair-from", REAL / "raw" / "OPTO" / C3D[1])
        for calib, smooth, realign in (("functional", False, False),
                                       ("functional", True, False),
                                       ("landmarks", True, False), ("landmarks", True, True)):
            tag = f"{t:02d}.{calib}{'-smoothed' * smooth}{'-realigned' * realign}"
            arm("track", OUT / f"{t:02d}.h5", "-c", tcfg, "--calibration",
                OUT / f"{calib}.calib.json", "--initial-pose-from", opt, "-o",
                OUT / f"{tag}.angles.csv", "--no-progress", *(["--smooth"] * smooth),
                *(["--realign-at-start"] * realign))
            arm("compare", OUT / f"{tag}.angles.csv", opt, "--align", "--skip-s", "0",
                "-o", OUT / f"{tag}.report", "--no-figures")
            report = json.loads((OUT / f"{tag}.report" / "report.json").read_text())
            m = {**report["angles"], **report["derived"]}
            run = ("landmark forearm, " if calib == "landmarks" else "") + (
                "smoothed" if smooth else "filter") + (", re-aligned at the start" * realign)
            out.append(f"| {t} | {run} | " + " | ".join(
                f"{m[c]['rmse']:.1f} ({m[c]['r']:.3f})" for c in (*COLS, ELEVATION)) + " |")
        st = json.loads((OUT / f"{t:02d}.landmarks-smoothed.angles.json").read_text())["stats"]
        notes.append(f"trial {t}: " + (
            "magnetometers used" if st["magnetometer_used"] else
            "magnetometers left out by the field survey ("
            + ("dip " + ", ".join("n/a" if v is None else f"{v:+.1f}"
                                 for v in st["magnetometer_dip_change_deg"])
               + " deg from the N-pose's"
               if st["magnetometer_field_verdict"] == "dip" else
               "readings off the N-pose's magnitude: " + ", ".join(
                   f"{100 * v:.0f} %" for v in st["magnetometer_disturbed_fraction"]))
            + "; upper arm, forearm)"))
        ref = pd.read_csv(opt)
        for landmark in (False, True):
            out.append(f"| {t} | perfect sensors{', landmark forearm' * landmark} | "
                       + _rigid_cells(t, ref["omc_frame"].to_numpy(),
                                      ref[list(COLS)].to_numpy(),
                                      ref[list(COLS)].notna().all(axis=1).to_numpy(),
                                      landmark) + " |")
    out += ["", "Magnetometers (the default, as the survey decides): " + "; ".join(notes) + "."]
    return out


if __name__ == "__main__":
    raise SystemExit(main())
