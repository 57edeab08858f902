"""The landmark forearm: the reference's forearm frame rebuilt from the model's orientations.

The ISB forearm frame takes the elbow centre E from the humerus (the epicondyles) and the
styloids from the forearm, while the elbow turns about a centre o a centimetre or two from
E. A synthetic arm built that way checks :func:`armtrack.angles.landmark_forearm` against
:func:`armtrack.optical.optical_angles` on its markers, and :func:`armtrack.optical.
elbow_centre` against the centre it was built with; the real session checks the effect.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _helpers import ENV, one_error_line, real_arm_dot
from _rotations import Rx, Ry, Rz
from click.testing import CliRunner

from armtrack.angles import (
    ElbowLandmarks,
    contract_angles,
    contract_rotations,
    landmark_forearm,
    landmark_model_pose_deg,
)
from armtrack.cli import main
from armtrack.optical import (
    ELBOW_CENTRE_MIN_SV,
    elbow_centre,
    elbow_landmarks,
    optical_angles,
    segment_frames,
)

DATA = real_arm_dot()
_M = np.diag([1.0, 1.0, -1.0])  # sagittal mirror: a right arm's mirror image is a left arm

# a right arm, mm: thorax landmarks in the lab (= thorax frame), GHJC; about the elbow centre
# o (in H from GHJC) the humerus carries E (its epicondyles +-40 mm along z) and the forearm
# the styloids (forearm-body coordinates about o) and a 3-marker cluster
THORAX = {"IJ": (0, 0, 0), "C7": (-100, 40, 0), "PX": (20, -180, 0), "T8": (-120, -150, 0)}
GHJC = np.array([-20.0, -30.0, 180.0])
O_H = np.array([7.0, -290.0, 10.0])  # o in H, from GHJC: 14 mm distal of E, 7 anterior, 10 lateral
E_FROM_O = np.array([-7.0, 14.0, -10.0])  # E - o in H
US_FROM_O = np.array([3.0, -245.0, -6.0])  # forearm body coordinates about o
RS_FROM_O = np.array([4.0, -242.0, 48.0])
UA_CLUSTER = np.array([[20, -100, 45], [-25, -130, 50], [10, -170, 40]], float)  # in H
LA_CLUSTER = np.array([[15, -180, 30], [-20, -200, 35], [5, -230, 25]], float)  # about o


def arm(q_deg, k_deg):
    """Markers (dict of (N, 3) mm) and body rotations (R_H, R_F: (N, 3, 3) lab) of a right
    arm with shoulder angles q[:, 0:3], and the forearm body turned R_HF = Rz(q4) Rx(k) Ry(q5)
    about o."""
    q, k = np.radians(q_deg), np.radians(k_deg)
    out = {n: [] for n in (*THORAX, "GHJC", "EL", "EM", "US", "RS", "UA1", "UA2", "UA3",
                           "LA1", "LA2", "LA3")}
    RH, RF = [], []
    for i in range(q.shape[0]):
        H = Rz(q[i, 0]) @ Rx(-q[i, 1]) @ Ry(q[i, 2])
        F = H @ Rz(q[i, 3]) @ Rx(k[i]) @ Ry(q[i, 4])
        o = GHJC + H @ O_H
        e = o + H @ E_FROM_O
        pts = {n: np.array(v, float) for n, v in THORAX.items()}
        pts.update(GHJC=GHJC, EL=e + H @ [0, 0, 40.0], EM=e + H @ [0, 0, -40.0],
                   US=o + F @ US_FROM_O, RS=o + F @ RS_FROM_O)
        pts.update({f"UA{j + 1}": GHJC + H @ UA_CLUSTER[j] for j in range(3)})
        pts.update({f"LA{j + 1}": o + F @ LA_CLUSTER[j] for j in range(3)})
        for n, v in pts.items():
            out[n].append(v)
        RH.append(H)
        RF.append(F)
    return {n: np.array(v) for n, v in out.items()}, np.array(RH), np.array(RF)


def smooth_poses(n, seed):
    """(n, 5) deg and (n,) deg carrying: a smooth movement with random amplitudes."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 2 * np.pi, n)
    a, p = rng.uniform(0.5, 1, 6), rng.uniform(0, 2 * np.pi, 6)
    q = np.column_stack([40 + 60 * a[0] * np.sin(s + p[0]), 20 + 30 * a[1] * np.sin(s + p[1]),
                         10 + 50 * a[2] * np.sin(s + p[2]), 70 + 60 * a[3] * np.sin(s + p[3]),
                         40 + 60 * a[4] * np.sin(s + p[4])])
    return q, -8 + 5 * a[5] * np.sin(s + p[5])


