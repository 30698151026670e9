"""The simulator's MEMS sensor model (`SensorModel`), readable from TOML.

Defaults from the seed paper's Table 1 where it gives a figure (gyro drift
100 deg/h, accelerometer bias 1 mg, 100 Hz); see `ahrsref.datasets.simulate`
for the measurement equations.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ahrsref.config import read_toml
from ahrsref.errors import InputError
from ahrsref.geometry import EARTH_RATE_RAD_S, G0_M_S2

_DEG = math.pi / 180.0
_DEG_H = _DEG / 3600.0


@dataclass(frozen=True)
class SensorModel:
    """MEMS AHRS error model; every field is in the unit its name says.

    Attributes:
        sample_rate_hz: IMU and magnetometer rate fs [Hz]. Default 100 (Table 1).
        gyro_noise_rad_s_rthz: gyro white-noise density N_g [rad/s/sqrt(Hz)];
            per-sample sigma N_g * sqrt(fs). Default 1.7e-4 (0.58 deg/sqrt(h)).
        gyro_bias_rad_s: per-axis sigma of the turn-on gyro bias [rad/s].
            Default 100 deg/h (Table 1's gyro drift).
        gyro_bias_rw_rad_s_rts: gyro bias random-walk density K_g
            [rad/s/sqrt(s)]; after T seconds the bias has moved K_g sqrt(T).
            Default 2e-6 (about 5 deg/h in 180 s, 25 deg/h in 1 h).
        gyro_scale_misalignment: 3x3 E of the gyro's scale-factor (diagonal)
            and axis-misalignment (off-diagonal) errors: the gyro reads
            (I + E) omega. Default zero.
        accel_noise_m_s2_rthz: accelerometer white-noise density
            [m/s^2/sqrt(Hz)]. Default 1e-3 (about 100 ug/sqrt(Hz)).
        accel_bias_m_s2: per-axis sigma of the constant accelerometer bias
            [m/s^2]. Default 1 mg (Table 1).
        accel_scale_error: per-axis accelerometer scale-factor error s
            (fraction: the axis reads (1 + s) f). Default 0.
        mag_noise_ut_rthz: magnetometer white-noise density [uT/sqrt(Hz)];
            default 0.02 (0.2 uT per sample at 100 Hz).
        hard_iron_ut: hard-iron offset h [uT]. Default (12, -7, 4).
        soft_iron_distortion: symmetric 3x3 A with raw = A @ m_b + h
            (calibration's soft_iron is A^-1). Default within +-6 % of identity.
        field_ut: Earth field strength [uT]. Default 50.
        dip_deg: field inclination below the horizontal [deg]. Default 60.
        declination_deg: magnetic north east of true north [deg]; truth
            heading is true heading. Default 0.
        latitude_deg: latitude for the Earth rate seen by the gyro [deg].
            Default 35.
        earth_rate: whether the gyro sees the Earth rate. Default True.
        speed_noise_m_s: sigma of the aiding speed [m/s]. Default 0.02.
        depth_noise_m: sigma of the aiding depth [m]. Default 0.05.
        aiding_rate_hz: rate of the aiding streams [Hz]. Default 10.
    """

    sample_rate_hz: float = 100.0
    gyro_noise_rad_s_rthz: float = 1.7e-4
    gyro_bias_rad_s: float = 100.0 * _DEG_H
    gyro_bias_rw_rad_s_rts: float = 2e-6
    gyro_scale_misalignment: tuple[tuple[float, float, float], ...] = (
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    accel_noise_m_s2_rthz: float = 1e-3
    accel_bias_m_s2: float = 1e-3 * G0_M_S2
    accel_scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag_noise_ut_rthz: float = 0.02
    hard_iron_ut: tuple[float, float, float] = (12.0, -7.0, 4.0)
    soft_iron_distortion: tuple[tuple[float, float, float], ...] = (
        (1.04, 0.03, -0.02),
        (0.03, 0.95, 0.04),
        (-0.02, 0.04, 1.02),
    )
    field_ut: float = 50.0
    dip_deg: float = 60.0
    declination_deg: float = 0.0
    latitude_deg: float = 35.0
    earth_rate: bool = True
    speed_noise_m_s: float = 0.02
    depth_noise_m: float = 0.05
    aiding_rate_hz: float = 10.0

    def field_n_ut(self) -> np.ndarray:
        """Earth field in NED [uT] (north, east, down)."""
        inc, dec = self.dip_deg * _DEG, self.declination_deg * _DEG
        return self.field_ut * np.array(
            [math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)]
        )

    def earth_rate_n_rad_s(self) -> np.ndarray:
        """Earth rotation in NED [rad/s]."""
        if not self.earth_rate:
            return np.zeros(3)
        lat = self.latitude_deg * _DEG
        return EARTH_RATE_RAD_S * np.array([math.cos(lat), 0.0, -math.sin(lat)])


def load_sensor_model(path: str | os.PathLike[str]) -> SensorModel:
    """A `SensorModel` with the fields given in a TOML file (the rest default).

    Example: ``field_ut = 30.0``, ``dip_deg = 40.0``,
    ``hard_iron_ut = [0.0, 0.0, 0.0]``, ``earth_rate = false``.
    """
    src = Path(path)
    spec = read_toml(src, "sensor")
    known = {f.name: f for f in dataclasses.fields(SensorModel)}
    values: dict[str, Any] = {}
    for key, val in spec.items():
        if key not in known:
            raise InputError(f"{src}: unknown sensor field {key!r} (known: {', '.join(known)})")
        default = getattr(SensorModel(), key)
        if isinstance(default, bool):
            if not isinstance(val, bool):
                raise InputError(f"{src}: {key} = {val!r}, expected true or false")
        elif isinstance(default, float):
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
                raise InputError(f"{src}: {key} = {val!r}, expected a number")
            if val < 0 and key not in ("declination_deg", "latitude_deg", "dip_deg"):
                raise InputError(f"{src}: {key} = {val!r}, expected a value >= 0")
            val = float(val)
        else:
            shape = np.shape(default)
            try:
                arr = np.asarray(val, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.zeros(0)
            if arr.shape != shape or not np.isfinite(arr).all():
                raise InputError(f"{src}: {key} must be numbers of shape {shape}")
            if key == "soft_iron_distortion" and (
                not np.allclose(arr, arr.T) or np.linalg.eigvalsh(arr).min() <= 0
            ):
                raise InputError(f"{src}: soft_iron_distortion must be symmetric positive definite")
            val = tuple(tuple(r) for r in arr.tolist()) if arr.ndim == 2 else tuple(arr.tolist())
        values[key] = val
    model = dataclasses.replace(SensorModel(), **values)
    if model.sample_rate_hz <= 0 or model.aiding_rate_hz <= 0:
        raise InputError(f"{src}: sample_rate_hz and aiding_rate_hz must be positive")
    return model
