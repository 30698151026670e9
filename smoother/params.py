"""Parameters of the attitude smoother: one frozen dataclass, readable from TOML."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from ahrsref.config import read_toml
from ahrsref.errors import InputError


@dataclass(frozen=True)
class SmootherParams:
    """Noise model and structure of the attitude factor graph.

    Attributes:
        keyframe_rate_hz: rotation keyframes per second. Default 10 (the
            GTSAM notes measured no gain from 100 Hz at 10x the cost).
        gyro_noise_rad_s_rthz: gyro white-noise density [rad/s/sqrt(Hz)], the
            AHRSFactor's preintegration covariance (N^2). Default 1.7e-4.
        bias_rw_rad_s_rts: gyro-bias random walk [rad/s/sqrt(s)]: between
            keyframes dt apart the bias may move sigma = K sqrt(dt). Default 1e-4.
        bias_prior_rad_s: sigma of the prior on the first bias [rad/s]. Default
            0.01 (2000 deg/h: weak).
        gravity_window_s: length of the centred window over which the specific
            force is averaged in the (gyro-propagated) nav frame [s]. Default 2.
        gravity_sigma_rad: sigma of the averaged gravity direction at rest
            [rad]. Default 0.01.
        gravity_sigma_per_m_s2: sigma added per m/s^2 of | |f_avg| - g | [rad per
            m/s^2]. Default 0.05.
        gravity_sigma_per_rad_s: sigma added per rad/s of mean |omega| in the
            window [rad per rad/s] (the offline G-slave). Default 0.02.
        gravity_huber_k: Huber threshold of the gravity factors [sigmas]. Default 1.345.
        mag_window_s: window of the magnetometer average [s]. Default 2.
        mag_sigma_rad: sigma of the horizontal field direction [rad]. Default 0.05.
        mag_cauchy_k: Cauchy threshold of the magnetometer factors [sigmas]. Default 1.
        use_speed: remove the centripetal term omega x v_b from the specific
            force when the run has aiding/speed or meta.nominal_speed_m_s.
            Default True.
        max_iterations: Levenberg-Marquardt iteration limit. Default 100.
    """

    keyframe_rate_hz: float = 10.0
    gyro_noise_rad_s_rthz: float = 1.7e-4
    bias_rw_rad_s_rts: float = 1e-4
    bias_prior_rad_s: float = 0.01
    gravity_window_s: float = 2.0
    gravity_sigma_rad: float = 0.01
    gravity_sigma_per_m_s2: float = 0.05
    gravity_sigma_per_rad_s: float = 0.02
    gravity_huber_k: float = 1.345
    mag_window_s: float = 2.0
    mag_sigma_rad: float = 0.05
    mag_cauchy_k: float = 1.0
    use_speed: bool = True
    max_iterations: int = 100


def load_params(path: str | os.PathLike[str] | None) -> SmootherParams:
    """Defaults, with the fields a TOML file gives replaced (checked)."""
    if path is None:
        return SmootherParams()
    src = Path(path)
    spec = read_toml(src, "params")
    known = {f.name for f in dataclasses.fields(SmootherParams)}
    values: dict[str, float | int | bool] = {}
    for key, val in spec.items():
        if key not in known:
            raise InputError(f"{src}: unknown smoother parameter {key!r} (known: {', '.join(sorted(known))})")
        default = getattr(SmootherParams(), key)
        if isinstance(default, bool):
            if not isinstance(val, bool):
                raise InputError(f"{src}: {key} = {val!r}, expected true or false")
        elif isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val) or val <= 0:
            raise InputError(f"{src}: {key} = {val!r}, expected a positive number")
        values[key] = int(val) if isinstance(default, int) and not isinstance(default, bool) else val
    return dataclasses.replace(SmootherParams(), **values)  # type: ignore[arg-type]
