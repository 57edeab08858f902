"""Shared test helpers: CLI invocation with a fixed terminal, file corruption for fuzzing."""

from __future__ import annotations

import os
from pathlib import Path

from hypothesis import strategies as st

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


def real_arm_dot() -> Path:
    """The real recordings (required by the tests that use them, never skipped): the
    ``REAL_ARM_DOT`` environment variable if set, else ``../shared/real-arm-dot`` beside the
    repository (where CI copies them), else this machine's ``/work/shared/real-arm-dot``
    (a clone made elsewhere, e.g. in a temporary directory)."""
    if os.environ.get("REAL_ARM_DOT"):
        return Path(os.environ["REAL_ARM_DOT"])
    beside = Path(__file__).resolve().parents[2] / "shared" / "real-arm-dot"
    machine = Path("/work/shared/real-arm-dot")
    return beside if beside.is_dir() or not machine.is_dir() else machine


def one_error_line(result) -> str:
    """Assert exit code 2 with exactly one 'armtrack: error:' line on stderr; return it."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


# a random corruption: truncate at, overwrite at, or flip a bit at a relative position
corruption = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("overwrite"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("flip"), st.floats(0.0, 1.0), st.integers(0, 7)),
)


def corrupt(data: bytes, ops) -> bytes:
    """Apply a list of ``corruption`` draws to ``data``."""
    out = bytearray(data)
    for op in ops:
        if not out:
            break
        pos = min(int(op[1] * len(out)), len(out) - 1)
        if op[0] == "truncate":
            del out[pos:]
        elif op[0] == "overwrite":
            out[pos:pos + len(op[2])] = op[2]
        else:
            out[pos] ^= 1 << op[2]
    return bytes(out)


def track_raw_sensors(tmp_path, raw):
    """Write ``raw`` (RawSensor list) as tmp_path/rec.h5 and run ``armtrack track`` on it
    (no self-calibration, no progress bar); returns (click result, h5 path, angles CSV)."""
    from click.testing import CliRunner

    from armtrack.cli import main
    from armtrack.io.opal import write_opal

    h5 = tmp_path / "rec.h5"
    write_opal(h5, raw)
    out = tmp_path / "a.csv"
    r = CliRunner().invoke(main, ["track", str(h5), "-o", str(out), "--no-progress",
                                  "--self-calibration", "off"], env=ENV)
    return r, h5, out
