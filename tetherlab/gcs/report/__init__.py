"""The run report, from a run directory's recorded data alone (never from a live process):
report.json, report.md and plots/ (Figs. 9-12, 14-15 / 17-18, 19-20 of the paper). One module
a part: files (the run directory read, each record checked), compute (the figures, eqs.
48-49), markdown, plots, compare."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .compare import compare_rows, compare_table
from .compute import compute_report, run_health
from .files import read_table
from .markdown import health_line, report_markdown
from .plots import _plots

__all__ = [
    "build_report",
    "compare_rows",
    "compare_table",
    "compute_report",
    "health_line",
    "load_report",
    "read_table",
    "report_markdown",
    "run_health",
]


def build_report(run_dir: Path, plots: bool = True) -> dict:
    run_dir = Path(run_dir)
    report, series = compute_report(run_dir)
    skipped = report["skipped_records"]
    for r in skipped["records"]:
        print(
            f"tetherlab report: {run_dir / r['file']}:{r['line']}: skipped: {r['why']}",
            file=sys.stderr,
        )
    unnamed = sum(skipped["counts"].values()) - len(skipped["records"])
    if unnamed:
        print(
            f"tetherlab report: {unnamed} more records skipped: {skipped['counts']}",
            file=sys.stderr,
        )
    (run_dir / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (run_dir / "report.md").write_text(report_markdown(report, plots))
    if plots:
        _plots(series, run_dir / "plots")
    return report


def load_report(run_dir: Path) -> dict:
    p = Path(run_dir) / "report.json"
    if not p.is_file():
        return build_report(run_dir, plots=False)
    return json.loads(p.read_text())
