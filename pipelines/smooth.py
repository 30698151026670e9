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
from ahrsref.datasets.stream import attitude_writer, open_run
from ahrsref.pipelines.inputs import run_calibration
from ahrsref.smoother import SmootherParams, SmootherSummary, smooth_stream


@dataclass
class SmoothRunResult:
    """The smoother's summary, the table it was written to and the calibration file used (None: none)."""

    result: SmootherSummary
    path: Path
    calibration_path: Path | None


def smooth_run(run_dir: str | os.PathLike[str], calibration: str | os.PathLike[str] | None = None,
               params: SmootherParams | None = None, model: str = "auto", workers: int = 1) -> SmoothRunResult:
    """Smooth ``run_dir`` with its calibration (``calibration``, else RUN/calibration.json when it exists).

    The run is read and the table written window by window (`ahrsref.datasets.stream`,
    `ahrsref.smoother.smooth_stream`): peak memory is that of one window (``workers`` of them
    at once), not of the log.
    """
    source = open_run(run_dir)
    cal, cal_path = run_calibration(run_dir, calibration)
    with attitude_writer(run_dir, "smoothed") as write:
        summary = smooth_stream(source, lambda piece: write(piece.table()), params or SmootherParams(), cal,
                                model=model, workers=workers)
    record_heading(run_dir, summary.heading_reference)
    return SmoothRunResult(result=summary, path=Path(run_dir) / "attitude" / "smoothed.parquet",
                           calibration_path=cal_path)


def record_heading(run_dir: str | os.PathLike[str], heading_reference: str) -> None:
    """Set meta.json ``smoothed_heading`` (the rest of the file as it was; atomic)."""
    path = Path(run_dir) / "meta.json"
    meta = json.loads(path.read_text(encoding="utf-8"))
    if meta.get("smoothed_heading") != heading_reference:
        meta["smoothed_heading"] = heading_reference
        write_text(path, json.dumps(meta, indent=2, sort_keys=False) + "\n")
