"""The carrying angle (issue 8, item 1): a fixed valgus rotation of the forearm between the
elbow flexion and the pronation joint, `[arm] carrying_angle_deg`."""

from __future__ import annotations

import json
from dataclasses import replace as dataclasses_replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _rotations import Rx, Ry, Rz
from click.testing import CliRunner

from armtrack.angles import contract_angles
from armtrack.calibration import Calibration, calibrate
from armtrack.cli import main
from armtrack.config import config_from_dict
from armtrack.errors import ConfigError
from armtrack.io.calibfile import read_calibration, write_calibration
from armtrack.model import ArmModel
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

ROOT = Path(__file__).resolve().parents[1]
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
CARRY = 12.0  # deg, a typical adult carrying angle (10-15 deg)


def carried(side="right", carry=CARRY, **arm):
    return config_from_dict({"arm": {"side": side, "carrying_angle_deg": carry, **arm}})


@pytest.mark.parametrize("side", ["right", "left"])
def test_forearm_frame_is_turned_by_the_carrying_angle_and_reads_it_back(side):
    """R_HF = Rz(q4) Rx(-s c) Ry(s q5) exactly; the contract decomposition gives back q4 and q5
    as the elbow and pronation angles and -c as the carrying column (the optical reference's
    elbow_carrying_deg sign). Exact up to rounding (1e-12)."""
    s = 1.0 if side == "right" else -1.0
    m = ArmModel(carried(side))
    assert not m.config.arm.contract_axes
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.2, 1.2, size=(100, 5))
    R_TH, R_HF = m.segment_rotations_batch(q)
    c = np.deg2rad(CARRY)
    expect = np.array([Rz(d) @ Rx(-s * c) @ Ry(s * e) for *_, d, e in q])
    np.testing.assert_allclose(R_HF, expect, atol=1e-12)
    ang, g = contract_angles(R_TH, R_HF, side)
    np.testing.assert_allclose(ang, q, atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(g), -CARRY, atol=1e-10)
    # Pinocchio's own forward kinematics agree with the vectorised chain
    R_TF = m.segment_rotations(q[0])[1]
    np.testing.assert_allclose(R_TF, R_TH[0] @ R_HF[0], atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_kernel_equals_pinocchio_with_a_carrying_angle(side):
    """The compiled kernel reads the carrying rotation off the Pinocchio joint placement: the
    12 readings agree to 1e-9 (double precision), with oblique axes too."""
    m = ArmModel(carried(side, elbow_axis=[0.1, 0.0, 0.995],
                         pronation_axis=[0.0, (1.0 if side == "right" else -1.0), 0.17]))
    rng = np.random.default_rng(5)
    q, dq, ddq = rng.normal(size=(3, 100, 5)) * np.array([[1.0], [3.0], [30.0]])[:, :, None]
    np.testing.assert_allclose(m.measure(q, dq, ddq), m.measure_pinocchio_batch(q, dq, ddq),
                               atol=1e-9)


def test_forearm_sensor_rates_equal_finite_differences_of_poses():
    """Gyro of the forearm sensor = the body rate of its pose, by central differences of the
    poses the chain gives (h = 1e-6 s; truncation ~h^2 |omega''| ~ 1e-12 rad/s, rounding
    ~eps / h ~ 2e-10 rad/s). Measured 1.4e-11 rad/s (|omega| 2.3 rad/s; 1.4e-9 with h = 1e-5,
    1.4e-7 with 1e-4: truncation); asserted to 1e-9, 5x the rounding bound."""
    m = ArmModel(carried())
    rng = np.random.default_rng(6)
    q0, dq = rng.uniform(-1, 1, 5), rng.normal(size=5)
    h = 1e-6
    R = [m.frame_pose(q0 + k * h * dq, "forearm").rotation for k in (-1, 1)]
    W = R[0].T @ R[1] / (2 * h)  # ~ skew(omega) in the sensor frame
    omega = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
    np.testing.assert_allclose(m.measure(q0[None], dq[None], np.zeros((1, 5)))[0, 6:9], omega,
                               rtol=0, atol=1e-9)


def test_tracking_with_the_right_carrying_angle_is_as_accurate_as_without_one():
    """An arm with 12 deg of carrying angle, tracked with it configured: worst-angle RMSE
    within 0.5 deg (paper noise, magnetometers; measured 0.34 deg, shoulder rotation), as on
    the contract's arm (0.1-0.4 deg). Tracked with the contract's chain instead, the misfit
    goes into the elbow (measured 1.29 deg; asserted > 1.0 to show that the key matters)."""
    cfg = carried()
    sim = simulate("touch-nose", cfg, seed=1, errors=SensorErrors(), repetitions=3)
    k = int(3 * sim.fs)
    truth = np.rad2deg(sim.q[k:])  # the joint coordinates are the contract angles here

    def worst(config):
        res = track_recording(sim.recording(), config)
        return np.sqrt(((res.angles_deg[k:] - truth) ** 2).mean(axis=0)).max()

    assert worst(sim.nominal_config) <= 0.5
    assert worst(config_from_dict({"arm": {"carrying_angle_deg": 0.0}})) > 1.0


def test_the_calibration_keeps_the_carrying_angle_it_was_made_with(tmp_path):
    """track --calibration uses the calibration's carrying angle whatever the config says
    (mountings and model must agree): bit-identical angles. The JSON round-trips it, and a
    file from before the key existed (no entry) leaves the config's value."""
    cfg = carried()
    sim = simulate("touch-nose", cfg, seed=2, errors=SensorErrors(), repetitions=1)
    rec = sim.recording()
    cal = calibrate(rec, cfg)
    assert cal.carrying_angle_deg == CARRY
    path = tmp_path / "c.json"
    write_calibration(path, cal)
    back = read_calibration(path)
    assert back.carrying_angle_deg == CARRY
    plain = config_from_dict({})
    a = track_recording(rec, cfg, cal)
    b = track_recording(rec, plain, back)
    assert np.array_equal(a.angles_deg, b.angles_deg)
    old = cal.to_dict()
    del old["carrying_angle_deg"]
    assert Calibration.from_dict(old).apply_to_config(plain).arm.carrying_angle_deg == 0.0


def test_a_bad_carrying_angle_names_the_key_or_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"'arm\.carrying_angle_deg' must be between -30"):
        config_from_dict({"arm": {"carrying_angle_deg": 45}})
    with pytest.raises(ConfigError, match=r"'arm\.carrying_angle_deg' must be a number"):
        config_from_dict({"arm": {"carrying_angle_deg": "12"}})
    sim = simulate("touch-nose", config_from_dict({}), seed=2, errors=SensorErrors(),
                   repetitions=1)
    d = calibrate(sim.recording(), config_from_dict({})).to_dict()
    d["carrying_angle_deg"] = 90.0
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(Exception, match="carrying_angle_deg 90.0 is not between -30 and 30"):
        read_calibration(path)


def test_calibrate_carrying_from_cli(tmp_path):
    """calibrate --carrying-from reads the reference's elbow_carrying_deg over the still
    period (here a constant -7.5 deg: carrying angle 7.5 deg), stores it, and track
    --calibration uses it (its sidecar holds the calibration)."""
    s = ROOT / "data-samples" / "touch_nose_right"
    ref = pd.read_csv(f"{s}.optical.csv")
    ref["elbow_carrying_deg"] = -7.5
    ref_path = tmp_path / "ref.csv"
    ref.to_csv(ref_path, index=False)
    cal = tmp_path / "c.json"
    r = CliRunner().invoke(main, ["calibrate", f"{s}.h5", "-c", f"{s}.toml", "-o", str(cal),
                                  "--carrying-from", str(ref_path)], env=ENV)
    assert r.exit_code == 0, r.output
    assert "carrying angle from ref.csv: 7.5 deg" in r.output
    assert json.loads(cal.read_text())["carrying_angle_deg"] == pytest.approx(7.5, abs=1e-12)
    out = tmp_path / "t.angles.csv"
    r = CliRunner().invoke(main, ["track", f"{s}.h5", "-c", f"{s}.toml", "--calibration",
                                  str(cal), "-o", str(out)], env=ENV)
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["calibration"]["carrying_angle_deg"] == pytest.approx(7.5, abs=1e-12)


def test_calibrate_carrying_from_a_reference_without_the_column_is_one_line(tmp_path):
    s = ROOT / "data-samples" / "touch_nose_right"
    huge = tmp_path / "huge.csv"
    ref = pd.read_csv(f"{s}.optical.csv")
    ref["elbow_carrying_deg"] = -40.0
    ref.to_csv(huge, index=False)
    for path, why in ((Path(f"{s}.optical.csv"), "no elbow_carrying_deg column"),
                      (huge, "carrying angle of 40.0 deg over the still period")):
        out = tmp_path / "c.json"
        r = CliRunner().invoke(main, ["calibrate", f"{s}.h5", "-c", f"{s}.toml", "-o", str(out),
                                      "--carrying-from", str(path)], env=ENV)
        assert r.exit_code == 2
        assert why in r.output and str(path) in r.output
        assert len(r.output.strip().splitlines()) == 1
        assert not out.exists()


