"""The comparison core on synthetic inputs whose metrics are known in closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from _rotations import Rx, Ry, Rz
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from armtrack.compare import (
    METRIC_KEYS,
    angle_metrics,
    bridge_gaps,
    compare,
    estimate_clock_offset,
    resample,
    segments_from_annotations,
)
from armtrack.config import ANGLE_COLUMNS
from armtrack.errors import InputError

FS = 60.0  # Hz, optical rate of the seed paper
A = 30.0  # deg, amplitude of the test sines
F = 0.5  # Hz; a period is 120 optical samples
W = 2 * np.pi * F
N_SKIP = 180  # 3 s at 60 Hz: the default --skip-s
N_SCORED = 600  # 5 whole periods after the skipped still period


def frame(t: np.ndarray, values: np.ndarray, columns=ANGLE_COLUMNS) -> pd.DataFrame:
    """DataFrame time_s (N,) + columns from (N, K) values."""
    values = np.asarray(values, float).reshape(t.shape[0], -1)
    return pd.DataFrame({"time_s": t, **{c: values[:, k] for k, c in enumerate(columns)}})


def sine_inputs(phi: float = 0.0, offset: float = 0.0):
    """Optical A sin(wt) and inertial A sin(wt + phi) + offset, both at 60 Hz, 5 angles."""
    t = np.arange(N_SKIP + N_SCORED) / FS
    opt = A * np.sin(W * t)
    ine = A * np.sin(W * t + phi) + offset
    return frame(t, np.repeat(ine[:, None], 5, 1)), frame(t, np.repeat(opt[:, None], 5, 1))


def smooth_signal(t: np.ndarray, seed: int) -> np.ndarray:
    """(N, 5) deg: sums of six sines of random frequency (0.1-1.5 Hz) and phase; not periodic."""
    rng = np.random.default_rng(seed)
    out = np.zeros((t.size, 5))
    for k in range(5):
        f = rng.uniform(0.1, 1.5, 6)
        ph = rng.uniform(0, 2 * np.pi, 6)
        a = rng.uniform(5, 20, 6)
        out[:, k] = (a * np.sin(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)
    return out


# --------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("phi", [0.1, 0.5, 1.0, 2.0, np.pi])
def test_sine_against_phase_shifted_sine(phi):
    """e = A[sin(wt+phi) - sin(wt)] = 2A sin(phi/2) cos(wt + phi/2), so over whole periods
    mean e^2 = 2A^2 sin^2(phi/2) = A^2 (1 - cos phi): RMSE = A sqrt(1 - cos phi); the
    covariance of the two sines is (A^2/2) cos phi and each variance A^2/2: r = cos phi;
    bias = 0; peak = 2A |sin(phi/2)|; MAE = 2A |sin(phi/2)| * 2/pi."""
    res = compare(*sine_inputs(phi))
    amp = 2 * A * abs(math.sin(phi / 2))
    for c in ANGLE_COLUMNS:
        m = res.angles[c]
        assert m.n == N_SCORED
        # uniform samples over whole periods make the discrete sums of sin^2, cos^2 and
        # sin*cos exact, so only floating-point rounding (~1e-12 of A^2) remains
        assert m.rmse == pytest.approx(A * math.sqrt(1 - math.cos(phi)), rel=1e-9)
        assert m.r == pytest.approx(math.cos(phi), abs=1e-9)
        assert m.bias == pytest.approx(0.0, abs=1e-9)
        # the samples come within half a sample step (pi/120 rad) of the crest of the cosine
        assert amp * math.cos(math.pi / 120) - 1e-9 <= m.peak <= amp + 1e-9
        # the mean of |cos| over 120 samples per period differs from 2/pi by O(step^2) ~ 1e-4
        assert m.mae == pytest.approx(amp * 2 / math.pi, rel=1e-3)


def test_resampling_from_a_faster_inertial_rate():
    """Inertial at 128 Hz is interpolated linearly onto the 60 Hz optical stamps. Linear
    interpolation errs by at most h^2/8 max|f''| = h^2 A w^2 / 8 (h = 1/128 s), and by the
    triangle inequality in L2 the RMSE moves by at most that much."""
    phi = 0.7
    t_opt = np.arange(N_SKIP + N_SCORED) / FS
    t_in = np.arange(0, t_opt[-1] + 0.1, 1 / 128.0)
    inertial = frame(t_in, np.repeat(A * np.sin(W * t_in + phi)[:, None], 5, 1))
    optical = frame(t_opt, np.repeat(A * np.sin(W * t_opt)[:, None], 5, 1))
    bound = (1 / 128.0) ** 2 * A * W**2 / 8  # ~2.3e-3 deg
    m = compare(inertial, optical).angles[ANGLE_COLUMNS[0]]
    assert abs(m.rmse - A * math.sqrt(1 - math.cos(phi))) <= bound
    assert abs(m.bias) <= bound


def test_constant_offset_is_the_bias_and_remove_offset_zeroes_it():
    c = 7.5
    ine, opt = sine_inputs(0.0, offset=c)
    m = compare(ine, opt).angles[ANGLE_COLUMNS[2]]
    # e = c exactly at every sample, up to rounding of A sin(wt) + c (~1e-14 deg)
    assert (m.bias, m.rmse, m.peak, m.mae) == pytest.approx((c, c, c, c), abs=1e-9)
    assert m.r == pytest.approx(1.0, abs=1e-12)
    res = compare(ine, opt, remove_offset=True)
    assert res.offsets_deg == pytest.approx(dict.fromkeys(ANGLE_COLUMNS, c), abs=1e-9)
    assert res.still_period_s == (0.0, 3.0)
    for mm in res.angles.values():
        assert abs(mm.bias) < 1e-9 and mm.rmse < 1e-9


def test_offset_is_taken_from_the_still_period_only():
    """inertial = optical + c, plus a ramp that starts after the 3 s still period: the
    removed offset is c (the still period's mean difference), not the overall bias."""
    c = -4.0
    t = np.arange(N_SKIP + N_SCORED) / FS
    opt = np.repeat(A * np.sin(W * t)[:, None], 5, 1)
    ramp = np.where(t >= 3.0, 0.5 * (t - 3.0), 0.0)
    ine = opt + c + ramp[:, None]
    res = compare(frame(t, ine), frame(t, opt), remove_offset=True)
    m = res.angles[ANGLE_COLUMNS[0]]
    assert res.offsets_deg[ANGLE_COLUMNS[0]] == pytest.approx(c, abs=1e-9)
    assert m.bias == pytest.approx(ramp[N_SKIP:].mean(), abs=1e-9)


def test_still_period_when_skip_is_zero_and_explicit():
    ine, opt = sine_inputs(0.0, offset=2.0)
    res = compare(ine, opt, skip_s=0.0, remove_offset=True)
    assert res.still_period_s == (0.0, 3.0)  # documented default when --skip-s is 0
    assert res.angles[ANGLE_COLUMNS[0]].n == N_SKIP + N_SCORED
    assert compare(ine, opt, still_s=1.0, remove_offset=True).still_period_s == (0.0, 1.0)


# --------------------------------------------------------------------------- clock offset


@pytest.mark.parametrize("d", [0.1234, -0.4567, 0.0, 1.31])
def test_align_recovers_a_known_clock_offset(d):
    """The inertial clock reads t_optical + d: inertial(t) = f(t - d). The estimate must be
    within a tenth of the optical sample period (the issue's requirement)."""
    t_opt = np.arange(0, 30, 1 / FS)
    t_in = np.arange(0, 30, 1 / 128.0)
    optical = frame(t_opt, smooth_signal(t_opt, seed=7))
    inertial = frame(t_in, smooth_signal(t_in - d, seed=7))
    res = compare(inertial, optical, align=True)
    assert abs(res.clock_offset_s - d) < 0.1 / FS
    assert res.alignment is not None and not res.alignment.at_edge
    assert res.to_json_dict()["clock_offset_s"] == res.clock_offset_s
    # after alignment only the 128 Hz interpolation error remains (f'' <~ 1e3 deg/s^2 for
    # these sums of sines: h^2/8 * 1e3 ~ 8e-3 deg; measured 0.0071-0.0075 deg over the four
    # offsets), far below a misalignment's error (22.7 deg for 0.2 s, the test below)
    assert max(m.rmse for m in res.angles.values()) < 0.015


def test_without_align_the_offset_is_zero_and_costs_accuracy():
    t = np.arange(0, 30, 1 / FS)
    optical = frame(t, smooth_signal(t, seed=3))
    inertial = frame(t, smooth_signal(t - 0.2, seed=3))
    res = compare(inertial, optical)
    assert res.clock_offset_s == 0.0 and res.alignment is None
    assert min(m.rmse for m in res.angles.values()) > 10.0  # measured 22.7 deg


def test_estimate_clock_offset_with_missing_samples():
    t_opt = np.arange(0, 20, 1 / FS)
    t_in = np.arange(0, 20, 1 / 100.0)
    y = smooth_signal(t_opt, seed=11)
    y[100:400:7, :] = np.nan  # scattered gaps must not bias the estimate
    x = smooth_signal(t_in + 0.05, seed=11)  # t_inertial = t_optical - 0.05
    est = estimate_clock_offset(t_opt, y, t_in, x, max_lag_s=1.0)
    assert abs(est.offset_s + 0.05) < 0.1 / FS
    assert est.n_angles == 5 and est.score > 0.99


def test_resample_marks_samples_leaning_on_nan():
    t = np.arange(5.0)
    x = np.array([0.0, 1.0, np.nan, 3.0, 4.0])
    out = resample(np.array([0.5, 1.0, 1.5, 3.0, 3.5]), t, x)
    np.testing.assert_array_equal(np.isnan(out), [False, False, True, False, False])
    assert out[0] == 0.5 and out[4] == 3.5


# --------------------------------------------------------------------------- gaps


def test_bridge_gaps_policy():
    t = np.arange(30.0)
    v = np.arange(30.0)
    invalid = np.zeros(30, bool)
    v[2:8] = np.nan  # 6 frames, anchors on both sides: bridged
    v[10:17] = np.nan  # 7 frames: a gap
    v[20:22] = np.nan  # 2 frames, but next to an invalid row: no anchor, a gap
    invalid[22] = True
    v[28:] = np.nan  # at the end: no right anchor, a gap
    filled, bridged, gap = bridge_gaps(t, v, 6, invalid)
    np.testing.assert_array_equal(np.flatnonzero(bridged), np.arange(2, 8))
    np.testing.assert_allclose(filled[2:8], np.arange(2.0, 8.0))  # a line is bridged exactly
    np.testing.assert_array_equal(np.flatnonzero(gap), [*range(10, 17), 20, 21, 28, 29])
    assert np.isnan(filled[22])  # invalid rows are never used or filled


def test_excluded_fraction_is_exact_for_a_designed_gap_pattern():
    ine, opt = sine_inputs(0.3)
    y = opt.copy()
    c = ANGLE_COLUMNS
    y.loc[300:305, c[0]] = np.nan  # 6 frames: bridged, not excluded
    y.loc[400:406, c[1]] = np.nan  # 7 frames: excluded
    y.loc[500:519, c[2]] = np.nan  # 20 frames: excluded
    y.loc[777:779, c[3]] = np.nan  # 3 frames at the end, no right anchor: excluded
    y.loc[50:59, c[4]] = np.nan  # 10 frames in the skipped still period: not counted
    valid = np.ones(len(y), bool)
    valid[600:610] = False  # 10 rows x 5 angles flagged invalid
    res = compare(ine, y, optical_valid=valid)
    n_total = N_SCORED * 5
    assert res.n_total == n_total
    # integer counts over the same integer denominator: exact float equality
    assert res.excluded_gap_fraction == (7 + 20 + 3) / n_total
    assert res.excluded_invalid_fraction == 50 / n_total
    assert res.excluded_fraction == (7 + 20 + 3 + 50) / n_total
    assert res.excluded_inertial_fraction == 0.0
    assert [res.angles[k].n for k in c] == [590, 583, 570, 587, 590]
    assert res.n_bridged == {c[0]: 6, c[1]: 0, c[2]: 0, c[3]: 0, c[4]: 0}
    assert res.bridged_fraction == 6 / n_total
    rep = res.to_json_dict()
    assert rep["excluded_fraction"] == res.excluded_fraction
    assert rep["angles"][c[1]]["n_excluded"] == 17


def test_missing_inertial_samples_are_counted_separately():
    ine, opt = sine_inputs(0.3)
    ine.loc[400:409, ANGLE_COLUMNS[0]] = np.nan  # same stamps: exactly 10 samples lost
    res = compare(ine, opt)
    assert res.excluded_inertial_fraction == 10 / (N_SCORED * 5)
    assert res.angles[ANGLE_COLUMNS[0]].n == N_SCORED - 10


def test_short_gaps_are_bridged_and_barely_change_the_metrics():
    """Gaps of 6 frames every 60 frames. Interpolating a sine over 7 sample steps (h = 7/60 s)
    errs by at most h^2 A w^2 / 8 (~0.5 deg); only the n_b bridged samples of n carry that
    error, so by the triangle inequality in L2 the RMSE moves by at most
    sqrt(n_b / n) * h^2 A w^2 / 8."""
    phi = 0.4
    ine, opt = sine_inputs(phi)
    gappy = opt.copy()
    for start in range(N_SKIP + 20, N_SKIP + N_SCORED - 10, 60):
        gappy.loc[start:start + 5, list(ANGLE_COLUMNS)] = np.nan
    ref = compare(ine, opt)
    res = compare(ine, gappy)
    n_b = res.n_bridged[ANGLE_COLUMNS[0]]
    assert n_b == 60 and res.excluded_fraction == 0.0
    bound = math.sqrt(n_b / N_SCORED) * (7 / FS) ** 2 * A * W**2 / 8
    for c in ANGLE_COLUMNS:
        assert res.angles[c].n == ref.angles[c].n == N_SCORED
        assert abs(res.angles[c].rmse - ref.angles[c].rmse) <= bound
    # a 7-frame gap is no longer bridged
    gappy.loc[N_SKIP + 20:N_SKIP + 26, ANGLE_COLUMNS[0]] = np.nan
    assert compare(ine, gappy).angles[ANGLE_COLUMNS[0]].n == N_SCORED - 7


# --------------------------------------------------------------------------- tasks


def test_per_task_metrics():
    t = np.arange(N_SKIP + N_SCORED) / FS  # 0..13 s
    opt = np.repeat(A * np.sin(W * t)[:, None], 5, 1)
    ine = opt + np.where(t < 6.0, 2.0, 5.0)[:, None]
    segments = [(3.0, 6.0, "reach"), (6.0, 9.0, "touch nose"), (50.0, 60.0, "after the end")]
    res = compare(frame(t, ine), frame(t, opt), segments=segments)
    reach, nose, after = res.tasks
    assert [tk.name for tk in res.tasks] == ["reach", "touch nose", "after the end"]
    for c in ANGLE_COLUMNS:
        assert reach.angles[c].n == 180 and nose.angles[c].n == 180  # 3 s at 60 Hz each
        assert reach.angles[c].bias == pytest.approx(2.0, abs=1e-9)
        assert nose.angles[c].bias == pytest.approx(5.0, abs=1e-9)
        assert after.angles[c].n == 0 and math.isnan(after.angles[c].rmse)
    tasks = res.to_json_dict()["tasks"]
    assert tasks[0]["name"] == "reach" and tasks[0]["start_s"] == 3.0
    assert tasks[2]["angles"][ANGLE_COLUMNS[0]]["rmse"] is None


def test_segments_from_annotations_run_to_the_next():
    ann = [(10.0, "touch nose"), (2.0, "reach"), (20.0, " "), (99.0, "after")]
    assert segments_from_annotations(ann, end_s=30.0) == [
        (2.0, 10.0, "reach"), (10.0, 20.0, "touch nose"), (20.0, 30.0, "annotation 3")]
    assert segments_from_annotations([], 5.0) == []


# --------------------------------------------------------------------------- report, errors


def test_report_json_schema_is_stable_and_valid_json():
    ine, opt = sine_inputs(0.2)
    opt = opt.drop(columns=[ANGLE_COLUMNS[4]])
    opt.loc[N_SKIP:, ANGLE_COLUMNS[3]] = np.nan  # an angle with no scored sample
    valid = np.ones(len(opt), bool)
    res = compare(ine, opt, optical_valid=valid)
    rep = res.to_json_dict()
    assert list(rep)[:4] == ["angles", "clock_offset_s", "offsets_deg", "excluded_fraction"]
    assert list(rep["angles"]) == list(ANGLE_COLUMNS[:4])  # only the common angles
    for m in rep["angles"].values():
        assert set(METRIC_KEYS) <= set(m)
    assert rep["angles"][ANGLE_COLUMNS[3]]["rmse"] is None
    assert rep["angles"][ANGLE_COLUMNS[3]]["n"] == 0
    assert rep["offsets_deg"] == dict.fromkeys(ANGLE_COLUMNS[:4], 0.0)
    assert rep["clock_offset_s"] == 0.0
    json.dumps(rep, allow_nan=False)  # strict JSON: NaN became null
    assert any("only 0 scored samples" in w for w in res.warnings)


def test_r_warning_where_the_optical_angle_moves_little_against_the_error():
    # Optical: a 30 deg sine on angle 0, a 3 deg sine on angle 1; inertial = optical + the
    # same white error (SD 3 deg, seeded). Angle 1's SD (2.1 deg) is below 1.5 RMSE and its
    # r (~ 2.1 / sqrt(2.1^2 + 3^2) ~ 0.58) below 0.9, so it is flagged; angle 0's SD (21 deg)
    # is not.
    rng = np.random.default_rng(5)
    t = np.arange(N_SKIP + N_SCORED) / FS
    opt = np.zeros((t.size, 5))
    opt[:, 0] = A * np.sin(W * t)
    opt[:, 1] = 3.0 * np.sin(W * t)
    opt[:, 2:] = A * np.sin(W * t)[:, None]
    ine = opt + rng.normal(scale=3.0, size=opt.shape)
    # angle 2: the same small sine read 3 times too large, without noise; its error (RMSE
    # 4.2 deg) is also beyond its SD, but r is 1: nothing to warn about
    opt[:, 2] = 3.0 * np.sin(W * t)
    ine[:, 2] = 3.0 * opt[:, 2]
    res = compare(frame(t, ine), frame(t, opt))
    flagged = [w for w in res.warnings if "moves little against the error" in w]
    assert len(flagged) == 1 and flagged[0].startswith(ANGLE_COLUMNS[1])
    # the numbers in the message are the metrics' own (SD of a 3 deg sine: 3 / sqrt 2)
    assert f"RMSE {res.angles[ANGLE_COLUMNS[1]].rmse:.1f} deg" in flagged[0]
    assert "SD 2.1 deg" in flagged[0]
    assert res.angles[ANGLE_COLUMNS[1]].r < 0.83 < res.angles[ANGLE_COLUMNS[0]].r
    assert res.angles[ANGLE_COLUMNS[2]].rmse > 1.5 * 3.0 / np.sqrt(2)
    assert res.angles[ANGLE_COLUMNS[2]].r == pytest.approx(1.0, abs=1e-12)


def test_the_shoulder_is_compared_on_the_reference_s_z_x_y_solution_and_whole_turns():
    """Abduction 40 -> 130 -> 40 deg. The inertial angles are the continuous ones; the
    reference writes each frame with |abduction| <= 90 deg (flexion + 180, 180 - abduction,
    rotation + 180 beyond 90: the same pose) and its pronation 360 deg off on the first
    half. The same poses must score 0 (1e-9 deg: the rewriting is exact), with a warning
    naming the rows moved; with 2 deg added to every inertial angle every RMSE is 2 deg."""
    from armtrack.optical import zxy_angles

    t = np.arange(N_SKIP + N_SCORED) / FS
    u = np.clip((t - t[N_SKIP]) / (t[-1] - t[N_SKIP]), 0.0, 1.0)  # 0 over the still period
    q = np.column_stack([20 * np.sin(3 * u), 40 + 90 * np.sin(np.pi * u), 10 * np.cos(2 * u),
                         np.full_like(u, 40.0), 170 + 5 * u])
    R = np.array([Rz(a) @ Rx(-b) @ Ry(c) for a, b, c in np.radians(q[:, 0:3])])
    z, x, y = np.degrees(zxy_angles(R)).T
    ref = q.copy()
    ref[:, 0:3] = np.column_stack([z, -x, y])
    ref[: len(t) // 2, 4] -= 360.0
    beyond = q[:, 1] > 90.0
    assert beyond.sum() > 100 and np.abs(ref[:, 1]).max() <= 90.0 + 1e-9
    res = compare(frame(t, q), frame(t, ref))
    for c in ANGLE_COLUMNS:
        assert res.angles[c].rmse == pytest.approx(0.0, abs=1e-9)
    moved = [w for w in res.warnings if "other Z-X-Y solution" in w]
    assert len(moved) == 1 and f"writes {int(beyond.sum())} rows" in moved[0]
    res2 = compare(frame(t, q + 2.0), frame(t, ref))
    for c in ANGLE_COLUMNS:
        assert res2.angles[c].rmse == pytest.approx(2.0, abs=1e-9)


def test_error_no_common_angle_columns():
    ine, opt = sine_inputs()
    opt = opt.rename(columns={c: c.upper() for c in ANGLE_COLUMNS})
    with pytest.raises(InputError, match="no common angle columns"):
        compare(ine, opt, sources={"angles": "a.csv", "optical": "o.csv"})


def test_error_no_overlapping_time_range():
    ine, opt = sine_inputs()
    opt["time_s"] += 100.0
    with pytest.raises(InputError, match=r"no overlapping time range: a\.csv covers 0\.000-"):
        compare(ine, opt, sources={"angles": "a.csv", "optical": "o.csv"})
    with pytest.raises(InputError, match="no overlapping time range"):
        compare(ine, opt, align=True)
    opt["time_s"] -= 88.0  # overlaps the inertial record by 1 s only: too short for +-2 s lags
    with pytest.raises(InputError, match="too few samples to estimate the clock offset"):
        compare(ine, opt, align=True)


def test_error_too_few_samples():
    ine, opt = sine_inputs()
    with pytest.raises(InputError, match="too few samples: 0 optical samples"):
        compare(ine, opt, skip_s=20.0)
    opt.loc[:, list(ANGLE_COLUMNS)] = np.nan
    with pytest.raises(InputError, match="too few samples: no angle has 10 scored samples"):
        compare(ine, opt)


def test_error_remove_offset_without_reference_in_still_period():
    ine, opt = sine_inputs()
    with pytest.raises(InputError, match="no valid optical sample in the still period"):
        compare(ine, opt.iloc[N_SKIP:], remove_offset=True)


# derandomize: the same 50 examples on every run (seeded, as the other hypothesis tests)
@settings(max_examples=50, deadline=None, derandomize=True)
@given(arrays(np.float64, st.integers(10, 200), elements=st.floats(-180, 180)))
def test_metric_identities(e):
    """For any error series: RMSE^2 = bias^2 + (population) variance, MAE <= RMSE <= peak."""
    opt = np.linspace(0.0, 1.0, e.size)
    m = angle_metrics(e, opt + e, opt)
    assert m.rmse**2 == pytest.approx(m.bias**2 + e.var(), rel=1e-9, abs=1e-9)
    assert m.mae <= m.rmse * (1 + 1e-12) + 1e-12
    assert m.rmse <= m.peak * (1 + 1e-12) + 1e-12
