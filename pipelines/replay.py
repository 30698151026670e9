"""Replay the seed paper's EKF on a run folder (``ahrsref replay``): ``attitude/NAME``."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ahrsref.datasets.run import check_name, read_run, write_attitude
from ahrsref.errors import InputError
from ahrsref.filters.ekf import ReplayResult, replay
from ahrsref.filters.params import EkfParams
from ahrsref.pipelines.inputs import run_calibration

#: Attitude tables that replay never overwrites: data, or another command's output.
PROTECTED_TABLES = ("truth", "reference", "smoothed", "ekf")


@dataclass
class ReplayRunResult:
    """The replayed filter, the table it was written to and the calibration file used (None: none)."""

    result: ReplayResult
    path: Path
    calibration_path: Path | None


def check_replay_name(name: str) -> str:
    """A table name replay may write (a file name, and none of `PROTECTED_TABLES`)."""
    check_name(name, "attitude")
    if name.lower() in PROTECTED_TABLES:  # case too: on a case-insensitive file system TRUTH is truth
        raise InputError(f"--name {name}: the run's own {name.lower()} table (expected another name, e.g. replay)")
    return name


def replay_run(run_dir: str | os.PathLike[str], params: EkfParams | None = None,
               calibration: str | os.PathLike[str] | None = None, name: str = "replay") -> ReplayRunResult:
    """Replay the EKF on ``run_dir`` (with ``calibration``, else RUN/calibration.json when it exists)."""
    check_replay_name(name)
    run = read_run(run_dir)
    cal, cal_path = run_calibration(run_dir, calibration)
    res = replay(run, params, cal)
    out = write_attitude(run_dir, name, res.table())
    return ReplayRunResult(result=res, path=out, calibration_path=cal_path)
