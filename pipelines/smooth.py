"""Smooth a run folder (``ahrsref smooth``): the smoother's ``attitude/smoothed`` table.

meta.json ``smoothed_heading`` records what that table's heading is referred
to: ``magnetic`` (the field's north) or ``relative`` (a run without a
magnetometer: the gyro's heading from a free start, 0 at the first sample);
``ahrsref score`` aligns a relative heading before scoring it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from ahrsref.atomic import write_text
from ahrsref.datasets.run import read_run, write_attitude
from ahrsref.pipelines.inputs import run_calibration
from ahrsref.smoother import SmootherParams, SmootherResult, smooth


@dataclass
class SmoothRunResult:
    """The smoother's result, the table it was written to and the calibration file used (None: none)."""

    result: SmootherResult
    path: Path
    calibration_path: Path | None


def smooth_run(run_dir: str | os.PathLike[str], calibration: str | os.PathLike[str] | None = None,
               params: SmootherParams | None = None, model: str = "auto") -> SmoothRunResult:
    """Smooth ``run_dir`` with its calibration (``calibration``, else RUN/calibration.json when it exists)."""
    run = read_run(run_dir)
    cal, cal_path = run_calibration(run_dir, calibration)
    result = smooth(run, params or SmootherParams(), cal, model=model)
    out = write_attitude(run_dir, "smoothed", result.table())
    record_heading(run_dir, result.heading_reference)
    return SmoothRunResult(result=result, path=out, calibration_path=cal_path)


def record_heading(run_dir: str | os.PathLike[str], heading_reference: str) -> None:
    """Set meta.json ``smoothed_heading`` (the rest of the file as it was; atomic)."""
    path = Path(run_dir) / "meta.json"
    meta = json.loads(path.read_text(encoding="utf-8"))
    if meta.get("smoothed_heading") != heading_reference:
        meta["smoothed_heading"] = heading_reference
        write_text(path, json.dumps(meta, indent=2, sort_keys=False) + "\n")
