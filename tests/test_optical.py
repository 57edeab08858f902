"""`armtrack optical`: contract joint angles from C3D landmarks.

Synthetic marker sets are built from known angles with the contract's rotations (written
out in this file, not taken from armtrack), so recovering the angles checks the frames, the
decomposition, the mirroring of the left arm and the branch continuity. The real trials
(shared/real-arm-dot, beside the repository) must reproduce the converted optical angles.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _helpers import ENV, one_error_line, real_arm_dot
from _rotations import Rx, Ry, Rz
from click.testing import CliRunner

from armtrack.angles import HUMEROTHORACIC_COLUMNS
from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS
from armtrack.io.c3d import optical_from_c3d, read_c3d_markers
from armtrack.io.csvfiles import read_optical_csv
from armtrack.optical import (
    joint_angles,
    optical_angles,
    repair_landmarks,
    rigid_cluster_angles,
    rigid_fit,
    segment_frames,
    static_reference,
    zxy_angles,
    zxy_near,
)

DATA = real_arm_dot()
# The real recordings sit beside the repository as ../shared/real-arm-dot (CI copies shared/
# there too; see _helpers.real_arm_dot). They are required, not optional: a missing copy
# fails these tests loudly.
needs_data = pytest.mark.usefixtures("real_data_present")


@pytest.fixture
def real_data_present():
    assert (DATA / "raw" / "OPTO").is_dir(), f"real-arm-dot data not found at {DATA}"
C3D = {11: "11._elbowFlexion.c3d", 13: "13.shoulderFlexion.c3d", 1: "1.N_cali.c3d"}
CONVERTED = {11: "11_elbowFlexion", 13: "13_shoulderFlexion", 1: "01_N_cali"}


def run(*args):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)




# --------------------------------------------------------------------------- synthetic markers




def random_rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# landmarks in their segment frames (mm), consistent with the frame definitions: thorax with
# IJ at the origin, C7 behind, PX and T8 below (their midpoints on the y axis); humerus from
# GHJC with the epicondyles +-40 mm along z; forearm from the elbow centre, US on its -y axis
# and RS 50 mm along +z (and 5 mm distal).
THORAX_PTS = {"IJ": (0, 0, 0), "C7": (-100, 40, 0), "PX": (20, -180, 0), "T8": (-120, -150, 0)}
GHJC_T = np.array([-20.0, -30.0, 180.0])
UPPER_ARM, FOREARM = 290.0, 255.0


def right_markers(q_deg, carrying_deg, R_lab, p_lab):
    """Landmarks (N, 3) mm of a right arm with angles q_deg (N, 5) and carrying angles (N,):
    R_TH = Rz(q1) Rx(-q2) Ry(q3), R_HF = Rz(q4) Rx(carrying) Ry(q5); the thorax at (R_lab,
    p_lab) in the lab."""
    q = np.radians(q_deg)
    k = np.radians(carrying_deg)
    out = {name: [] for name in ("IJ", "C7", "PX", "T8", "GHJC", "EL", "EM", "US", "RS")}
    for i in range(q.shape[0]):
        H = Rz(q[i, 0]) @ Rx(-q[i, 1]) @ Ry(q[i, 2])
        F = H @ Rz(q[i, 3]) @ Rx(k[i]) @ Ry(q[i, 4])
        pts = {n: np.array(v, dtype=float) for n, v in THORAX_PTS.items()}
        pts["GHJC"] = GHJC_T
        elbow = GHJC_T + H @ np.array([0.0, -UPPER_ARM, 0.0])
        pts["EL"] = elbow + H @ np.array([0.0, 0.0, 40.0])
        pts["EM"] = elbow + H @ np.array([0.0, 0.0, -40.0])
        pts["US"] = elbow + F @ np.array([0.0, -FOREARM, 0.0])
        pts["RS"] = elbow + F @ np.array([0.0, -FOREARM - 5.0, 50.0])
        for n, v in pts.items():
            out[n].append(p_lab + R_lab @ v)
    return {n: np.array(v) for n, v in out.items()}


def random_poses(rng, n):
    """(n, 5) deg and (n,) deg carrying, inside the principal branch (|abduction| < 85)."""
    q = np.column_stack([rng.uniform(-175, 175, n), rng.uniform(-85, 85, n),
                         rng.uniform(-175, 175, n), rng.uniform(-175, 175, n),
                         rng.uniform(-175, 175, n)])
    return q, rng.uniform(-80, 80, n)


@pytest.mark.parametrize("side", ["right", "left"])
def test_known_angles_are_recovered_from_synthetic_markers(side):
    rng = np.random.default_rng(2024)
    q, k = random_poses(rng, 200)
    R_lab, p_lab = random_rotation(rng), rng.normal(scale=1000, size=3)
    mk = right_markers(q, k, R_lab, p_lab)
    if side == "left":  # the mirror image of a right arm is a left arm with the same angles
        mirror = np.diag([-1.0, 1.0, 1.0])  # any reflection of the lab works
        mk = {n: v @ mirror for n, v in mk.items()}
    res = optical_angles(mk, side, continuous=False)
    # 1e-9 deg: the landmarks are ~1000 mm from the origin (round-off ~1e-13 mm) and the
    # worst-conditioned step is arcsin at |abduction| <= 85 deg (x 11): ~1e-12 deg
    np.testing.assert_allclose(res.angles_deg, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.carrying_deg, k, rtol=0, atol=1e-9)
    assert res.valid.all()


def test_left_arm_frames_follow_the_contract_rotations():
    """Left arm: R_TH = Rz(q1) Rx(+q2) Ry(-q3) of frames whose z points to the subject's right."""
    rng = np.random.default_rng(5)
    q, _ = random_poses(rng, 20)
    mk = right_markers(q, np.zeros(20), np.eye(3), np.zeros(3))
    mk = {n: v * np.array([1.0, 1.0, -1.0]) for n, v in mk.items()}  # sagittal mirror
    fr = segment_frames(mk, "left")
    R_TH = np.swapaxes(fr.thorax, 1, 2) @ fr.humerus
    for i in range(20):
        a, b, c = np.radians(q[i, :3])
        # 1e-12: rotation matrix entries from ~1000 mm coordinates, round-off ~1e-15
        np.testing.assert_allclose(R_TH[i], Rz(a) @ Rx(b) @ Ry(-c), rtol=0, atol=1e-12)
        # the thorax sits at the lab's axes (z toward the subject's right for both sides)
        np.testing.assert_allclose(fr.thorax[i], np.eye(3), rtol=0, atol=1e-12)