@pytest.mark.parametrize("side", ["right", "left"])
def test_landmark_forearm_reads_as_the_markers_do(side):
    static_q, static_k = np.array([[-14.0, 6.0, 44.0, 9.0, 55.0]]), np.array([-10.0])
    q, k = smooth_poses(80, 12)
    mk0, RH0, RF0 = arm(static_q, static_k)
    mk, RH, RF = arm(q, k)
    if side == "left":  # mirror everything: markers, body rotations
        mk0 = {n: v @ _M for n, v in mk0.items()}
        mk = {n: v @ _M for n, v in mk.items()}
        RH0, RF0, RH, RF = (_M @ R @ _M for R in (RH0, RF0, RH, RF))
    static = {n: v[0] for n, v in mk0.items()}
    fr0 = segment_frames(mk0, side)
    H0, F0 = fr0.humerus[0], fr0.forearm[0]
    o0 = (mk0["GHJC"][0] + (RH0[0] @ (O_H if side == "right" else _M @ O_H)))
    lm = elbow_landmarks(static, o0, H0, F0)
    # the model's frames: the static trial's ISB frames carried rigidly by each body
    H = RH @ RH0[0].T @ H0
    F = RF @ RF0[0].T @ F0
    R_TH, R_HF = H, np.swapaxes(H, 1, 2) @ F  # the thorax is the lab
    got, carrying = contract_angles(R_TH, landmark_forearm(R_HF, lm, side), side)
    ref = optical_angles(mk, side, continuous=False)
    # 1e-9 deg: the same construction on exact points (~300 mm from the origin)
    np.testing.assert_allclose(np.degrees(got), ref.angles_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(carrying), ref.carrying_deg, rtol=0, atol=1e-9)
    # without the landmarks the rigid forearm is off by degrees: the construction matters
    plain, _ = contract_angles(R_TH, R_HF, side)
    assert np.abs(np.degrees(plain[:, 3:5]) - ref.angles_deg[:, 3:5]).max() > 2.0
    # and with the centre on E the landmark frame is the rigid one
    e0 = 0.5 * (static["EL"] + static["EM"])
    lm_e = elbow_landmarks(static, e0, H0, F0)
    np.testing.assert_allclose(landmark_forearm(R_HF, lm_e, side), R_HF, rtol=0, atol=1e-12)


def test_landmark_model_pose_inverts_the_landmark_forearm():
    lm = ElbowLandmarks((-0.007, 0.014, -0.0095), (0.003, -0.241, -0.007),
                        (0.003, -0.238, 0.048))
    for side in ("right", "left"):
        for pose in ([-14.0, 6.0, 44.0, 9.0, 55.0], [30.0, 20.0, 10.0, 120.0, -20.0]):
            model = landmark_model_pose_deg(lm, np.array(pose), side)
            R_TH, R_HF = contract_rotations(np.deg2rad(model), side)
            back, _ = contract_angles(R_TH, landmark_forearm(R_HF, lm, side), side)
            # 1e-9 deg: least squares to 1e-12 on a smooth map
            np.testing.assert_allclose(np.degrees(back[0]), pose, rtol=0, atol=1e-9)
            assert abs(model[3] - pose[3]) > 0.1  # the model's elbow differs from the reading
    with pytest.raises(ValueError, match="three finite 3-vectors"):
        ElbowLandmarks.from_dict({"elbow_centre_H": [0, 0], "ulnar_styloid_F": [0, 0, 0],
                                  "radial_styloid_F": [0, 0, 0]})
    assert ElbowLandmarks.from_dict(lm.to_dict()) == lm


