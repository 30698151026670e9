"""Parameters of the replayed EKF (`ahrsref.filters.ekf`): one frozen dataclass, readable from TOML."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ahrsref.config import read_toml
from ahrsref.errors import InputError


@dataclass(frozen=True)
class EkfParams:
    """Parameters of the replayed EKF.

    Attributes:
        gyro_noise_rad_s_rthz: gyro white noise density [rad/s/sqrt(Hz)]. Default 3e-4.
        gyro_bias_rw_rad_s_rts: gyro bias random walk [rad/s/sqrt(s)]. Default 1e-5.
        initial_bias_sigma_rad_s: 1-sigma of the initial bias [rad/s]. Default 0.005 (1000 deg/h).
        initial_attitude_sigma_rad: 1-sigma of the initial attitude error [rad]. Default 0.1.
        sigma_accel_rad: sigma of the measured gravity direction [rad]. Default 0.05.
        accel_update_every: use every n-th accelerometer sample. Default 1.
        gslave: enable the G-slave mode. Default True.
        gslave_accel_m_s2: | |f| - g | above which G-slave engages [m/s^2]. Default 0.3.
        gslave_rate_rad_s: |omega| above which G-slave engages [rad/s]. Default 0.01
            (0.57 deg/s: the fms turns peak at 2 deg/s; at 0.05 it never engaged there and
            the turn roll error without a speed was 0.93 deg RMS, at 0.01 0.09 deg).
        gslave_factor: accelerometer sigma multiplier while engaged. Default 30.
        use_speed: remove the centripetal term with a known forward speed. Default True.
        sigma_mag_rad: sigma of the magnetometer heading [rad]. Default 0.05.
        mag_update_every: use every n-th magnetometer sample. Default 1.
        mag_gate_sigmas: skip heading innovations beyond this many sigmas (after
            `MAG_REACQUIRE` = 200 in a row the next one is taken: a filter whose
            heading sigma collapsed would otherwise never recover). Default 5.
        declination_deg: magnetic declination [deg] (magnetic north east of true);
            NaN takes meta.magnetic.declination_deg (0 without it). Default NaN.
        init_s: seconds of data averaged for the initial TRIAD attitude. Default 1.
    """

    gyro_noise_rad_s_rthz: float = 3e-4
    gyro_bias_rw_rad_s_rts: float = 1e-5
    initial_bias_sigma_rad_s: float = 0.005
    initial_attitude_sigma_rad: float = 0.1
    sigma_accel_rad: float = 0.05
    accel_update_every: int = 1
    gslave: bool = True
    gslave_accel_m_s2: float = 0.3
    gslave_rate_rad_s: float = 0.01
    gslave_factor: float = 30.0
    use_speed: bool = True
    sigma_mag_rad: float = 0.05
    mag_update_every: int = 1
    mag_gate_sigmas: float = 5.0
    declination_deg: float = float("nan")
    init_s: float = 1.0


#: The physical range each field must lie in (outside it the filter divides by ~0 or
#: never moves); declination in degrees either way.
RANGES: dict[str, tuple[float, float]] = {
    "gyro_noise_rad_s_rthz": (1e-7, 1.0), "gyro_bias_rw_rad_s_rts": (1e-10, 1e-1),
    "initial_bias_sigma_rad_s": (1e-7, 1.0), "initial_attitude_sigma_rad": (1e-5, 4.0),
    "sigma_accel_rad": (3e-3, 10.0), "accel_update_every": (1, 1000), "gslave_accel_m_s2": (1e-3, 100.0),
    "gslave_rate_rad_s": (1e-5, 100.0), "gslave_factor": (1.0, 1e6), "sigma_mag_rad": (5e-3, 10.0),
    "mag_update_every": (1, 1000), "mag_gate_sigmas": (1.0, 1e6), "declination_deg": (-180.0, 180.0),
    "init_s": (1e-3, 600.0),
}


def check_params(values: dict[str, Any], src: str) -> EkfParams:
    """An `EkfParams` from a mapping of field values, each checked (InputError)."""
    known = {f.name for f in dataclasses.fields(EkfParams)}
    default = EkfParams()
    out: dict[str, Any] = {}
    for key, val in values.items():
        if key not in known:
            raise InputError(f"{src}: unknown EKF parameter {key!r} (known: {', '.join(sorted(known))})")
        d = getattr(default, key)
        if isinstance(d, bool):
            if not isinstance(val, bool):
                raise InputError(f"{src}: {key} = {val!r}, expected true or false")
        elif isinstance(val, bool) or not isinstance(val, int | float):
            raise InputError(f"{src}: {key} = {val!r}, expected a number")
        elif key == "declination_deg" and isinstance(val, float) and math.isnan(val):
            pass  # NaN: take meta's
        else:
            lo, hi = RANGES[key]
            if not (math.isfinite(val) and lo <= val <= hi):
                what = "a positive number" if val <= 0 and lo > 0 else f"a value in [{lo:g}, {hi:g}]"
                raise InputError(f"{src}: {key} = {val!r}, expected {what}")
            if isinstance(d, int):
                if int(val) != val:
                    raise InputError(f"{src}: {key} = {val!r}, expected a whole number")
                val = int(val)
        out[key] = val
    return dataclasses.replace(default, **out)


def load_params(path: str | os.PathLike[str] | None) -> EkfParams:
    """Defaults, with the fields a TOML file gives replaced (checked)."""
    if path is None:
        return EkfParams()
    return check_params(read_toml(Path(path), "EKF parameters"), str(path))
