"""``ahrsref calibrate``: the whole calibration of one run, as a typed result.

Parts: the magnetometer fit (`ahrsref.calibration.mag`), the gyro bias from
rest and the accelerometer bias/scale from static positions
(`ahrsref.calibration.inertial`), a comparison with the World Magnetic Model
where meta.json gives ``location`` and ``date``. The smoother's own estimate
of the residual hard iron left after the fit (``smoother_residual_ut``, NaN
here) is filled in by `ahrsref.pipelines.calibrate_run`, which may use the
smoother (this package may not).

World Magnetic Model: `pygeomag` (a pure-Python port of NOAA's WMM that ships
the WMM2025 coefficients, valid 2025-2030; no compiled parts, so it installs
anywhere ahrsref does). The fitted field norm is compared with the model's
total intensity, and the measured dip (90 deg minus the mean angle between
the accelerometer's down and the calibrated field over the rest samples) with
its inclination.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from datetime import date
from typing import Any

import numpy as np

from ahrsref.calibration.inertial import AccelCalibration, GyroBias, accel_calibration, gyro_bias, rest_spans
from ahrsref.calibration.mag import MagCalibration, calibrate_mag
from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning, InputError


@dataclass
class CalibrationResult:
    """Everything `calibrate` estimated (see the module docs)."""

    mag: MagCalibration
    gyro: GyroBias | None
    accel: AccelCalibration
    dip_deg: float
    wmm: dict[str, Any] | None
    smoother_residual_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    smoother_residual_sigma_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """The calibration JSON of DESIGN.md (with more keys beside the contract's)."""
        mag = self.mag.to_json()
        mag["dip_deg"] = self.dip_deg
        if self.wmm is not None:
            mag["wmm"] = self.wmm
        if np.isfinite(self.smoother_residual_ut).all():
            mag["smoother_residual_hard_iron_uT"] = self.smoother_residual_ut.tolist()
            mag["smoother_residual_hard_iron_sigma_uT"] = self.smoother_residual_sigma_ut.tolist()
        out: dict[str, Any] = {"mag": mag}
        if self.gyro is not None:
            out["gyro_bias_rad_s"] = self.gyro.bias_rad_s.tolist()
            out["gyro"] = self.gyro.to_json()
        else:
            out["gyro"] = {"estimable": False, "reason": "no rest span in the run"}
        out["accel"] = self.accel.to_json()
        out["notes"] = list(self.notes)
        return out


def _decimal_year(text: Any, source: str) -> float:
    try:
        text = str(text)
        d = date.fromisoformat(text[:10])
        if len(text) > 10 and text[10] not in "T ":
            raise ValueError(text)
    except ValueError:
        raise InputError(f"{source}: date {text!r}, expected an ISO date (YYYY-MM-DD)") from None
    start = date(d.year, 1, 1)
    return d.year + (d - start).days / (date(d.year + 1, 1, 1) - start).days


def wmm_compare(meta: dict[str, Any], field_norm_ut: float, dip_deg: float, source: str) -> dict[str, Any] | None:
    """The WMM field at meta's location and date beside the fitted one (None without both)."""
    loc, when = meta.get("location"), meta.get("date")
    if loc is None or when is None:
        return None
    if not isinstance(loc, dict):
        raise InputError(f"{source}: location {loc!r}, expected an object with lat_deg, lon_deg (and alt_m)")
    try:
        lat, lon = float(loc["lat_deg"]), float(loc["lon_deg"])
        alt_km = float(loc.get("alt_m", 0.0)) / 1000.0
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{source}: location needs numbers lat_deg, lon_deg (and alt_m)") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
        raise InputError(f"{source}: location lat_deg {lat}, lon_deg {lon} out of range (degrees)")
    if not -1e4 <= alt_km * 1000.0 <= 1e6:
        raise InputError(f"{source}: location alt_m {alt_km * 1000.0:g}, expected metres between -10 km and 1000 km")
    year = _decimal_year(when, source)
    from pygeomag import GeoMag

    model = GeoMag()
    lo, hi = model.life_span
    if not lo <= year <= hi:
        return {"model": model.model, "note": f"date {when} outside the model's {lo:g}-{hi:g} span: not compared"}
    r = model.calculate(glat=lat, glon=lon, alt=alt_km, time=year)
    field_ut = float(r.f) / 1000.0  # nT -> uT
    return {"model": model.model, "field_uT": field_ut, "dip_deg": float(r.i), "declination_deg": float(r.d),
            "field_diff_uT": field_norm_ut - field_ut,
            "dip_diff_deg": dip_deg - float(r.i) if math.isfinite(dip_deg) else None}


def measured_dip(f_b: np.ndarray, mag_cal: np.ndarray, rest: np.ndarray) -> float:
    """90 deg minus the mean angle between the accelerometer's down and the field [deg]."""
    if rest.sum() < 10:
        return float("nan")
    down = -f_b[rest] / np.linalg.norm(f_b[rest], axis=1, keepdims=True)
    m = mag_cal[rest] / np.linalg.norm(mag_cal[rest], axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(down * m, axis=1), -1.0, 1.0)))
    return float(90.0 - ang.mean())


