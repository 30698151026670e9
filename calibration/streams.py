"""The prepared sensor streams every estimator takes (the smoother and the replayed EKF).

`prepare_streams(run, calibration)` turns a `Run` and a `Calibration` into
arrays at the IMU sample times, in the contract's frames and SI units:

* ``omega_b_rad_s``: the gyro rate over each interval [t_k, t_k+1] (meta
  ``gyro_sample_covers``), raw (no bias removed);
* ``f_b_m_s2``: the accelerometer's specific force;
* ``mag_b_ut``: the calibrated field (S @ (raw - h)) interpolated to the IMU
  times, and ``mag_covered``: whether a field sample lies within
  ``max(1 s, 2 x its interval)`` (elsewhere the interpolation is only an
  extrapolation: no heading from it);
* ``speed``: the forward-speed rule of `Run.forward_speed`;
* the declination and the expected dip from meta.json ``magnetic``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ahrsref.calibration.model import Calibration
from ahrsref.datasets.run import ForwardSpeed, MagneticInfo, Run
from ahrsref.datasets.validate import check_mag_time
from ahrsref.errors import AhrsrefWarning, InputError


@dataclass(frozen=True)
class SensorStreams:
    """A run's sensor data prepared for an estimator (see the module docs).

    Attributes:
        name: the run's name (for messages).
        t_s, dt_s: (N,) sample times and intervals [s].
        omega_b_rad_s: (N, 3) interval gyro [rad/s]. f_b_m_s2: (N, 3) specific force [m/s^2].
        mag_b_ut: (N, 3) calibrated field at the IMU times [uT], or None without a magnetometer.
        mag_covered: (N,) a field sample near each time (all False without a magnetometer).
        speed: forward speed at the IMU times, or None.
        magnetic: meta.json's declination, dip and field.
        calibration: what was applied (and what the estimators may read: gyro bias, coverage).
    """

    name: str
    t_s: np.ndarray
    dt_s: np.ndarray
    omega_b_rad_s: np.ndarray
    f_b_m_s2: np.ndarray
    mag_b_ut: np.ndarray | None
    mag_covered: np.ndarray
    speed: ForwardSpeed | None
    magnetic: MagneticInfo
    calibration: Calibration

    @property
    def n(self) -> int:
        return int(self.t_s.size)

    @property
    def sample_rate_hz(self) -> float:
        """Median sample rate [Hz]."""
        return float(1.0 / np.median(np.diff(self.t_s)))


def calibrated_mag(run: Run, calibration: Calibration, stacklevel: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) calibrated field at the IMU times [uT] and (N,) its coverage (see the module docs)."""
    if run.mag is None:
        raise InputError(f"{run.name}: no magnetometer (mag.parquet)")
    t = run.t_s
    t_mag = run.mag["t"].to_numpy()
    if t_mag.size == 0 or t_mag[-1] < t[0] - 1.0 or t_mag[0] > t[-1] + 1.0:
        raise InputError(f"{run.name}: the magnetometer has no sample in {t[0]:.2f}-{t[-1]:.2f} s "
                         "(expected a field for the heading)")
    raw = run.mag[["mx", "my", "mz"]].to_numpy(dtype=np.float64)
    check_mag_time(t, run.imu[["gx", "gy", "gz"]].to_numpy(dtype=np.float64), t_mag, raw, f"{run.name}: mag.parquet")
    mag = np.column_stack([np.interp(t, t_mag, raw[:, i]) for i in range(3)])
    reach = max(1.0, 2.0 * float(np.median(np.diff(t_mag)))) if t_mag.size > 1 else 1.0
    i = np.clip(np.searchsorted(t_mag, t), 1, max(t_mag.size - 1, 1))
    nearest = np.minimum(np.abs(t - t_mag[i - 1]), np.abs(t_mag[np.minimum(i, t_mag.size - 1)] - t))
    covered = nearest <= reach
    mag = calibration.apply_mag(mag)
    if not covered.all():
        warnings.warn(f"{run.name}: the magnetometer covers {100 * covered.mean():.0f} % of "
                      f"{t[0]:.2f}-{t[-1]:.2f} s; no heading factor where it has no sample within {reach:g} s",
                      AhrsrefWarning, stacklevel=stacklevel)
    return mag, covered


def prepare_streams(run: Run, calibration: Calibration | None = None, use_speed: bool = True) -> SensorStreams:
    """The estimator's view of ``run`` with ``calibration`` applied (see the module docs)."""
    cal = calibration or Calibration()
    t = run.t_s
    if run.mag is not None:
        mag, covered = calibrated_mag(run, cal, stacklevel=4)
    else:
        mag, covered = None, np.zeros(t.size, dtype=bool)
    return SensorStreams(
        name=run.name, t_s=t, dt_s=run.sample_intervals(), omega_b_rad_s=run.interval_gyro(),
        f_b_m_s2=run.f_b_m_s2, mag_b_ut=mag, mag_covered=covered,
        speed=run.forward_speed(t) if use_speed else None, magnetic=run.magnetic, calibration=cal)
