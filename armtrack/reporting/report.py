"""A compare report on disk: figures, report.md and report.json, all or nothing."""

from __future__ import annotations

import contextlib
from pathlib import Path

from ..compare import CompareResult


def write_report(result: CompareResult, out_dir: Path, figures: bool = True) -> list[str]:
    """Write the figures, ``report.md`` and, last, ``report.json``, each atomically.

    report.json comes last, so its presence marks a complete report. If anything fails,
    the files this call wrote are removed again (and ``out_dir`` too if this call created
    it), so a failed run leaves no partial report. Returns the file names written.
    """
    from ..io.atomic import atomic_write, write_json
    from .tables import report_markdown

    report = result.to_json_dict()
    created = not out_dir.exists()
    written: list[Path] = []
    try:
        if figures:
            from .figures import plot_angle, plot_overview

            for c in result.columns:
                plot_angle(result, c, out_dir / f"{c}.png")
                written.append(out_dir / f"{c}.png")
            plot_overview(result, out_dir / "overview.png")
            written.append(out_dir / "overview.png")
        with atomic_write(out_dir / "report.md", "w", encoding="utf-8") as fh:
            fh.write(report_markdown(report, figures=[p.name for p in written]))
        written.append(out_dir / "report.md")
        write_json(out_dir / "report.json", report)
        written.append(out_dir / "report.json")
    except BaseException:
        for p in written:
            p.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):
                out_dir.rmdir()
        raise
    return [p.name for p in written]