def test_elbow_centre_recovers_the_common_point():
    q, k = smooth_poses(200, 3)  # elbow flexion and pronation both vary
    mk0, RH0, _ = arm(np.array([[-14.0, 6.0, 44.0, 9.0, 55.0]]), np.array([-10.0]))
    mk, _, _ = arm(q, k)
    ua = ["UA1", "UA2", "UA3"]
    la = ["LA1", "LA2", "LA3"]
    static = {n: v[0] for n, v in mk0.items()}
    trial = (np.stack([mk[n] for n in ua], 1), np.stack([mk[n] for n in la], 1))
    o, rms, sv = elbow_centre([trial], np.stack([static[n] for n in ua]),
                              np.stack([static[n] for n in la]))
    truth = mk0["GHJC"][0] + RH0[0] @ O_H
    # 1e-6 mm: exact rigid data, a linear least-squares solve
    np.testing.assert_allclose(o, truth, rtol=0, atol=1e-6)
    assert rms < 1e-6 and sv > ELBOW_CENTRE_MIN_SV
    # elbow flexion alone (a single hinge, the shoulder still): the point on the axis is not
    # determined, and the singular value says so
    hinge = np.tile([[-14.0, 6.0, 44.0, 9.0, 55.0]], (200, 1))
    hinge[:, 3] = np.linspace(0, 140, 200)
    mk, _, _ = arm(hinge, np.full(200, -10.0))
    trial = (np.stack([mk[n] for n in ua], 1), np.stack([mk[n] for n in la], 1))
    _, _, sv = elbow_centre([trial], np.stack([static[n] for n in ua]),
                            np.stack([static[n] for n in la]))
    assert sv < 1e-6 < ELBOW_CENTRE_MIN_SV
    with pytest.raises(ValueError, match="no frame with both clusters"):
        elbow_centre([(trial[0] * np.nan, trial[1])], np.zeros((3, 3)), np.zeros((3, 3)))


# --------------------------------------------------------------------------- the real session


def run(*args):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_calibrate_with_landmarks_on_the_real_session(tmp_path):
    conv, opto = DATA / "converted", DATA / "raw" / "OPTO"
    cfg = tmp_path / "session.toml"
    cfg.write_text((conv / "01_N_cali.toml").read_text()
                   + "\n[filter]\nuse_magnetometer = false\n")
    out = tmp_path / "lm.calib.json"
    npose = conv / "01_N_cali.h5"
    res = run("calibrate", npose, "-c", cfg, "--initial-pose-from", conv / "01_N_cali.optical.csv",
              "--landmarks-from", opto / "1.N_cali.c3d", "--elbow-centre-from",
              opto / "3.eProCali.c3d", "--elbow-centre-from", opto / "6.eFlexCali.c3d",
              "-o", out)
    assert res.exit_code == 0, res.output
    assert "elbow centre from 3.eProCali.c3d, 6.eFlexCali.c3d: 18.4 mm" in res.stdout
    d = json.loads(out.read_text())["elbow_landmarks"]
    # the centre 14 mm distal of the epicondyles' midpoint (the capitulum and trochlea lie
    # distal of the epicondyles), measured 18.4 mm in all; 0.05 mm (the quoted figure's
    # rounding): the CSV-free C3D chain is deterministic, this guards the number in the docs
    assert np.linalg.norm(d["centre_from_epicondyles_H_mm"]) == pytest.approx(18.4, abs=0.05)
    assert d["centre_from_epicondyles_H_mm"][1] < -10.0
    assert d["centre_singular_value"] > ELBOW_CENTRE_MIN_SV
    ElbowLandmarks.from_dict(d["landmarks"])
    # usage: one option without the other, --markers alone
    assert "go together" in one_error_line(
        run("calibrate", npose, "-c", cfg, "--landmarks-from", opto / "1.N_cali.c3d",
            "-o", tmp_path / "x.json"))
    assert "go together" in one_error_line(
        run("calibrate", npose, "-c", cfg, "--elbow-centre-from", opto / "3.eProCali.c3d",
            "-o", tmp_path / "x.json"))
    assert "--markers needs" in one_error_line(
        run("calibrate", npose, "-c", cfg, "--markers", tmp_path / "m.toml",
            "-o", tmp_path / "x.json"))
    # a moving "static" trial is refused, naming it
    line = one_error_line(run("calibrate", npose, "-c", cfg, "--landmarks-from",
                              opto / "3.eProCali.c3d", "--elbow-centre-from",
                              opto / "6.eFlexCali.c3d", "-o", tmp_path / "x.json"))
    assert "not a static trial" in line and "3.eProCali.c3d" in line
    assert not (tmp_path / "x.json").exists()
    # a calibration file whose landmarks are malformed is refused when tracking, naming it
    for bad in ({"landmarks": {**d["landmarks"], "elbow_centre_H": [0.0, 0.0]}}, {"x": 1}):
        doc = json.loads(out.read_text())
        doc["elbow_landmarks"] = bad
        badf = tmp_path / "bad.calib.json"
        badf.write_text(json.dumps(doc))
        line = one_error_line(run("track", conv / "11_elbowFlexion.h5", "-c", cfg,
                                  "--calibration", badf, "-o", tmp_path / "a.csv"))
        assert "bad.calib.json" in line and "malformed" in line
        assert not (tmp_path / "a.csv").exists()
