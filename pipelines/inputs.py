"""What several pipelines read the same way: a run's calibration, and JSON-safe values.

Calibration: an explicit path is required to exist; without one,
``RUN/calibration.json`` is used when it exists, and no calibration otherwise.
The calibration object is passed on as it is (the smoother, the EKF and Dask
tasks take it whole).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ahrsref.calibration.model import load_calibration


def run_calibration(run_dir: str | os.PathLike[str],
                    path: str | os.PathLike[str] | None = None) -> tuple[Any, Path | None]:
    """The calibration to use for ``run_dir`` and the file it came from (None, None without one)."""
    cal_path = Path(path) if path else Path(run_dir) / "calibration.json"
    if path or cal_path.is_file():
        return load_calibration(cal_path), cal_path
    return None, None


def json_safe(obj: Any) -> Any:
    """NaN and infinities as null (JSON has neither), numpy scalars as Python ones."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj
