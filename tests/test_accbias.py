"""Accelerometer bias from rests in different orientations (`[calibration] accel_bias`).

The sphere fit (armtrack.accbias) on synthetic rests with a known bias, its refusal where
the rests cannot tell, the rest finder fed block by block against one block, the mounting
re-alignment against a calibration on bias-free readings, and the whole tracking run on a
simulated daily-life recording, whose rests are in many orientations.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _helpers import ENV
from click.testing import CliRunner

from armtrack.accbias import (
    MAX_SD,
    MIN_RESTS,
    RestCollector,
    corrected_calibration,
    estimate_accel_bias,
    fit_sphere,
    still_acc_sd,
)
from armtrack.calibration import Calibration, calibrate, rotation_angle_deg
from armtrack.cli import main
from armtrack.config import GRAVITY, config_from_dict, default_config
from armtrack.errors import ConfigError
from armtrack.io.opal import write_opal
from armtrack.recording import SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

BIAS = np.array([0.04, -0.03, 0.05])  # m/s^2, the size the realistic simulations draw


def _directions(rng, n, spread_deg):
    """(n, 3) unit vectors within spread_deg of -x (the hanging arm's gravity reading)."""
    out = []
    while len(out) < n:
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        if np.degrees(np.arccos(np.clip(-v[0], -1, 1))) <= spread_deg:
            out.append(v)
    return np.array(out)


def _off(cfg):
    return cfg.replace(calibration=dataclasses.replace(cfg.calibration, accel_bias="off",
                                                       self_calibration="off"))


def test_the_sphere_fit_recovers_a_bias_from_rests_all_around():
    """12 rests within 90 deg of hanging, each mean off by 3 mm/s^2 of noise (a 2 s rest
    of 0.1 m/s^2 noise): the bias within 3 of its stated one-sigma and 5 mm/s^2, the
    radius within 5 mm/s^2 of g."""
    rng = np.random.default_rng(5)
    u = _directions(rng, 12, 90.0)
    means = GRAVITY * u + BIAS + rng.normal(scale=0.003, size=u.shape)
    fit = fit_sphere(means)
    assert fit.applied and fit.reason is None and fit.n_rests == 12
    err = np.abs(fit.bias - BIAS)
    assert (err < 3 * fit.sd).all() and (err < 0.005).all(), (fit.bias, fit.sd)
    assert abs(fit.radius - GRAVITY) < 0.005
    assert fit.sd.max() < MAX_SD


def test_one_bad_rest_does_not_carry_the_fit():
    """A 13th 'rest' 0.5 m/s^2 off the sphere (the arm still on a moving bus): the soft
    L1 loss keeps the estimate within 5 mm/s^2, where least squares would be pulled."""
    rng = np.random.default_rng(6)
    u = _directions(rng, 12, 90.0)
    means = GRAVITY * u + BIAS + rng.normal(scale=0.003, size=u.shape)
    means = np.vstack([means, 1.05 * GRAVITY * _directions(rng, 1, 60.0) + BIAS])
    fit = fit_sphere(means)
    assert fit.applied
    np.testing.assert_allclose(fit.bias, BIAS, atol=0.005)


def test_rests_in_one_orientation_leave_the_bias_alone():
    """Rests within 2 deg of one another (touch-nose, doorknob: every rest in the initial
    pose) show the bias along one direction only, which a scale error would show as well:
    not applied, the bias reported as zero, the reason given."""
    rng = np.random.default_rng(7)
    u = _directions(rng, 8, 2.0)
    fit = fit_sphere(GRAVITY * u + BIAS + rng.normal(scale=0.003, size=u.shape))
    assert not fit.applied
    assert (fit.bias == 0).all()
    assert "rests in too few orientations" in fit.reason
    assert fit.sd.max() > MAX_SD


def test_too_few_rests_are_not_fitted():
    fit = fit_sphere(GRAVITY * np.eye(3))
    assert not fit.applied and fit.reason == f"3 rests, {MIN_RESTS} needed"


def _quiet_and_moving(seed=3, fs=100.0):
    """(n, 12) readings: 6 quiet spells of known lengths and specific forces, 1.5 s apart of
    rotation at 1 rad/s; noise 0.01 rad/s and 0.05 m/s^2 (seeded)."""
    rng = np.random.default_rng(seed)
    rests_s = [3.0, 1.2, 2.0, 0.3, 4.0, 2.5]  # the 0.3 s and 1.2 s ones are too short
    rows, truth = [], []
    for k, sec in enumerate(rests_s):
        n = int(round(sec * fs))
        f = np.array([GRAVITY * np.cos(0.3 * k), GRAVITY * np.sin(0.3 * k), 0.1 * k])
        block = np.zeros((n, 12))
        block[:, 3:6] = f
        block[:, 9:12] = f[::-1]
        rows.append(block)
        truth.append((f, n))
        if k < len(rests_s) - 1:
            m = np.zeros((int(1.5 * fs), 12))
            m[:, 0:3] = m[:, 6:9] = [1.0, 0.0, 0.0]
            m[:, 3:6] = m[:, 9:12] = [0.0, GRAVITY, 0.0]
            rows.append(m)
    x = np.vstack(rows)
    x[:, [0, 1, 2, 6, 7, 8]] += rng.normal(scale=0.01, size=(x.shape[0], 6))
    x[:, [3, 4, 5, 9, 10, 11]] += rng.normal(scale=0.05, size=(x.shape[0], 6))
    return x, truth, fs


def test_the_rest_finder_finds_each_rest_and_its_reading():
    """Each rest of at least MIN_REST_S (0.5 s) is found; its mean is its reading within
    4 sigma of the noise mean (0.05 / sqrt(n)); the 0.3 s and 1.2 s ones are not. A rest
    is counted from the end of its first quiet window to its end less half a window (the
    tail), so it holds n - window + 1 - tail samples, or one or two more where a window
    that reaches a sample or two back into the motion still looks quiet (one sample of
    1 rad/s in a 50-sample window is 0.02 rad/s of mean)."""
    x, truth, fs = _quiet_and_moving()
    c = RestCollector(1.0 / fs, np.zeros((2, 3)), np.full((2, 3), 0.05))
    c.add(x)
    w, t = c.window, c.tail
    assert (w, t, c.min_count) == (50, 25, 50)
    kept = [(f, n) for f, n in truth if n - w + 1 - t >= c.min_count]
    for k, flip in ((0, False), (1, True)):
        means, counts = c.rests(k)
        assert len(means) == len(kept) == 4
        for (f, n), m, cnt in zip(kept, means, counts, strict=True):
            assert n - w + 1 - t <= cnt <= n - w + 3 - t
            np.testing.assert_allclose(m, f[::-1] if flip else f,
                                       atol=4 * 0.05 / np.sqrt(cnt))


@pytest.mark.parametrize("sizes", [(1, 7, 49, 50, 51, 333), (5000,), (100,)])
def test_the_rest_finder_block_by_block_equals_one_block(sizes):
    """Blocks of any size (1 sample; edges inside rests, inside windows) give the same rests
    as the whole array: counts exactly, means to rounding (1e-12 m/s^2)."""
    x, _, fs = _quiet_and_moving()
    whole = RestCollector(1.0 / fs, np.zeros((2, 3)), np.full((2, 3), 0.05))
    whole.add(x)
    parts = RestCollector(1.0 / fs, np.zeros((2, 3)), np.full((2, 3), 0.05))
    i, j = 0, 0
    while i < len(x):
        n = sizes[j % len(sizes)]
        parts.add(x[i:i + n])
        i, j = i + n, j + 1
    for k in range(2):
        (m1, c1), (m2, c2) = whole.rests(k), parts.rests(k)
        np.testing.assert_array_equal(c1, c2)
        np.testing.assert_allclose(m1, m2, rtol=0, atol=1e-12)


def test_a_gap_ends_a_rest():
    """A NaN row in the middle of a rest splits it in two: both halves count when long."""
    x, _, fs = _quiet_and_moving()
    x[150, 3] = np.nan  # inside the first rest (3 s)
    c = RestCollector(1.0 / fs, np.zeros((2, 3)), np.full((2, 3), 0.05))
    c.add(x)
    means, counts = c.rests(0)
    assert len(means) == 5  # the 4 long enough, the first in two
    # rows 0-149 before the gap: windows ending at rows w-1 .. 149; after it, the first
    # window without row 150 ends at row 150 + w, and the rest ends at row 299; each
    # less its tail
    assert counts[0] == 150 - c.window + 1 - c.tail
    assert counts[1] == 300 - 150 - c.window - c.tail


def _daily(side="left", seconds=120.0, seed=11):
    sim = simulate("daily", default_config(side), seed=seed, errors=SensorErrors.realistic(),
                   duration_s=seconds)
    return sim, sim.nominal_config.replace(calibration=dataclasses.replace(
        sim.nominal_config.calibration, self_calibration="off"))


def test_the_realignment_equals_a_calibration_on_bias_free_readings():
    """The mounting turned by D (a - b to a) against calibrate() on readings with b taken
    off: the same within 0.01 deg. (Composing two smallest rotations differs from the one
    smallest rotation by a turn about gravity of about half the product of their angles:
    3 deg x 0.3 deg / 2 = 0.008 deg here.) The bias is stored for the tracker."""
    sim, cfg = _daily(seconds=12.0)
    rec = sim.recording()
    b = {"upper_arm": BIAS, "forearm": -BIAS}
    cal = calibrate(rec, cfg)
    from armtrack.accbias import AccelBias, BiasFit

    fits = tuple(BiasFit(9, b[n], np.full(3, 0.001), GRAVITY, 0.0, 0.1, True, None)
                 for n in ("upper_arm", "forearm"))
    fixed = corrected_calibration(cal, AccelBias(fits))
    clean = dataclasses.replace(rec, **{
        n: SensorData(getattr(rec, n).label, getattr(rec, n).sensor_id,
                      getattr(rec, n).acc - b[n], getattr(rec, n).gyro, getattr(rec, n).mag)
        for n in b})
    ref = calibrate(clean, cfg)
    for n in b:
        turned = rotation_angle_deg(fixed.sensor(n).mounting @ cal.sensor(n).mounting.T)
        assert 0.2 < turned < 0.5  # |b_perp| / g of 0.05-0.07 m/s^2
        assert rotation_angle_deg(fixed.sensor(n).mounting @ ref.sensor(n).mounting.T) < 0.01
        np.testing.assert_array_equal(fixed.sensor(n).acc_bias, b[n])
    # the calibration JSON carries the bias, and reads back
    again = Calibration.from_dict(json.loads(json.dumps(fixed.to_dict())))
    np.testing.assert_array_equal(again.forearm.acc_bias, -BIAS)
    assert "acc_bias_m_s2" not in cal.to_dict()["sensors"]["upper_arm"]  # only where estimated


@pytest.fixture(scope="module")
def daily_runs():
    sim, cfg = _daily()
    on = track_recording(sim.recording(), cfg)
    off = track_recording(sim.recording(), _off(cfg))
    return sim, on, off


def test_daily_life_rests_give_the_forearm_bias_and_better_angles(daily_runs):
    """2 min of daily life, left arm, realistic sensors (seed 11): 7 rests. The forearm's
    bias is applied, each component within 3 of its one-sigma of the simulation's; the
    upper arm's rests span too little for its bias (one-sigma above 0.02 m/s^2) and it
    is left alone. The worst angle's RMSE drops by more than 0.1 deg (0.58 to 0.39 deg
    when this test was written; 0.1 deg is well above what the noise of one run moves)."""
    sim, on, off = daily_runs
    ab = on.stats["accel_bias"]
    assert ab["estimated"] and ab["applied"]
    fa, ua = ab["forearm"], ab["upper_arm"]
    assert fa["applied"] and fa["rests"] >= MIN_RESTS
    truth = np.array(sim.perturbations["accel_bias_ms2"]["forearm"])
    assert (np.abs(np.array(fa["bias_m_s2"]) - truth) < 3 * np.array(fa["sd_m_s2"])).all()
    assert 0.2 < fa["mounting_turned_deg"] < 0.5
    assert not ua["applied"] and "too few orientations" in ua["reason"]
    assert ua["bias_m_s2"] == [0.0, 0.0, 0.0] and ua["mounting_turned_deg"] == 0.0
    k = int(round(sim.still_s * sim.fs))

    def worst(res):
        return np.sqrt(((res.angles_deg[k:] - np.rad2deg(sim.q[k:])) ** 2).mean(axis=0)).max()

    assert worst(on) < worst(off) - 0.1, (worst(on), worst(off))
    assert off.stats["accel_bias"] == {"mode": "off", "estimated": False,
                                       "why_not": '[calibration] accel_bias = "off"'}


def test_without_a_determined_bias_tracking_is_unchanged():
    """touch-nose returns to the initial pose for every rest: nothing applied, and the
    angles equal those with accel_bias = "off" exactly."""
    sim = simulate("touch-nose", default_config(), seed=2, errors=SensorErrors.realistic(),
                   repetitions=2)
    cfg = sim.nominal_config.replace(calibration=dataclasses.replace(
        sim.nominal_config.calibration, self_calibration="off"))
    on = track_recording(sim.recording(), cfg)
    off = track_recording(sim.recording(), _off(cfg))
    assert on.stats["accel_bias"]["estimated"] and not on.stats["accel_bias"]["applied"]
    np.testing.assert_array_equal(on.angles_deg, off.angles_deg)


def test_a_calibration_holding_biases_is_not_corrected_twice(daily_runs):
    """The sidecar's calibration given back to track: its biases are used as they are (the
    mounting in it is the re-aligned one already): the same angles, no second estimate."""
    sim, on, _ = daily_runs
    _, cfg = _daily()
    again = track_recording(sim.recording(), cfg, on.calibration)
    assert again.stats["accel_bias"]["estimated"] is False
    assert "holds biases already" in again.stats["accel_bias"]["why_not"]
    np.testing.assert_array_equal(again.calibration.forearm.acc_bias,
                                  on.calibration.forearm.acc_bias)
    # the run is the same filter from the same calibration; only the still period's
    # handling differs (a given calibration does not clamp the first 3 s to rest), which
    # leaves 0.05 deg RMS at most after it
    k = int(round(sim.still_s * sim.fs))
    d = np.sqrt(((again.angles_deg[k:] - on.angles_deg[k:]) ** 2).mean(axis=0))
    assert d.max() < 0.05, d


def _track_daily_file(tmp_path, seconds, *options):
    """`armtrack track` on a simulated daily-life file (left arm, seed 11): the result and
    the angles CSV's path."""
    sim, _ = _daily(seconds=seconds)
    h5 = tmp_path / "daily.h5"
    write_opal(h5, sim.raw_sensors(sternum=False))
    cfg = tmp_path / "c.toml"
    cfg.write_text('[arm]\nside = "left"\n[calibration]\nself_calibration = "off"\n')
    out = tmp_path / "a.csv"
    return CliRunner().invoke(main, ["track", str(h5), "-c", str(cfg), "-o", str(out),
                                     "--no-progress", *options], env=ENV), out


def test_track_prints_the_bias_and_writes_it_in_the_sidecar(tmp_path):
    r, out = _track_daily_file(tmp_path, 120.0)
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    fa = side["stats"]["accel_bias"]["forearm"]
    b = ", ".join(f"{v:+.3f}" for v in fa["bias_m_s2"])
    assert ("accelerometer bias: upper arm not estimated (7 rests in too few orientations"
            in r.output)
    assert (f"forearm ({b}) m/s^2 ± {max(fa['sd_m_s2']):.3f} from {fa['rests']} rests, "
            f"mounting turned {fa['mounting_turned_deg']:.2f} deg") in r.output
    # the stats round to 5 decimals (m/s^2): half their last digit
    np.testing.assert_allclose(side["calibration"]["sensors"]["forearm"]["acc_bias_m_s2"],
                               fa["bias_m_s2"], rtol=0, atol=5e-6 + 1e-12)


def test_a_bad_mode_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"'calibration.accel_bias' must be one of 'auto', "
                                          r"'off', got 'on'"):
        config_from_dict({"arm": {"side": "right"}, "calibration": {"accel_bias": "on"}})


def test_the_still_sd_feeds_the_rest_threshold():
    sim, cfg = _daily(seconds=12.0)
    cal = calibrate(sim.recording(), cfg)
    sd = still_acc_sd(cal)
    assert sd.shape == (2, 3)
    # realistic noise: 0.1 m/s^2 per axis, seen over 3 s (384 samples) within 15 %
    np.testing.assert_allclose(sd, 0.1, rtol=0.15)
    c = RestCollector(sim.fs ** -1, np.zeros((2, 3)), sd)
    np.testing.assert_allclose(c.acc_limit, 2 * sd + 0.02)
    assert estimate_accel_bias(c).fits[0].reason == f"0 rests, {MIN_RESTS} needed"


def test_a_calibration_without_the_still_mean_keeps_its_mountings(daily_runs):
    """A calibration file from before acc_mean_m_s2 was stored: the fit is made, but a
    mounting cannot be re-aligned without the still period's mean, so nothing is applied
    (the stats say why) and the angles equal those with accel_bias = "off" exactly."""
    sim, on, _ = daily_runs
    _, cfg = _daily()
    cal = calibrate(sim.recording(), cfg)
    old = dataclasses.replace(cal, **{n: dataclasses.replace(cal.sensor(n), acc_mean=None)
                                      for n in ("upper_arm", "forearm")})
    res = track_recording(sim.recording(), cfg, old)
    ab = res.stats["accel_bias"]
    assert ab["estimated"] and not ab["applied"]
    assert "does not hold the still period's mean reading" in ab["forearm"]["reason"]
    assert res.calibration.forearm.acc_bias is None
    np.testing.assert_array_equal(
        res.angles_deg, track_recording(sim.recording(), _off(cfg), old).angles_deg)


