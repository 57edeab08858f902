"""`make score-trial TRIAL=STEM`: any trial of the real-arm-dot session, scored as `make
accuracy-real` scores trials 11 and 13 with the recommended settings.

STEM names a converted trial: STEM.h5 (the IMUs), STEM.toml (its config: lengths,
mountings), STEM.optical.csv (the optical reference) and, if present,
STEM.optical_extra.csv (its ref_ok flags), e.g.
``../shared/real-arm-dot/converted/13_shoulderFlexion``. The session calibration (the
N-pose with the functional pronation axis of trial 3 and the landmark forearm about the
elbow centre of trials 3 and 6) is built from the raw files once, into out/real-session/.
The trial is tracked with the README's recommended settings (its config with
``[arm] carrying_joint = true``, the sternum sensor, the magnetometers as the field survey
decides, ``--smooth``, the start pose from the optical reference), and, as a second row,
also re-aligned at its start (``--realign-at-start``); each run is scored with ``compare
--align --skip-s 0 [--ref-ok]``. Prints the table of RMSE (r, peak) per angle and of the
humeral elevation ``compare`` derives from the shoulder angles; outputs in
out/real-trials/<name>/. Needs ../shared/real-arm-dot (or REAL=path) for the session.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy_real import COLS, ROOT, arm, require_real, session_calibration  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: score_trial.py STEM (e.g. ../shared/real-arm-dot/converted/"
              "13_shoulderFlexion)", file=sys.stderr)
        return 2
    stem = Path(argv[0]).with_suffix("") if argv[0].endswith(".h5") else Path(argv[0])
    need = [Path(f"{stem}{s}") for s in (".h5", ".toml", ".optical.csv")]
    missing = [str(p) for p in need if not p.is_file()]
    if missing:
        print(f"score_trial.py: {', '.join(missing)}: not found; STEM must name a converted "
              "trial (STEM.h5, STEM.toml, STEM.optical.csv)", file=sys.stderr)
        return 2
    rec, toml, optical = need
    extra = Path(f"{stem}.optical_extra.csv")
    session = ROOT / "out" / "real-session"
    calib = session / "landmarks.calib.json"
    if not calib.is_file():
        require_real()
        print(f"building the session calibration in {session} (once)", flush=True)
        session_calibration(session)
    out = ROOT / "out" / "real-trials" / stem.name
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "trial.toml"
    cfg.write_text(toml.read_text().replace("[arm]\n", "[arm]\ncarrying_joint = true\n", 1))
    lines = [f"# {stem.name}: armtrack against the optical reference "
             f"({'ref_ok rows, ' if extra.is_file() else 'every frame, '}after --align)", "",
             "| run | " + " | ".join(f"{c[:-4]} RMSE (r, peak)" for c in COLS)
             + " | humeral elevation (ISB) RMSE (r, peak) |",
             "|---|" + "---|" * 6]
    for name, realign in (("recommended (smoothed)", False),
                          ("recommended, re-aligned at the start", True)):
        tag = "realigned" if realign else "smoothed"
        ang = out / f"{tag}.angles.csv"
        arm("track", rec, "-c", cfg, "--calibration", calib, "--initial-pose-from", optical,
            "-o", ang, "--no-progress", "--smooth", *(["--realign-at-start"] * realign))
        rep = out / f"{tag}.report"
        arm("compare", ang, optical, "--align", "--skip-s", "0",
            *(["--ref-ok", extra] if extra.is_file() else []), "-o", rep, "--no-figures")
        report = json.loads((rep / "report.json").read_text())
        m = {**report["angles"], **report["derived"]}
        lines.append(f"| {name} | " + " | ".join(
            f"{m[c]['rmse']:.1f} ({m[c]['r']:.3f}, {m[c]['peak']:.0f})" if c in m else "–"
            for c in (*COLS, "humeral_elevation_deg")) + " |")
    (out / "score.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"\nwrote {out / 'score.md'}")
    return 0


if __name__ == "__main__":
    import subprocess

    try:
        raise SystemExit(main(sys.argv[1:]))
    except subprocess.CalledProcessError as exc:  # armtrack printed its one-line error
        raise SystemExit(exc.returncode) from None
