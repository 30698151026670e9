"""Smooth a run folder (``ahrsref smooth``): the smoother's ``attitude/smoothed`` table."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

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
    return SmoothRunResult(result=result, path=out, calibration_path=cal_path)
