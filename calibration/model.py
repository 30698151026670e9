"""The calibration model the estimators use, and its JSON reader (DESIGN.md's calibration JSON).

`Calibration` holds what a run's estimators need from a calibration, every
part optional: the magnetometer hard iron h [uT] and soft iron S (calibrated =
S @ (raw - h), S symmetric positive definite), whether the fit's coverage was
``good`` or ``poor`` (a poor fit leaves the hard iron to the smoother), and the
gyro bias [rad/s]. `load_calibration` reads the JSON `calibrate` writes (other
keys allowed, misspellings of these refused); `Calibration.apply_mag`
calibrates raw field samples.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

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


@dataclass(frozen=True)
class Calibration:
    """A run's calibration as the estimators use it (every part optional).

    Attributes:
        hard_iron_ut: (3,) magnetometer hard iron h [uT], or None.
        soft_iron: (3, 3) soft-iron matrix S (symmetric positive definite), or None.
        coverage: ``good`` or ``poor`` (the fit's field coverage), or None (unknown).
        gyro_bias_rad_s: (3,) gyro bias [rad/s], or None.
    """

    hard_iron_ut: np.ndarray | None = None
    soft_iron: np.ndarray | None = None
    coverage: Literal["good", "poor"] | None = None
    gyro_bias_rad_s: np.ndarray | None = None

    @property
    def mag_calibrated(self) -> bool:
        """A hard iron from a fit whose coverage is not poor (the smoother then trusts it)."""
        return self.hard_iron_ut is not None and self.coverage != "poor"

    def apply_mag(self, raw_ut: np.ndarray) -> np.ndarray:
        """Calibrated field (N, 3) = S @ (raw - h), each part only when given [uT]."""
        mag = np.asarray(raw_ut, dtype=np.float64)
        if self.hard_iron_ut is not None:
            mag = mag - self.hard_iron_ut
        if self.soft_iron is not None:
            mag = mag @ self.soft_iron.T
        return mag

    def to_json(self) -> dict[str, Any]:
        """The calibration JSON's keys for these parts (DESIGN.md)."""
        out: dict[str, Any] = {}
        mag: dict[str, Any] = {}
        if self.hard_iron_ut is not None:
            mag["hard_iron_uT"] = self.hard_iron_ut.tolist()
        if self.soft_iron is not None:
            mag["soft_iron"] = self.soft_iron.tolist()
        if self.coverage is not None:
            mag["coverage"] = self.coverage
        if mag:
            out["mag"] = mag
        if self.gyro_bias_rad_s is not None:
            out["gyro_bias_rad_s"] = self.gyro_bias_rad_s.tolist()
        return out

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], source: str = "calibration") -> Calibration:
        """From the parsed calibration JSON (checked as `load_calibration` checks a file)."""
        return _parse(dict(obj), Path(source))


def as_calibration(obj: Calibration | Mapping[str, Any] | None) -> Calibration:
    """``obj`` as a `Calibration` (a mapping is read as the calibration JSON; None: nothing calibrated)."""
    if obj is None:
        return Calibration()
    if isinstance(obj, Calibration):
        return obj
    return Calibration.from_json(obj)


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """The calibration JSON at ``path`` (DESIGN.md: ``{"mag": {"hard_iron_uT": [3],
    "soft_iron": [[3x3]], "coverage": "good" | "poor", ...}, "gyro_bias_rad_s": [3], ...}``), checked."""
    src = Path(path)
    return _parse(read_json_object(src, "calibration"), src)


#: Bounds of a plausible calibration: a hard iron beyond the widest MEMS magnetometer range
#: (AK8963: +-4900 uT) could not have been measured; a gyro bias beyond 0.5 rad/s (29 deg/s,
#: several times the zero-rate offsets MEMS gyro datasheets give) is a unit error; a soft iron
#: whose gains leave [0.2, 5] is not a magnetometer's distortion.
MAX_HARD_IRON_UT = 5000.0
MAX_GYRO_BIAS_RAD_S = 0.5
SOFT_IRON_GAINS = (0.2, 5.0)


def _parse(cal: dict[str, Any], src: Path) -> Calibration:
    def arr(value: Any, shape: tuple[int, ...], name: str, limit: float | None = None,
            unit: str = "") -> np.ndarray:
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            a = np.zeros(0)
        if a.shape != shape or not np.isfinite(a).all():
            raise InputError(f"{src}: {name} must be finite numbers of shape {shape}")
        if limit is not None and np.abs(a).max() > limit:
            raise InputError(f"{src}: {name} = {a.tolist()}, expected each within +-{limit:g} {unit} "
                             "(a larger value is not a sensor's; check the unit)")
        return a

    _refuse_near_misses(cal, ("mag", "gyro_bias_rad_s"), "", src)
    parts: dict[str, Any] = {}
    mag = cal.get("mag")
    if mag is not None:
        if not isinstance(mag, dict):
            raise InputError(f"{src}: 'mag' must be an object")
        _refuse_near_misses(mag, ("hard_iron_uT", "soft_iron"), "mag.", src)
        if "hard_iron_uT" in mag:
            parts["hard_iron_ut"] = arr(mag["hard_iron_uT"], (3,), "mag.hard_iron_uT", MAX_HARD_IRON_UT, "uT")
        if "coverage" in mag:
            if mag["coverage"] not in ("good", "poor"):
                raise InputError(f"{src}: mag.coverage {mag['coverage']!r}, expected \"good\" or \"poor\"")
            parts["coverage"] = mag["coverage"]
        if "soft_iron" in mag:
            soft = arr(mag["soft_iron"], (3, 3), "mag.soft_iron")
            if not np.allclose(soft, soft.T, atol=1e-9) or np.linalg.eigvalsh(soft).min() <= 0:
                raise InputError(f"{src}: mag.soft_iron must be symmetric positive definite")
            gains = np.linalg.eigvalsh(soft)
            if gains.min() < SOFT_IRON_GAINS[0] or gains.max() > SOFT_IRON_GAINS[1]:
                lo, hi = SOFT_IRON_GAINS
                raise InputError(f"{src}: mag.soft_iron has gains {gains.min():.3g}..{gains.max():.3g}, expected "
                                 f"within [{lo:g}, {hi:g}] (a magnetometer's distortion)")
            parts["soft_iron"] = soft
    if "gyro_bias_rad_s" in cal:
        parts["gyro_bias_rad_s"] = arr(cal["gyro_bias_rad_s"], (3,), "gyro_bias_rad_s", MAX_GYRO_BIAS_RAD_S,
                                       "rad/s")
    return Calibration(**parts)
