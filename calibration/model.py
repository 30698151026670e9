"""Read the calibration JSON of DESIGN.md as the smoother uses it."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ahrsref.config import read_json_object
from ahrsref.errors import InputError


def _refuse_near_misses(obj: dict[str, Any], keys: tuple[str, ...], prefix: str, src: Path) -> None:
    """Other keys are allowed (DESIGN.md: "at least" these), but not a misspelling of one."""
    def norm(k: str) -> str:
        return k.lower().replace("_", "").replace("-", "")

    for k in obj:
        for want in keys:
            if k != want and (norm(k) == norm(want) or (norm(k).startswith(norm(want)[:8]) and want not in obj)):
                raise InputError(f"{src}: key {prefix}{k!r} looks like {prefix}{want!r} (the name, with its unit, "
                                 "is case-sensitive)")


def load_calibration(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``{"mag": {"hard_iron_uT": [3], "soft_iron": [[3x3]], "coverage": "good" | "poor"},
    "gyro_bias_rad_s": [3]}``, checked.

    Every part is optional; calibrated = soft_iron @ (raw - hard_iron). A
    ``poor`` coverage tells the smoother the fit is not to be trusted (it then
    keeps estimating the hard iron itself).
    """
    src = Path(path)
    cal = read_json_object(src, "calibration")

    def arr(value: Any, shape: tuple[int, ...], name: str) -> list[Any]:
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != shape or not np.isfinite(a).all():
            raise InputError(f"{src}: {name} must be finite numbers of shape {shape}")
        out: list[Any] = a.tolist()
        return out

    _refuse_near_misses(cal, ("mag", "gyro_bias_rad_s"), "", src)
    out: dict[str, Any] = {}
    mag = cal.get("mag")
    if mag is not None:
        if not isinstance(mag, dict):
            raise InputError(f"{src}: 'mag' must be an object")
        _refuse_near_misses(mag, ("hard_iron_uT", "soft_iron"), "mag.", src)
        out["mag"] = {}
        if "hard_iron_uT" in mag:
            out["mag"]["hard_iron_uT"] = arr(mag["hard_iron_uT"], (3,), "mag.hard_iron_uT")
        if "coverage" in mag:
            if mag["coverage"] not in ("good", "poor"):
                raise InputError(f"{src}: mag.coverage {mag['coverage']!r}, expected \"good\" or \"poor\"")
            out["mag"]["coverage"] = mag["coverage"]
        if "soft_iron" in mag:
            soft = np.asarray(arr(mag["soft_iron"], (3, 3), "mag.soft_iron"))
            if not np.allclose(soft, soft.T, atol=1e-9) or np.linalg.eigvalsh(soft).min() <= 0:
                raise InputError(f"{src}: mag.soft_iron must be symmetric positive definite")
            out["mag"]["soft_iron"] = soft.tolist()
    if "gyro_bias_rad_s" in cal:
        out["gyro_bias_rad_s"] = arr(cal["gyro_bias_rad_s"], (3,), "gyro_bias_rad_s")
    return out
