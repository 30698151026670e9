"""Parameters of the replayed EKF (`ahrsref.filters.ekf`): one frozen dataclass, readable from TOML.

Each field is declared once (`ahrsref.config.param`): default, unit, physical
range (outside it the filter divides by ~0 or never moves) and meaning; the
README's EKF table is rendered from them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from ahrsref.config import check_fields, load_dataclass, load_toml_dataclass, param

_EVERY = (1, 1000)  # use every n-th sample: 1 (all) to 1000


@dataclass(frozen=True)
class EkfParams:
    """Parameters of the replayed EKF: a multiplicative EKF on the quaternion error
    and the gyro bias, updated with the gravity direction (its sigma multiplied by
    ``gslave_factor`` while G-slave is engaged) and the magnetometer heading (gated
    at ``mag_gate_sigmas``). Units, ranges and defaults: the declarations below.
    """

    KIND: ClassVar[str] = "EKF parameter"

    gyro_noise_rad_s_rthz: float = param(
        3e-4, unit="rad/s/sqrt(Hz)", lo=1e-7, hi=1.0, doc="gyro white noise density")
    gyro_bias_rw_rad_s_rts: float = param(
        1e-5, unit="rad/s/sqrt(s)", lo=1e-10, hi=1e-1, doc="gyro bias random walk")
    initial_bias_sigma_rad_s: float = param(
        0.005, unit="rad/s", lo=1e-7, hi=1.0, doc="1-sigma of the initial bias (0.005: 1000 deg/h)")
    initial_attitude_sigma_rad: float = param(
        0.1, unit="rad", lo=1e-5, hi=4.0, doc="1-sigma of the initial attitude error")
    sigma_accel_rad: float = param(
        0.05, unit="rad", lo=3e-3, hi=10.0, doc="sigma of the measured gravity direction")
    accel_update_every: int = param(
        1, unit="samples", lo=_EVERY[0], hi=_EVERY[1], doc="use every n-th accelerometer sample")
    gslave: bool = param(True, unit="-", doc="enable the G-slave mode")
    gslave_accel_m_s2: float = param(
        0.3, unit="m/s^2", lo=1e-3, hi=100.0, doc="| |f| - g | above which G-slave engages")
    gslave_rate_rad_s: float = param(
        0.01, unit="rad/s", lo=1e-5, hi=100.0,
        doc="|omega| above which G-slave engages (0.01 rad/s = 0.57 deg/s: the fms turns peak at 2 deg/s; "
            "at 0.05 it never engaged there, as with G-slave off: turn roll error without a speed 0.90-0.94 deg RMS; "
            "at 0.01 0.02-0.10 deg, benchmarks/ekf.py)")
    gslave_factor: float = param(
        30.0, unit="-", lo=1.0, hi=1e6, doc="accelerometer sigma multiplier while G-slave is engaged")
    use_speed: bool = param(
        True, unit="-", doc="remove the centripetal term (and du/dt) with a known forward speed")
    sigma_mag_rad: float = param(
        0.05, unit="rad", lo=5e-3, hi=10.0, doc="sigma of the magnetometer heading")
    mag_update_every: int = param(
        1, unit="samples", lo=_EVERY[0], hi=_EVERY[1], doc="use every n-th magnetometer sample")
    mag_gate_sigmas: float = param(
        5.0, unit="sigma", lo=1.0, hi=1e6,
        doc="skip heading innovations beyond this many sigmas (after `MAG_REACQUIRE` = 200 in a row the "
            "next one is taken: a filter whose heading sigma collapsed would otherwise never recover)")
    declination_deg: float = param(
        float("nan"), unit="deg", lo=-180.0, hi=180.0, nan_ok=True,
        doc="magnetic declination (magnetic north east of true); NaN takes meta.magnetic.declination_deg "
            "(0 without it)")
    init_s: float = param(
        1.0, unit="s", lo=1e-3, hi=600.0, doc="seconds of data averaged for the initial TRIAD attitude")

    def __post_init__(self) -> None:
        check_fields(self)


def check_params(values: Mapping[str, Any], src: str) -> EkfParams:
    """An `EkfParams` from a mapping of field values, each checked (InputError)."""
    return load_dataclass(EkfParams, values, src)


def load_params(path: str | os.PathLike[str] | None) -> EkfParams:
    """Defaults, with the fields a TOML file gives replaced (checked)."""
    if path is None:
        return EkfParams()
    return load_toml_dataclass(EkfParams, path, "EKF parameters")