def test_branch_is_continuous_through_180_deg_and_the_gimbal_lock():
    """Flexion through 180 deg, abduction through 90 deg (gimbal lock of Z-X-Y), pronation
    through 180 deg: the time series stays on the true, continuous angles."""
    t = np.linspace(0.0, 1.0, 401)
    q = np.column_stack([100 + 150 * t,  # flexion 100 -> 250 deg
                         0.4 + 130 * t,  # abduction 0.4 -> 130.4 deg: no sample at exactly 90
                         20 * np.sin(6 * t),
                         10 + 120 * t,
                         -60 + 250 * t])  # pronation -60 -> 190 deg
    k = -15 + 5 * t
    rng = np.random.default_rng(8)
    mk = right_markers(q, k, random_rotation(rng), rng.normal(scale=500, size=3))
    res = optical_angles(mk, "right")
    # 1e-9 deg: the sample nearest the lock is 0.1 deg from it, where the decomposition is
    # ~1/cos(89.9 deg) ~ 600 times worse conditioned than elsewhere: ~1e-11 deg
    np.testing.assert_allclose(res.angles_deg, q, rtol=0, atol=1e-9)
    # a sample exactly at the lock: only flexion + rotation is defined; flexion is held from
    # the previous sample, so the series stays continuous and the rotation is still exact
    q_lock = q.copy()
    q_lock[:, 1] = 0.3 + 130 * t  # sample 276 is at 90.0 deg
    got = optical_angles(right_markers(q_lock, k, np.eye(3), np.zeros(3)), "right").angles_deg
    assert abs(got[276, 0] - got[275, 0]) < 1e-6 and np.abs(np.diff(got[:, 0])).max() < 1.0
    a, b, c = np.radians(got[276, :3])
    a0, b0, c0 = np.radians(q_lock[276, :3])
    # 1e-9: rotation matrices of exact data at the lock
    np.testing.assert_allclose(Rz(a) @ Rx(-b) @ Ry(c), Rz(a0) @ Rx(-b0) @ Ry(c0), atol=1e-9)
    # per frame (no continuity): the principal branch, |abduction| <= 90 and jumps
    single = optical_angles(mk, "right", continuous=False).angles_deg
    assert np.abs(single[:, 1]).max() <= 90.0 + 1e-9
    assert np.abs(np.diff(single[:, 0])).max() > 170.0


