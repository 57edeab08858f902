"""The ISB humerothoracic angles (plane of elevation, elevation, axial rotation) written
beside the contract's five, and the humeral elevation that `compare` scores from them."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from armtrack.angles import HUMEROTHORACIC_COLUMNS, humerothoracic_columns, humerothoracic_deg
from armtrack.compare import ELEVATION, compare
from armtrack.config import ANGLE_COLUMNS


def test_named_poses():
    # (flexion, abduction, rotation) -> (plane of elevation, elevation, axial rotation), deg:
    # abduction raises the arm in the frontal plane (pe 0), flexion in the sagittal plane in
    # front (pe 90); the Y-X-Y sequence reads a pure flexion as pe 90, e 90, ar -90 (its
    # known coupling of ar to pe); hanging or overhead only pe + ar is defined (pe 0).
    cases = {(0, 90, 0): (0, 90, 0), (90, 0, 0): (90, 90, -90), (0, 90, 30): (0, 90, 30),
             (45, 0, 0): (90, 45, -90), (-30, 0, 0): (-90, 30, 90), (0, 0, 0): (0, 0, 0),
             (0, 0, 30): (0, 0, 30), (0, 180, 25): (0, 180, 25),
             # flexed forward to horizontal, then turned 90 deg about the flexed x axis: the
             # humerus points laterally, turned -90 about itself
             (90, 90, 0): (0, 90, -90)}
    got = humerothoracic_deg(list(cases))
    # exact poses: only the float rounding of sin/cos (about 1e-14 deg)
    np.testing.assert_allclose(got, list(cases.values()), rtol=0, atol=1e-9)


def test_the_angles_recompose_the_shoulder_rotation():
    # any shoulder pose, read back with scipy's intrinsic Y-X-Y (independent of armtrack):
    # the same rotation matrix to float rounding (1e-15; 1e-12 allowed)
    rng = np.random.default_rng(7)
    q = rng.uniform([-60, -40, -90], [180, 180, 100], (2000, 3))
    pe, e, ar = humerothoracic_deg(q).T
    R_isb = Rotation.from_euler("YXY", np.c_[pe, -e, ar], degrees=True).as_matrix()
    R_TH = Rotation.from_euler("ZXY", np.c_[q[:, 0], -q[:, 1], q[:, 2]],
                               degrees=True).as_matrix()
    assert np.abs(R_isb - R_TH).max() < 1e-12
    assert ((e >= 0) & (e <= 180)).all() and (np.abs(pe) <= 180).all()


@pytest.mark.parametrize("side", ["right", "left"])
def test_elevation_and_plane_from_the_humerus_direction(side):
    # independently: the humerus's long axis (elbow below the shoulder at the zero pose, -y of
    # H) in the thorax, built from the contract's rotations of that side. The elevation is
    # its angle from the downward vertical; the plane of elevation its direction in the
    # horizontal plane, 0 lateral (+z for the right arm, -z for the left: the contract
    # mirrors the left arm), 90 anterior (+x). The same three numbers give the same ISB angles
    # on either arm. Float rounding only (1e-9 deg allowed).
    rng = np.random.default_rng(3)
    q = rng.uniform([-60, -40, -90], [180, 180, 100], (500, 3))
    s = 1.0 if side == "right" else -1.0
    R = Rotation.from_euler("ZXY", np.c_[q[:, 0], -s * q[:, 1], s * q[:, 2]],
                            degrees=True).as_matrix()
    d = R @ np.array([0.0, -1.0, 0.0])
    elevation = np.rad2deg(np.arccos(-d[:, 1]))
    plane = np.rad2deg(np.arctan2(d[:, 0], s * d[:, 2]))
    got = humerothoracic_deg(q)
    np.testing.assert_allclose(got[:, 1], elevation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[:, 0], plane, rtol=0, atol=1e-9)


def test_nan_rows_and_shapes():
    got = humerothoracic_columns(np.array([[np.nan, 0, 0, 10, 20], [0, 30, 0, 10, 20]]))
    assert list(got) == list(HUMEROTHORACIC_COLUMNS)
    assert all(np.isnan(v[0]) for v in got.values())
    assert got["humeral_elevation_deg"][1] == pytest.approx(30.0, abs=1e-12)
    # (-180, 180], and no -0.0: the arm raised medially in the frontal plane reads +180
    assert humerothoracic_deg([[0, -30, 0]])[0, 0] == 180.0
    assert str(humerothoracic_deg([[0, 90, 0]])[0, 0]) == "0.0"


def test_the_files_leave_the_plane_and_axial_rotation_empty_near_the_vertical():
    # within 15 deg of hanging or overhead only pe + ar is defined (1 / sin(15) = 3.9 times
    # the error of the arm's direction): the CSV columns are NaN there, the elevation kept
    q = np.array([[0, 14.9, 0], [0, 15.1, 0], [170, 0, 0], [160, 0, 0], [5, 5, 40]])
    got = humerothoracic_columns(np.c_[q, np.zeros((5, 2))])
    full = humerothoracic_deg(q)
    empty = np.array([True, False, True, False, True])
    for k, c in ((0, "plane_of_elevation_deg"), (2, "humeral_axial_rotation_deg")):
        assert (np.isnan(got[c]) == empty).all()
        np.testing.assert_array_equal(got[c][~empty], full[~empty, k])
    np.testing.assert_array_equal(got["humeral_elevation_deg"], full[:, 1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        humerothoracic_deg(np.zeros((4, 5)))


def _frames(n=600, fs=60.0):
    t = np.arange(n) / fs
    # arm raised sideways 20-80 deg (abduction), flexion and rotation about it
    opt = np.c_[10 * np.sin(t), 50 + 30 * np.sin(0.7 * t), 15 * np.cos(t),
                np.full(n, 40.0), np.zeros(n)]
    return t, opt


def test_compare_scores_the_humeral_elevation():
    t, opt = _frames()
    ref = pd.DataFrame({"time_s": t, **{c: opt[:, k] for k, c in enumerate(ANGLE_COLUMNS)}})
    # identical angles: zero error on the elevation too
    res = compare(ref, ref, skip_s=0.0)
    assert list(res.derived) == [ELEVATION]
    m = res.derived[ELEVATION]
    assert m.n == len(t) and m.rmse == pytest.approx(0.0, abs=1e-9)
    # a shoulder rotation error moves no arm direction: elevation error 0 (float rounding)
    ine = ref.copy()
    ine["shoulder_rotation_deg"] += 7.0
    m = compare(ine, ref, skip_s=0.0).derived[ELEVATION]
    assert m.rmse == pytest.approx(0.0, abs=1e-9)
    # flexion 0 (arm in the frontal plane): an abduction error of 3 deg is an elevation error
    # of exactly 3 deg
    ref2 = ref.assign(shoulder_flexion_deg=0.0)
    ine2 = ref2.assign(shoulder_abduction_deg=ref2["shoulder_abduction_deg"] + 3.0)
    res2 = compare(ine2, ref2, skip_s=0.0)
    assert res2.derived[ELEVATION].bias == pytest.approx(3.0, abs=1e-9)
    assert res2.derived[ELEVATION].rmse == pytest.approx(3.0, abs=1e-9)
    # report.json carries it under "derived"
    assert res2.to_json_dict()["derived"][ELEVATION]["rmse"] == pytest.approx(3.0, abs=1e-9)


def test_compare_scores_elevation_where_flexion_and_abduction_are():
    t, opt = _frames()
    ref = pd.DataFrame({"time_s": t, **{c: opt[:, k] for k, c in enumerate(ANGLE_COLUMNS)}})
    gappy = ref.copy()
    gappy.loc[100:199, "shoulder_abduction_deg"] = np.nan  # 100 frames: beyond any bridging
    gappy.loc[300:399, "shoulder_rotation_deg"] = np.nan  # the elevation does not need it
    res = compare(ref, gappy, skip_s=0.0)
    assert res.derived[ELEVATION].n == len(t) - 100
    # a reference without rotation still has an elevation; one without abduction has none
    res = compare(ref, ref.drop(columns=["shoulder_rotation_deg"]), skip_s=0.0)
    assert res.derived[ELEVATION].rmse == pytest.approx(0.0, abs=1e-9)
    res = compare(ref, ref.drop(columns=["shoulder_abduction_deg"]), skip_s=0.0)
    assert res.derived == {} and res.to_json_dict()["derived"] == {}


def test_tasks_score_the_humeral_elevation_too(tmp_path):
    """Per task, the elevation is scored over the task's rows as over the whole: with the
    arm in the frontal plane (flexion 0), an abduction error of 2 deg before 5 s and 4 deg
    after is an elevation error of exactly 2 and 4 deg. report.json, report.md and the
    summary across reports carry it beside the task's five."""
    from armtrack.reporting.report import write_report
    from armtrack.reporting.tables import summarize_reports

    t, opt = _frames()  # 10 s at 60 Hz
    ref = pd.DataFrame({"time_s": t, **{c: opt[:, k] for k, c in enumerate(ANGLE_COLUMNS)}})
    ref = ref.assign(shoulder_flexion_deg=0.0)
    ine = ref.assign(shoulder_abduction_deg=ref["shoulder_abduction_deg"]
                     + np.where(t < 5.0, 2.0, 4.0))
    res = compare(ine, ref, skip_s=0.0, segments=[(0.0, 5.0, "early"), (5.0, 10.0, "late")])
    early, late = res.tasks
    assert early.derived[ELEVATION].n == 300 and late.derived[ELEVATION].n == 300
    assert early.derived[ELEVATION].rmse == pytest.approx(2.0, abs=1e-9)
    assert late.derived[ELEVATION].rmse == pytest.approx(4.0, abs=1e-9)
    doc = res.to_json_dict()
    assert doc["tasks"][1]["derived"][ELEVATION]["bias"] == pytest.approx(4.0, abs=1e-9)
    write_report(res, tmp_path / "rep", figures=False)
    md = (tmp_path / "rep" / "report.md").read_text()
    task_part = md.split("## Tasks", 1)[1]
    assert task_part.count("Humeral elevation") == 2  # one row in each task's table
    table = summarize_reports([doc, doc])
    row = table[(table.task == "late") & (table.angle == ELEVATION)].iloc[0]
    assert row.n_recordings == 2 and row.rmse_mean == pytest.approx(4.0, abs=1e-9)
    # without abduction in the reference, the tasks have no elevation either
    res = compare(ine, ref.drop(columns=["shoulder_abduction_deg"]), skip_s=0.0,
                  segments=[(0.0, 5.0, "early")])
    assert res.tasks[0].derived == {} and res.to_json_dict()["tasks"][0]["derived"] == {}
