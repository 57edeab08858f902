"""`make demo`: the main job on the bundled samples, as a user runs it.

For each recording in data-samples/: `armtrack track --plot` (angles CSV, sidecar JSON and
the figure of the angles), then
`armtrack compare` against its optical CSV (report, figures), then `armtrack summarize`
over the reports compared alike (the simulated samples; the real trial is compared with
its own options, NAME.compare-args, and keeps its own report). Everything is written
under out/.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "data-samples"
OUT = ROOT / "out"


def run(*args: str) -> None:
    cmd = [sys.executable, "-m", "armtrack", *args]
    print("$ armtrack " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def main() -> int:
    OUT.mkdir(exist_ok=True)
    reports, apart = [], []
    for rec in sorted(SAMPLES.glob("*.h5")):
        name = rec.stem
        cfg = rec.with_suffix(".toml")
        optical = SAMPLES / f"{name}.optical.csv"
        angles = OUT / f"{name}.angles.csv"
        args = ["track", str(rec.relative_to(ROOT)), "-o", str(angles.relative_to(ROOT)),
                "--plot"]
        if cfg.exists():
            args += ["-c", str(cfg.relative_to(ROOT))]
        extra = SAMPLES / f"{name}.demo-args"
        if extra.exists():  # per-sample options (e.g. a real trial's calibration and pose)
            args += extra.read_text().split()
        run(*args)
        if optical.exists():
            report = OUT / f"{name}.report"
            cargs = ["compare", str(angles.relative_to(ROOT)), str(optical.relative_to(ROOT)),
                     "-o", str(report.relative_to(ROOT))]
            flags = SAMPLES / f"{name}.compare-args"
            if flags.exists():
                cargs += flags.read_text().split()
            run(*cargs)
            # a summary averages reports made alike (summarize warns otherwise)
            (apart if flags.exists() else reports).append(str(report.relative_to(ROOT)))
    if reports:
        run("summarize", *reports, "-o", str((OUT / "summary").relative_to(ROOT)))
    for r in apart:
        print(f"{r}: compared with its own options (not in the summary)")
    print(f"\ndemo outputs in {OUT.relative_to(ROOT)}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