def test_track_accel_bias_off_overrides_the_config(tmp_path):
    """`track --accel-bias off`: no fit, no line, the stats say so; the config's auto is
    the default (the test above)."""
    r, out = _track_daily_file(tmp_path, 12.0, "--accel-bias", "off")
    assert r.exit_code == 0, r.output
    assert "accelerometer bias" not in r.output
    stats = json.loads(out.with_suffix(".json").read_text())["stats"]
    assert stats["accel_bias"]["mode"] == "off" and stats["accel_bias"]["estimated"] is False


def test_the_batch_summary_names_the_corrected_sensors(daily_runs):
    """batch's `accel_bias` column from a sidecar's stats: the 2-minute daily life corrects
    the forearm only; off, and biases given by the calibration, are said as such."""
    from armtrack.batch import accel_bias_status

    sim, on, off = daily_runs
    assert accel_bias_status(on.stats) == "forearm"
    assert accel_bias_status(off.stats) == "off"
    _, cfg = _daily()
    again = track_recording(sim.recording(), cfg, on.calibration)
    assert accel_bias_status(again.stats) == "given"
    both = json.loads(json.dumps(on.stats))
    both["accel_bias"]["upper_arm"]["applied"] = True
    assert accel_bias_status(both) == "upper arm, forearm"
    both["accel_bias"]["upper_arm"]["applied"] = both["accel_bias"]["forearm"]["applied"] = False
    assert accel_bias_status(both) == "none"