def calibrate(run: Run, fit: str = "auto", source: str | None = None) -> CalibrationResult:
    """Calibrate ``run`` (magnetometer, gyro bias, accelerometer) with ``fit`` for the field.

    ``source`` (the run folder) names the files in error messages.
    """
    where = source or run.name
    if run.mag is None or len(run.mag) == 0:
        raise InputError(f"{where}/mag.parquet: no magnetometer table, expected field samples in uT")
    raw = run.mag[["mx", "my", "mz"]].to_numpy(dtype=np.float64)
    mag = calibrate_mag(raw, fit, source=f"{where}/mag.parquet")
    t = run.t_s
    gyro = run.imu[["gx", "gy", "gz"]].to_numpy(dtype=np.float64)
    f_b = run.f_b_m_s2
    spans = rest_spans(t, gyro, f_b)
    g = gyro_bias(gyro, spans)
    acc = accel_calibration(f_b, spans)
    rest = np.zeros(t.size, dtype=bool)
    for a, b in spans:
        rest[a:b] = True
    t_mag = run.mag["t"].to_numpy()
    notes = list(mag.notes)
    overlap = max(0.0, min(t[-1], t_mag[-1]) - max(t[0], t_mag[0]))
    if overlap < 0.5 * max(t_mag[-1] - t_mag[0], 1e-9):
        warnings.warn(f"{where}: mag.parquet ({t_mag[0]:.2f}-{t_mag[-1]:.2f} s) and imu.parquet "
                      f"({t[0]:.2f}-{t[-1]:.2f} s) overlap for {overlap:.2f} s only: no dip measured",
                      AhrsrefWarning, stacklevel=2)
        notes.append("dip: not measured (the magnetometer and the IMU barely overlap in time)")
        dip = float("nan")
    else:
        mag_at_imu = np.column_stack([np.interp(t, t_mag, raw[:, i]) for i in range(3)])
        inside = (t >= t_mag[0]) & (t <= t_mag[-1])
        dip = measured_dip(f_b, mag.apply(mag_at_imu), rest & inside)
    wmm = wmm_compare(run.meta, mag.field_norm_ut, dip, f"{where}/meta.json")
    if wmm is None and ("location" in run.meta) != ("date" in run.meta):
        notes.append("World Magnetic Model: not compared (meta.json needs both location and date)")
    if g is None:
        notes.append("gyro bias: no rest span (1 s windows, gyro std < 0.005 rad/s, accelerometer std < 0.05 m/s^2, "
                     "for 2 s or more)")
    if not acc.estimable:
        notes.append(f"accelerometer: not estimable: {acc.reason}")
    return CalibrationResult(mag=mag, gyro=g, accel=acc, dip_deg=dip, wmm=wmm, notes=notes)