# --- the carrying joint: a third elbow degree of freedom ([arm] carrying_joint) -----------

def jointed(side="right", **arm):
    return config_from_dict({"arm": {"side": side, "carrying_angle_deg": CARRY,
                                     "carrying_joint": True, **arm},
                             "calibration": {"self_calibration": "off"}})


@pytest.mark.parametrize("side", ["right", "left"])
def test_carrying_joint_chain_and_kernel(side):
    """Six joints, the fifth a varus-valgus rotation about the carrying axis: R_HF =
    Rz(e) Rx(-s (c + g)) Ry(s p) exactly (1e-12), the decomposition reads e and p back, and
    the compiled kernel equals Pinocchio's forward kinematics (1e-9)."""
    s = 1.0 if side == "right" else -1.0
    m = ArmModel(jointed(side))
    assert m.n_joints == 6 and m.config.arm.angle_joints == (0, 1, 2, 3, 5)
    rng = np.random.default_rng(7)
    q = rng.uniform(-1.0, 1.0, size=(100, 6))
    R_TH, R_HF = m.segment_rotations_batch(q)
    c = np.deg2rad(CARRY)
    expect = np.array([Rz(d) @ Rx(-s * (c + g)) @ Ry(s * e) for *_, d, g, e in q])
    np.testing.assert_allclose(R_HF, expect, atol=1e-12)
    ang, g = contract_angles(R_TH, R_HF, side)
    np.testing.assert_allclose(ang, q[:, [0, 1, 2, 3, 5]], atol=1e-12)
    np.testing.assert_allclose(g, -(c + q[:, 4]), atol=1e-12)
    q, dq, ddq = rng.normal(size=(3, 100, 6)) * np.array([[1.0], [3.0], [30.0]])[:, :, None]
    np.testing.assert_allclose(m.measure(q, dq, ddq), m.measure_pinocchio_batch(q, dq, ddq),
                               atol=1e-9)


def _varying_carrying_recording(seed=3):
    """Touch-nose on an arm whose carrying angle swings by +-8 deg (0.4 Hz) after the still
    period: IMU readings from the six-joint chain plus the paper's white noise."""
    from armtrack.recording import Recording, SensorData

    cfg = jointed()
    sim = simulate("touch-nose", cfg, seed=seed, errors=SensorErrors(), repetitions=2)
    t = sim.time_s
    w = 2 * np.pi * 0.4
    A = np.deg2rad(8.0)
    on = t > sim.still_s
    tt = np.where(on, t - sim.still_s, 0.0)
    g = np.where(on, A * (1 - np.cos(w * tt)) / 2, 0.0)  # starts at rest, smooth
    dg = np.where(on, A * w * np.sin(w * tt) / 2, 0.0)
    ddg = np.where(on, A * w * w * np.cos(w * tt) / 2, 0.0)
    ddg[on.argmax()] = 0.0
    ins = lambda a, b: np.insert(a, 4, b, axis=1)  # noqa: E731
    z = ArmModel(cfg).measure(ins(sim.q, g), ins(sim.dq, dg), ins(sim.ddq, ddg))
    rng = np.random.default_rng(seed)
    z = z + rng.normal(size=z.shape) * np.sqrt(np.tile(np.r_[[0.001] * 3, [0.01] * 3], 2))
    sens = [SensorData(label, label, z[:, 6 * k + 3:6 * k + 6], z[:, 6 * k:6 * k + 3])
            for k, label in enumerate(("Right Upper Arm", "Right Wrist"))]
    rec = Recording(time_s=t, fs=sim.fs, upper_arm=sens[0], forearm=sens[1], dt=1 / sim.fs)
    return rec, np.rad2deg(sim.q), int(sim.still_s * sim.fs)


def test_carrying_joint_follows_a_moving_carrying_angle():
    """With the carrying angle swinging by 8 deg, the six-joint filter keeps every angle
    within 0.6 deg RMSE (paper noise; measured 0.14-0.35 deg), while the five-joint chain
    with the same fixed carrying angle puts the swing into the other angles (measured
    5.5 deg pronation, 3.2 abduction; asserted > 1.0 for the worst)."""
    rec, truth, k = _varying_carrying_recording()
    cfg = jointed()
    worst = {}
    for joint in (True, False):
        c = cfg.replace(arm=dataclasses_replace(cfg.arm, carrying_joint=joint))
        res = track_recording(rec, c)
        worst[joint] = np.sqrt(((res.angles_deg[k:] - truth[k:]) ** 2).mean(axis=0)).max()
    assert worst[True] <= 0.6
    assert worst[False] > 1.0


@pytest.mark.parametrize("side", ["right", "left"])
def test_abduction_beyond_90_deg_reads_as_such_through_the_decomposition(side):
    """Abduction to 120 deg (the Z-X-Y sequence passes its gimbal lock at 90): with the
    carrying joint the angles are decomposed from the segment orientations, and they must
    stay on the arm's continuous branch, as the filter's own coordinates and a continuous
    optical decomposition do. Before the fix flexion and rotation read 180 deg above 90 deg
    of abduction (RMSE 96 deg, peaks 180). Paper noise, 12 deg carrying angle: worst-angle
    RMSE within 0.6 deg (measured 0.17-0.18 deg, both arms; 3x for other noise draws),
    flexion and rotation peaks within 2 deg (measured 0.6-0.75 deg, at the lock)."""
    sim = simulate("planar", carried(side), seed=5, errors=SensorErrors(), joint="abduction",
                   amplitude_deg=120.0)
    cfg = sim.nominal_config.replace(arm=dataclasses_replace(sim.nominal_config.arm,
                                                             carrying_joint=True))
    res = track_recording(sim.recording(), cfg)
    k = int(3 * sim.fs)
    e = res.angles_deg[k:] - np.rad2deg(sim.q[k:])
    assert np.rad2deg(sim.q[:, 1]).max() > 115.0  # the motion does pass 90 deg
    assert np.sqrt((e ** 2).mean(axis=0)).max() <= 0.6
    assert np.abs(e[:, [0, 2]]).max() <= 2.0


def test_carrying_joint_streaming_and_smoothing_are_consistent():
    """Block by block equals one block, bit for bit; the smoother runs on the six-joint state
    and is no worse than the filter (worst angle, measured 0.27 vs 0.38 deg; the 0.02 deg
    slack is a tenth of the noise-driven error)."""
    rec, truth, k = _varying_carrying_recording(seed=4)
    cfg = jointed()
    a = track_recording(rec, cfg, chunk_size=97)
    b = track_recording(rec, cfg, chunk_size=100000)
    assert np.array_equal(a.angles_deg, b.angles_deg)
    s = track_recording(rec, cfg, smooth=True)
    rmse = lambda r: np.sqrt(((r.angles_deg[k:] - truth[k:]) ** 2).mean(axis=0)).max()  # noqa: E731
    assert rmse(s) <= rmse(a) + 0.02
    assert np.isfinite(s.sd_deg).all()


def test_carrying_joint_must_be_a_boolean():
    with pytest.raises(ConfigError, match=r"'arm\.carrying_joint' must be true or false"):
        config_from_dict({"arm": {"carrying_joint": 1}})


def test_carrying_joint_limits():
    """With rom_limits the carrying joint is held within +-carrying_limit_deg (8 deg by
    default) and the five contract angles keep their limits; without rom_limits all are free."""
    from armtrack.tracker import filter_params

    cfg = jointed()
    p = filter_params(cfg, 1 / 128)
    np.testing.assert_allclose(np.rad2deg(p.rom_lo), [-60, -40, -90, -10, -8, -180], atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(p.rom_hi), [180, 180, 100, 160, 8, 180], atol=1e-12)
    free = cfg.replace(filter=dataclasses_replace(cfg.filter, rom_limits=False))
    assert np.isinf(filter_params(free, 1 / 128).rom_lo).all()


def test_carrying_joint_through_a_gap():
    """A 1 s gap in both sensors (NaN rows: predict only, with the hold matrix) on the
    six-joint state: every output is finite, the gap's 128 samples are counted as
    predict-only, and the one-sigma grows through the gap (its end above its start)."""
    from dataclasses import replace as dc_replace

    rec, truth, k = _varying_carrying_recording(seed=5)
    i0, i1 = k + 256, k + 384
    bad = {name: dc_replace(getattr(rec, name), acc=getattr(rec, name).acc.copy(),
                            gyro=getattr(rec, name).gyro.copy())
           for name in ("upper_arm", "forearm")}
    for s in bad.values():
        s.acc[i0:i1] = np.nan
        s.gyro[i0:i1] = np.nan
    res = track_recording(dc_replace(rec, **bad), jointed())
    assert np.isfinite(res.angles_deg).all() and np.isfinite(res.sd_deg).all()
    assert res.stats["n_predict_only_samples"] == i1 - i0
    assert (res.sd_deg[i1 - 1] > res.sd_deg[i0]).all()
