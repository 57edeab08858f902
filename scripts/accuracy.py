"""`make accuracy`: the full table of simulated scenarios, filter vs smoother.

Every scenario is simulated in memory with `armtrack.simulate` (realistic sensors: bias
drift, +-3 deg mounting about every axis, +-5 % lengths, +-1 cm positions, soft tissue,
unless marked "paper noise"), tracked with the default configuration, and scored against the
truth after the still period: RMSE, Pearson r and peak absolute error per angle. A second
table shows what each filter option costs and gains on one scenario. Writes out/accuracy.md
and prints it. Seeds are fixed: the table is reproducible. `--seeds N` (`make
accuracy-seeds`) instead compares filter and smoother over seeds 1..N of every scenario
under 10 minutes (out/accuracy-seeds.md).

The "last 2 min / first 2 min" column (recordings over 10 min): the largest over the angles
of RMSE(last 120 s) / RMSE(first 120 s after the 3 s still period). On the rows with a
repeated routine ("2-min routine repeated", motion parameter ``routine_s``) both windows hold
exactly the same motion, so the ratio measures drift alone (bias walk, heading). On the
random daily-life rows the two windows hold different motion (other poses, speeds, time near
the gimbal lock), so the ratio also includes that change of motion content (it ranges about
1.0-1.7 over seeds even without mounting errors) and is no drift measure by itself.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from armtrack.config import config_from_dict, default_config
from armtrack.recording import SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

SHORT = ("flex", "abd", "rot", "elbow", "pron")
ROOT = Path(__file__).resolve().parent.parent


def without_mag(rec):
    strip = lambda s: SensorData(s.label, s.sensor_id, s.acc, s.gyro, None)  # noqa: E731
    return dataclasses.replace(rec, upper_arm=strip(rec.upper_arm), forearm=strip(rec.forearm))


def scores(sim, angles):
    k = int(round(sim.still_s * sim.fs))
    truth = np.rad2deg(sim.q[k:])
    est = angles[k:]
    e = est - truth
    rmse = np.sqrt((e ** 2).mean(axis=0))
    peak = np.abs(e).max(axis=0)
    r = np.array([np.corrcoef(est[:, i], truth[:, i])[0, 1] if truth[:, i].std() > 1e-6
                  else np.nan for i in range(5)])
    return rmse, r, peak


# The repeated-routine rows: 10 routines of ROUTINE_S after the 3 s still period, so that
# the ratio's two windows (main(): first = samples [k, k + w), k = 3 s, w = 120 s; last = the
# last w samples) hold exactly the same motion. At 128 Hz the recording has duration*fs + 1
# samples (both ends included), so the last window starts at duration - 120 s + 1/128 s; it
# is the first shifted by whole routines only if the routine is 120 s - 1/128 s = 15359
# samples (the 120 s window is one routine plus one sample, the next routine's first sample,
# in the initial pose at rest). Then duration = 3 s + 10 routines = 1202.92 s, and the last
# window is the first one shifted by exactly 9 routines, sample for sample. (The 119.7 s
# routine in 1200 s would also fill 10 routines, but its windows differ by 0.3 s at each end
# and 9 routines, 137894.4 samples, are not a whole number of samples.)
ROUTINE_S = 120.0 - 1.0 / 128.0  # s, 15359 samples at 128 Hz (exact in binary)
ROUTINE_PARAMS = dict(duration_s=3.0 + 10 * ROUTINE_S, routine_s=ROUTINE_S)

SCENARIOS = [
    # name, motion, side, errors, params
    ("planar 180 deg/s, paper noise", "planar", "right", SensorErrors(),
     dict(speed_dps=180.0)),
    ("planar 180 deg/s", "planar", "right", SensorErrors.realistic(), dict(speed_dps=180.0)),
    ("planar 420 deg/s", "planar", "right", SensorErrors.realistic(), dict(speed_dps=420.0)),
    ("planar 180 deg/s, left", "planar", "left", SensorErrors.realistic(),
     dict(speed_dps=180.0)),
    ("planar 420 deg/s, left", "planar", "left", SensorErrors.realistic(),
     dict(speed_dps=420.0)),
    ("planar flexion 150 deg, moving shoulder centre 6 cm", "planar", "right",
     SensorErrors(shoulder_shift_m=0.06), dict(joint="flexion", amplitude_deg=150.0)),
    ("touch-nose, paper noise", "touch-nose", "right", SensorErrors(), {}),
    ("touch-nose", "touch-nose", "right", SensorErrors.realistic(), {}),
    ("touch-nose, left", "touch-nose", "left", SensorErrors.realistic(), {}),
    ("doorknob", "doorknob", "right", SensorErrors.realistic(), {}),
    ("doorknob, left", "doorknob", "left", SensorErrors.realistic(), {}),
    ("daily life 2 min", "daily", "right", SensorErrors.realistic(), dict(duration_s=120.0)),
    ("daily life 2 min, left", "daily", "left", SensorErrors.realistic(),
     dict(duration_s=120.0)),
    ("daily life 20 min", "daily", "right", SensorErrors.realistic(),
     dict(duration_s=1200.0)),
    ("daily life 20 min, left", "daily", "left", SensorErrors.realistic(),
     dict(duration_s=1200.0)),
    ("daily life 20 min, 2-min routine repeated", "daily", "right", SensorErrors.realistic(),
     ROUTINE_PARAMS),
    ("daily life 20 min, 2-min routine repeated, left", "daily", "left",
     SensorErrors.realistic(), ROUTINE_PARAMS),
]


def _no_self_calibration(cfg):
    return cfg.replace(calibration=dataclasses.replace(cfg.calibration, self_calibration="off"))


def _carrying_joint(cfg):
    return cfg.replace(arm=dataclasses.replace(cfg.arm, carrying_joint=True))


def fmt_row(name, mode, rmse, r, peak, extra=""):
    cells = [f"{v:.2f}" for v in rmse] + [f"{np.nanmin(r):.3f}", f"{peak.max():.1f}"]
    return f"| {name} | {mode} | " + " | ".join(cells) + f" | {extra} |"


def seeds_table(n_seeds: int) -> list[str]:
    """Filter against smoother over seeds 1..n_seeds of every scenario under 10 minutes.

    One seed draws one set of sensor errors (mountings, lengths, positions, biases): where
    the error left is a fixed geometry error, which no smoother can remove, one draw can
    favour the filter by chance. This table says how the two compare over draws.
    """
    lines = ["", f"## Filter against smoother over seeds 1-{n_seeds}", "",
             "Worst angle's RMSE (deg), mean over the seeds; wins: seeds on which the "
             "smoother's worst angle is below the filter's; then the mean RMSE per angle "
             "(flexion, abduction, rotation, elbow, pronation), filter / smoother.", "",
             "| scenario | filter | smoother | smoother better | per angle, filter | "
             "per angle, smoother |", "|---|---:|---:|---:|---|---|"]
    for name, motion, side, errors, params in SCENARIOS:
        if "20 min" in name:
            continue
        F, S = [], []
        for seed in range(1, n_seeds + 1):
            sim = simulate(motion, default_config(side), seed=seed, errors=errors, **params)
            for smooth, out in ((False, F), (True, S)):
                res = track_recording(sim.recording(), sim.nominal_config, smooth=smooth)
                out.append(scores(sim, res.angles_deg)[0])
        F, S = np.array(F), np.array(S)
        wins = int((S.max(axis=1) < F.max(axis=1)).sum())
        cell = lambda a: ", ".join(f"{v:.2f}" for v in a.mean(axis=0))  # noqa: E731
        lines.append(f"| {name} | {F.max(axis=1).mean():.2f} | {S.max(axis=1).mean():.2f} | "
                     f"{wins}/{n_seeds} | {cell(F)} | {cell(S)} |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str]) -> int:
    if "--seeds" in argv:  # `make accuracy-seeds`
        n = int(argv[argv.index("--seeds") + 1])
        lines = ["# armtrack: filter against smoother over seeds"] + seeds_table(n)
        out = ROOT / "out" / "accuracy-seeds.md"
        out.parent.mkdir(exist_ok=True)
        out.write_text("\n".join(lines) + "\n")
        print(f"\nwrote {out.relative_to(ROOT)}")
        return 0
    quick = "--quick" in argv
    lines = ["# armtrack accuracy on simulations", "",
             "RMSE per angle (deg) after the still period; r: the lowest Pearson r of the "
             "moving angles; peak: the largest absolute error (deg). Default configuration; "
             "the simulated files carry magnetometers unless the row says otherwise.", "",
             "| scenario | mode | " + " | ".join(f"RMSE {s}" for s in SHORT)
             + " | min r | peak | last 2 min / first 2 min |",
             "|---|---|" + "---:|" * 8]
    scen = [s for s in SCENARIOS if not (quick and "20 min" in s[0])]
    for name, motion, side, errors, params in scen:
        sim = simulate(motion, default_config(side), seed=11, errors=errors, **params)
        configured = _no_self_calibration(sim.nominal_config)
        jointed = _carrying_joint(sim.nominal_config)
        for mag, smooth, cfg in ((True, False, sim.nominal_config),
                                 (True, True, sim.nominal_config),
                                 (True, False, configured), (True, True, configured),
                                 (False, False, sim.nominal_config),
                                 (True, False, jointed)):
            rec = sim.recording() if mag else without_mag(sim.recording())
            res = track_recording(rec, cfg, smooth=smooth)
            rmse, r, peak = scores(sim, res.angles_deg)
            extra = ""
            if sim.time_s[-1] > 600:
                k = int(3 * sim.fs)
                w = int(120 * sim.fs)
                e = res.angles_deg - np.rad2deg(sim.q)
                first = np.sqrt((e[k:k + w] ** 2).mean(axis=0))
                last = np.sqrt((e[-w:] ** 2).mean(axis=0))
                extra = f"{(last / first).max():.2f}"
            mode = (("smoother" if smooth else "filter")
                    + ("" if mag else ", no magnetometer")
                    + (", mountings as configured" if cfg is configured else "")
                    + (", carrying joint" if cfg is jointed else ""))
            lines.append(fmt_row(name, mode, rmse, r, peak, extra))
            print(lines[-1], flush=True)
    # options: cost and effect on one scenario
    lines += ["", "## What each option costs (touch-nose, realistic sensors, right arm)", "",
              "us per sample: the whole run over its samples. The mounting self-calibration "
              "is a fixed cost (a scan of about 35 filter runs over the first 30 s), which "
              "dominates on this 20 s recording; on long recordings it is a few seconds in "
              "all (`make bench`).", "",
              "| configuration | RMSE worst angle (deg) | RMSE mean (deg) | us per sample |",
              "|---|---:|---:|---:|"]
    sim = simulate("touch-nose", default_config(), seed=11, errors=SensorErrors.realistic())
    variants = [
        ("default (filter)", {}, False, True),
        ("default + smoother", {}, True, True),
        ("no magnetometer", {}, False, False),
        ("no mounting self-calibration", {"self_calibration": "off"}, False, True),
        ("no mounting self-calibration + smoother", {"self_calibration": "off"}, True, True),
        ("no gyro-bias states", {"gyro_bias_states": False}, False, True),
        ("no rest detection", {"rest_detection": False}, False, True),
        ("no accelerometer gate", {"gate_sigma": 0.0}, False, True),
        ("paper's filter (no gate, bias states, rest detection or magnetometer)",
         {"gate_sigma": 0.0, "gyro_bias_states": False, "rest_detection": False,
          "use_magnetometer": False}, False, False),
    ]
    for label, over, smooth, mag in variants:
        d = sim.nominal_config.to_dict()
        for key, value in over.items():
            d["calibration" if key.startswith("self_cal") else "filter"][key] = value
        cfg = config_from_dict(d)
        rec = sim.recording() if mag else without_mag(sim.recording())
        track_recording(rec.slice(0, 500), cfg, smooth=smooth)  # warm the compiled code
        t0 = time.perf_counter()
        res = track_recording(rec, cfg, smooth=smooth)
        us = (time.perf_counter() - t0) / len(rec) * 1e6
        rmse, _, _ = scores(sim, res.angles_deg)
        lines.append(f"| {label} | {rmse.max():.2f} | {rmse.mean():.2f} | {us:.1f} |")
        print(lines[-1], flush=True)
    out = ROOT / "out" / "accuracy.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"\nwrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