def test_zxy_near_takes_the_solution_nearest_to_a_reference():
    """Abduction 0-150 deg (through the lock), flexion and rotation anywhere: with the true
    angles, a little off, as the reference, zxy_near gives back the true ones (1e-9 rad, the
    conditioning near the lock as above), where zxy_angles keeps |x| <= 90 deg; exactly at
    the lock z is the reference's and the rotation is still exact."""
    rng = np.random.default_rng(21)
    n = 500
    true = np.column_stack([rng.uniform(-3.0, 3.0, n), rng.uniform(-np.pi / 2, 2.6, n),
                            rng.uniform(-3.0, 3.0, n)])
    R = np.array([Rz(a) @ Rx(b) @ Ry(c) for a, b, c in true])
    ref = true + rng.normal(scale=0.2, size=true.shape)  # ~11 deg off
    got = zxy_near(R, ref)
    np.testing.assert_allclose(got, true, rtol=0, atol=1e-9)
    assert (np.abs(zxy_angles(R)[:, 1]) <= np.pi / 2 + 1e-12).all()
    lock = np.array([0.7, np.pi / 2, -0.4])
    out = zxy_near((Rz(lock[0]) @ Rx(lock[1]) @ Ry(lock[2]))[None], np.array([[0.5, 1.5, 0.0]]))
    assert out[0, 0] == 0.5
    a, b, c = out[0]
    np.testing.assert_allclose(Rz(a) @ Rx(b) @ Ry(c), Rz(lock[0]) @ Rx(lock[1]) @ Ry(lock[2]),
                               atol=1e-12)


def test_gaps_give_nan_rows_and_keep_the_continuity():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 60)
    q = np.column_stack([150 + 60 * t, 20 + 0 * t, 10 * t, 30 + 60 * t, 40 + 0 * t])
    mk = right_markers(q, -10 + 0 * t, random_rotation(rng), np.zeros(3))
    mk["US"][10:15] = np.nan  # forearm landmark missing
    mk["C7"][30] = np.nan  # thorax landmark missing
    res = optical_angles(mk, "right")
    gap = np.zeros(60, bool)
    gap[10:15] = gap[30] = True
    assert np.array_equal(~res.valid, gap)
    assert np.isnan(res.angles_deg[gap]).all() and np.isnan(res.carrying_deg[gap]).all()
    # 1e-9 deg as above; the flexion passes 180 deg after the gaps and stays continuous
    np.testing.assert_allclose(res.angles_deg[~gap], q[~gap], rtol=0, atol=1e-9)


def test_joint_angles_of_the_contract_rotations():
    rng = np.random.default_rng(12)
    q, _ = random_poses(rng, 50)
    r = np.radians(q)
    for side in ("right", "left"):
        s = 1 if side == "right" else -1
        R_TH = np.array([Rz(a[0]) @ Rx(-s * a[1]) @ Ry(s * a[2]) for a in r])
        R_HF = np.array([Rz(a[3]) @ Ry(s * a[4]) for a in r])
        ang, carrying = joint_angles(R_TH, R_HF, side, continuous=False)
        # 1e-9 deg: exact rotation matrices, round-off only
        np.testing.assert_allclose(ang, q, rtol=0, atol=1e-9)
        np.testing.assert_allclose(carrying, 0.0, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- landmark repair


def test_rigid_fit_recovers_a_known_transform():
    rng = np.random.default_rng(4)
    ref = rng.normal(scale=50, size=(5, 3))
    R = np.array([random_rotation(rng) for _ in range(10)])
    t = rng.normal(scale=100, size=(10, 3))
    pts = np.einsum("nij,kj->nki", R, ref) + t[:, None]
    w = np.ones((10, 5))
    w[:, 4] = 0.0
    pts[:, 4] += 30.0  # an outlier with weight 0 does not move the fit
    R2, t2 = rigid_fit(ref, pts, w)
    # 1e-9: exact data, round-off of ~100 mm coordinates
    np.testing.assert_allclose(R2, R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-9)


def test_repair_replaces_only_the_landmarks_that_slipped():
    rng = np.random.default_rng(21)
    n = 40
    cluster_local = {"UA1": (20, -100, 45), "UA2": (-25, -130, 50), "UA3": (10, -170, 40)}
    land_local = {"EL": (0, -290, 40), "EM": (0, -290, -40)}
    static = {k: np.array(v, float) for k, v in {**cluster_local, **land_local}.items()}
    R = np.array([random_rotation(rng) for _ in range(n)])
    t = rng.normal(scale=300, size=(n, 3))
    mk = {k: np.einsum("nij,j->ni", R, v) + t for k, v in static.items()}
    truth = {k: v.copy() for k, v in mk.items()}
    mk["EM"][5] += [3.0, 0, 0]  # slipped 3 mm: repaired
    mk["EL"][6] += [0, 1.0, 0]  # 1 mm: within the 1.5 mm threshold, kept
    mk["EL"][7] += [0, 0, 4.0]  # both slipped: both repaired from the cluster
    mk["EM"][7] += [4.0, 0, 0]
    mk["UA2"][8] = np.nan  # cluster marker missing: no repair in that frame
    mk["EM"][8] += [5.0, 0, 0]
    mk["EL"][9] = np.nan  # a missing landmark stays missing
    out, count = repair_landmarks(mk, static, {"upper_arm": ["UA1", "UA2", "UA3"]})
    assert count.tolist() == [0] * 5 + [1, 0, 2] + [0] * 32
    # 1e-9 mm: rigid data, so the repaired landmark is exactly where the cluster puts it
    for f in (5, 7):
        for lm in ("EL", "EM"):
            np.testing.assert_allclose(out[lm][f], truth[lm][f], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(out["EL"][6], mk["EL"][6])
    np.testing.assert_array_equal(out["EM"][8], mk["EM"][8])
    assert np.isnan(out["EL"][9]).all()
    assert np.isnan(mk["UA2"][8]).all() and mk["EM"][5][0] == truth["EM"][5][0] + 3.0  # inputs
    with pytest.raises(ValueError, match="not a static trial"):
        static_reference({"A": rng.normal(scale=50, size=(100, 3))})


CLUSTERS = {"thorax": ("ST1", "ST2", "ST3"), "upper_arm": ("UA1", "UA2", "UA3"),
            "forearm": ("LA1", "LA2", "LA3")}
# cluster markers in their segment's frame, mm from the segment's origin (GHJC, elbow centre)
CLUSTER_LOCAL = {"ST1": (30, -60, 20), "ST2": (35, -90, -25), "ST3": (40, -120, 15),
                 "UA1": (20, -100, 45), "UA2": (-25, -130, 50), "UA3": (10, -170, 40),
                 "LA1": (15, -180, 30), "LA2": (-20, -200, 35), "LA3": (5, -230, 25)}


def with_clusters(q_deg, carrying_deg, R_lab, p_lab):
    """right_markers plus the three marker clusters, each rigid with its segment."""
    mk = right_markers(q_deg, carrying_deg, R_lab, p_lab)
    q, k = np.radians(q_deg), np.radians(carrying_deg)
    for name, local in CLUSTER_LOCAL.items():
        pts = []
        for i in range(q.shape[0]):
            H = Rz(q[i, 0]) @ Rx(-q[i, 1]) @ Ry(q[i, 2])
            F = H @ Rz(q[i, 3]) @ Rx(k[i]) @ Ry(q[i, 4])
            elbow = GHJC_T + H @ np.array([0.0, -UPPER_ARM, 0.0])
            v = {"S": np.array(local, float), "U": GHJC_T + H @ np.array(local, float),
                 "L": elbow + F @ np.array(local, float)}[name[0]]
            pts.append(p_lab + R_lab @ v)
        mk[name] = np.array(pts)
    return mk


def test_rigid_cluster_angles_equal_the_landmark_angles_when_the_landmarks_are_rigid():
    # The forearm hinges about the epicondyle axis only (carrying and pronation held at the
    # static trial's values), so every landmark is rigid with its segment's cluster between
    # the static trial and each frame: the carried landmarks are the measured ones.
    rng = np.random.default_rng(77)
    n = 60
    static_q, static_k = np.array([[-14.0, 6.0, 44.0, 9.0, 55.0]]), np.array([-10.0])
    # a smooth movement (the angles are continuous from frame to frame, as the decomposition
    # expects), with random amplitudes and phases: flexion to 170, elbow to 150 deg
    s = np.linspace(0.0, 2.0 * np.pi, n)[:, None]
    amp, ph = rng.uniform(0.5, 1.0, 4), rng.uniform(0, 2 * np.pi, 4)
    q = np.column_stack([55 + 115 * amp[0] * np.sin(s[:, 0] + ph[0]),
                         25 + 50 * amp[1] * np.sin(s[:, 0] + ph[1]),
                         5 + 80 * amp[2] * np.sin(s[:, 0] + ph[2]),
                         75 + 75 * amp[3] * np.sin(s[:, 0] + ph[3]), np.full(n, 55.0)])
    R_lab, p_lab = random_rotation(rng), rng.normal(scale=1000, size=3)
    static = static_reference(with_clusters(static_q, static_k, R_lab, p_lab))
    mk = with_clusters(q, np.full(n, -10.0), R_lab, p_lab)
    res = rigid_cluster_angles(mk, static, CLUSTERS)
    # 1e-8 deg: a Kabsch fit of 3 markers ~1000 mm from the origin (round-off ~1e-12 mm
    # over ~50 mm baselines, x 57 deg/rad) and the decomposition (~1e-12 deg)
    np.testing.assert_allclose(res.angles_deg, q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.carrying_deg, -10.0, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.angles_deg, optical_angles(mk).angles_deg, rtol=0, atol=1e-8)
    # a landmark that slips moves the landmark angles, not the clusters' (which never read
    # the trial's landmarks); a missing cluster marker is a gap
    mk["US"][3] += [0.0, 0.0, 20.0]
    mk["LA2"][5] = np.nan
    res2 = rigid_cluster_angles(mk, static, CLUSTERS)
    np.testing.assert_array_equal(res2.angles_deg[3], res.angles_deg[3])
    assert abs(optical_angles(mk).angles_deg[3, 4] - q[3, 4]) > 1.0
    assert not res2.valid[5] and np.isnan(res2.angles_deg[5]).all() and res2.valid.sum() == n - 1
    with pytest.raises(ValueError, match="3 or more different markers"):
        rigid_cluster_angles(mk, static, {**CLUSTERS, "forearm": ("LA1", "LA1", "LA2")})


# --------------------------------------------------------------------------- C3D files


def write_c3d(path, markers, rate=100.0, units="mm"):
    """A C3D file with the given {label: (N, 3)} points (NaN = missing), via ezc3d."""
    import ezc3d

    labels = list(markers)
    pts = np.stack([markers[k] for k in labels], axis=1)  # (N, M, 3)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    data = np.ones((4, len(labels), pts.shape[0]))
    data[:3] = pts.transpose(2, 1, 0)
    c["data"]["points"] = data
    c.write(str(path))
    return path


def synthetic_trial(n=30, seed=0, prefix=""):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    q = np.column_stack([10 + 80 * t, 15 + 10 * t, 30 * t, 20 + 90 * t, 50 - 40 * t])
    mk = right_markers(q, -12 + 0 * t, random_rotation(rng), np.array([100.0, 900.0, 50.0]))
    return q, {prefix + k: v for k, v in mk.items()}


def test_cli_writes_angles_with_empty_gap_cells_and_the_time_base(tmp_path):
    q, mk = synthetic_trial()
    mk["RS"][4:6] = np.nan
    src = write_c3d(tmp_path / "trial.c3d", mk)
    out = tmp_path / "out" / "optical.csv"
    res = run("optical", src, "-o", out, "--start-s", "-0.5")
    assert res.exit_code == 0, res.output
    assert "2 gap frame(s)" in res.stdout
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(["time_s", *ANGLE_COLUMNS, "elbow_carrying_deg",
                                 *HUMEROTHORACIC_COLUMNS, "omc_frame"])
    # a frame with a landmark missing: every angle of it empty, the ISB ones too
    assert lines[5].split(",")[1:10] == [""] * 9 and lines[5].split(",")[10] == "4"
    df = read_optical_csv(out)
    # time_s = frame / rate + start_s, written with 6 decimals
    np.testing.assert_allclose(df["time_s"], np.arange(30) / 100.0 - 0.5, rtol=0, atol=5e-7)
    ok = np.ones(30, bool)
    ok[4:6] = False
    assert df[list(ANGLE_COLUMNS)].isna().to_numpy()[~ok].all()
    # 5e-4 deg: C3D files store float32 coordinates (6e-5 mm at ~1000 mm; over the 50 mm
    # styloid baseline 7e-5 deg each; measured 3e-5 here, up to 1.1e-4 over seeds 0-4); the
    # CSV's %.6f adds 5e-7
    np.testing.assert_allclose(df[list(ANGLE_COLUMNS)].to_numpy()[ok], q[ok], rtol=0, atol=5e-4)


def test_marker_config_maps_roles_to_other_labels(tmp_path):
    q, mk = synthetic_trial(prefix="R_")
    src = write_c3d(tmp_path / "trial.c3d", mk)
    cfg = tmp_path / "markers.toml"
    cfg.write_text("[markers]\n" + "".join(f'{r} = "R_{r}"\n' for r in
                                           ("IJ", "C7", "PX", "T8", "GHJC", "EL", "EM", "US",
                                            "RS")))
    out = tmp_path / "optical.csv"
    assert run("optical", src, "-o", out, "--markers", cfg).exit_code == 0
    df = read_optical_csv(out)
    # 5e-4 deg: float32 C3D coordinates (see above)
    np.testing.assert_allclose(df[list(ANGLE_COLUMNS)].to_numpy(), q, rtol=0, atol=5e-4)
    # without the config the default labels are missing: the error lists what the file has
    line = one_error_line(run("optical", src, "-o", tmp_path / "x.csv"))
    assert "no point labelled 'IJ'" in line and "R_IJ, R_C7" in line and "trial.c3d" in line
    assert not (tmp_path / "x.csv").exists()


def test_cli_errors_are_one_line_without_output(tmp_path, monkeypatch):
    _, mk = synthetic_trial(n=5)
    src = write_c3d(tmp_path / "trial.c3d", mk)
    out = tmp_path / "optical.csv"
    bad_cfg = tmp_path / "bad.toml"
    bad_cfg.write_text('[markers]\nIJ = "IJ"\nXX = "foo"\n')
    assert "markers.XX" in one_error_line(run("optical", src, "-o", out, "--markers", bad_cfg))
    text = tmp_path / "notes.c3d"
    text.write_text("not a c3d file\n" * 100)
    assert "not a C3D file" in one_error_line(run("optical", text, "-o", out))
    trunc = tmp_path / "trunc.c3d"
    trunc.write_bytes(src.read_bytes()[:700])  # ezc3d itself would not return on this file
    assert "truncated" in one_error_line(run("optical", trunc, "-o", out))
    assert "needs --repair-from" in one_error_line(
        run("optical", src, "-o", out, "--repair-threshold-mm", "2"))
    assert "file not found" in one_error_line(run("optical", tmp_path / "none.c3d", "-o", out))
    assert "Missing option" in one_error_line(run("optical", src))
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # as if ezc3d were not installed
    assert "pip install 'armtrack[c3d]'" in one_error_line(run("optical", src, "-o", out))
    assert not out.exists()


# --------------------------------------------------------------------------- real data


def converted(trial):
    ref = pd.read_csv(DATA / "converted" / f"{CONVERTED[trial]}.optical.csv")
    extra = pd.read_csv(DATA / "converted" / f"{CONVERTED[trial]}.optical_extra.csv")
    return ref, extra


@needs_data
@pytest.mark.parametrize("trial", [11, 13])
def test_real_trials_reproduce_the_converted_angles(trial):
    ref, extra = converted(trial)
    frames = extra["omc_frame"].to_numpy()
    ok = extra["ref_ok"].to_numpy() == 1
    start_s = float(np.mean(ref["time_s"] - frames / 120.0))
    res = optical_from_c3d(DATA / "raw" / "OPTO" / C3D[trial], start_s=start_s,
                           repair_from=DATA / "raw" / "OPTO" / C3D[1])
    a = res.angles
    diff = np.abs(a.angles_deg[frames] - ref[list(ANGLE_COLUMNS)].to_numpy())
    # 0.1 deg on ref_ok rows, as the issue asks (measured: 3e-4 deg, where repaired
    # landmarks differ in the last digits of the rigid fit)
    assert diff[ok].max() < 0.1
    assert np.array_equal(a.repaired[frames][ok], extra["landmarks_repaired"].to_numpy()[ok])
    # the carrying angle too (same 0.1 deg)
    assert np.abs(a.carrying_deg[frames] - extra["elbow_carrying_deg"])[ok].max() < 0.1
    # time_s: the CSVs' 1 us resolution (they round to 6 decimals)
    assert np.abs(res.time_s[frames] - ref["time_s"]).max() < 1.5e-6
    # without repair, rows whose landmarks the converter did not repair match to the CSV's
    # 6 decimals (5e-7 deg; 1e-5 leaves room for float32 C3D coordinates)
    plain = optical_from_c3d(DATA / "raw" / "OPTO" / C3D[trial], start_s=start_s).angles
    kept = extra["landmarks_repaired"].to_numpy() == 0
    d0 = np.abs(plain.angles_deg[frames] - ref[list(ANGLE_COLUMNS)].to_numpy())
    assert d0[kept].max() < 1e-5


@needs_data
def test_cli_on_a_real_trial(tmp_path):
    out = tmp_path / "13.optical.csv"
    res = run("optical", DATA / "raw" / "OPTO" / C3D[13], "-o", out, "--start-s", "1.830998",
              "--repair-from", DATA / "raw" / "OPTO" / C3D[1])
    assert res.exit_code == 0, res.output
    mine = pd.read_csv(out)
    ref, extra = converted(13)
    rows = mine.set_index("omc_frame").loc[extra["omc_frame"]]
    ok = extra["ref_ok"].to_numpy() == 1
    diff = np.abs(rows[list(ANGLE_COLUMNS)].to_numpy() - ref[list(ANGLE_COLUMNS)].to_numpy())
    assert diff[ok].max() < 0.1  # as the issue asks
    # time_s: 1 us CSV resolution on both sides
    assert np.abs(rows["time_s"].to_numpy() - ref["time_s"].to_numpy()).max() < 1.5e-6
    assert read_c3d_markers(DATA / "raw" / "OPTO" / C3D[13]).n_frames == len(mine)


def test_a_trial_without_any_complete_frame_is_refused(tmp_path):
    """GHJC missing in every frame: before, exit 0 and a CSV whose every angle cell was
    empty ("30 gap frame(s) (100.0 %)"); now exit 2 naming the landmark, nothing written."""
    _, mk = synthetic_trial()
    mk["GHJC"][:] = np.nan
    src = write_c3d(tmp_path / "trial.c3d", mk)
    out = tmp_path / "out" / "optical.csv"
    line = one_error_line(run("optical", src, "-o", out))
    assert line == (f"armtrack: error: {src}: no frame has all the landmarks, so no angle can "
                    "be computed: GHJC (GHJC) missing in every frame; check the marker labels "
                    "(--markers) or the C3D's gaps")
    assert not out.parent.exists()


def test_two_landmarks_on_one_marker_is_a_config_error(tmp_path):
    _, mk = synthetic_trial()
    src = write_c3d(tmp_path / "trial.c3d", mk)
    cfg = tmp_path / "markers.toml"
    cfg.write_text('[markers]\nIJ = "C7"\n')
    line = one_error_line(run("optical", src, "-o", tmp_path / "o.csv", "--markers", cfg))
    assert f"{cfg}: 'markers.IJ' and 'markers.C7' both name the point 'C7'" in line \
        or f"{cfg}: 'markers.C7' and 'markers.IJ' both name the point 'C7'" in line


def test_the_shipped_marker_config_is_the_default():
    from armtrack.io.c3d import default_marker_config, load_marker_config

    cfg = load_marker_config(Path(__file__).resolve().parents[1] / "configs" / "markers.toml")
    assert cfg == default_marker_config()
