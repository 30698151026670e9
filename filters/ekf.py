"""The seed paper's real-time AHRS filter, replayed from raw data.

A multiplicative EKF (the "MEKF" of attitude estimation):

* nominal state: the attitude q_nb (body -> NED, scalar first) and the gyro
  bias b [rad/s]; error state x = (dtheta, db), 6 x 1, with
  ``q_true = q (x) Exp(dtheta)`` (body-frame rotation error);
* propagation with each gyro sample (``omega = gyro - b``, the sample's
  interval per meta ``gyro_sample_covers``): ``q <- q (x) Exp(omega dt)``,
  ``Phi = I + F dt`` with ``F = [[-[omega]x, -I], [0, 0]]``, process noise
  ``diag(N_g^2 dt I, K_b^2 dt I)``;
* gravity update from the accelerometer direction: the measured unit
  specific force against the predicted ``-R^T e_down`` (so H = [[h]x, 0]),
  noise ``sigma_accel_rad`` (rad on the unit sphere);
* G-slave: when | |f| - g | exceeds ``gslave_accel_m_s2`` or |omega| exceeds
  ``gslave_rate_rad_s``, the accelerometer's sigma is multiplied by
  ``gslave_factor`` (the filter then trusts its gyros in turns and
  accelerations); with ``use_speed`` and a forward speed u (aiding/speed or
  meta.nominal_speed_m_s) the centripetal ``omega x (u, 0, 0)`` and the
  along-track ``du/dt`` are removed from the specific force first;
* heading update from the magnetometer: the azimuth of the field rotated into
  NED by the current attitude, against magnetic north (``declination_deg``),
  with H = e_z^T R (a heading-only row: field errors do not reach roll and
  pitch); innovations beyond ``mag_gate_sigmas`` are skipped (disturbances),
  unless 200 in a row were (then the filter, not the field, is wrong).

Per sample k the kernel (`ahrsref.filters.kernel._run`, compiled with numba) records the state, then
runs the gravity update (gain `_gravity_gain`, with the G-slave rule
`_accel_sigma`; correction `_correct`: Joseph form, injection), the heading
update (`_heading_gain`, with the gate and the re-acquisition; `_correct`) and
the propagation over [t_k, t_k+1] (`_propagate`, with the omega from before the
gravity update, or from after a taken heading update). Its constants are one
`_Constants` tuple built from `EkfParams`. A replay runs at well over 200k
samples/s on one core (benchmarks/ekf.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ahrsref.calibration.model import Calibration, as_calibration
from ahrsref.calibration.streams import prepare_streams
from ahrsref.errors import InputError
from ahrsref.filters.params import EkfParams, check_params, load_params
from ahrsref.geometry import G0_M_S2, matrix_to_quat, triad

__all__ = ["EkfParams", "ReplayResult", "check_params", "load_params", "replay"]


#: Heading innovations rejected in a row after which the next is taken anyway.
MAG_REACQUIRE = 200


class _Constants(NamedTuple):
    """The kernel's constants, from `EkfParams` (see the module docs; SI units, angles in rad)."""

    gyro_noise_rad_s_rthz: float  # N_g
    gyro_bias_rw_rad_s_rts: float  # K_b
    initial_bias_sigma_rad_s: float
    initial_attitude_sigma_rad: float
    sigma_accel_rad: float
    accel_update_every: int
    gslave: bool
    gslave_accel_m_s2: float
    gslave_rate_rad_s: float
    gslave_factor: float
    sigma_mag_rad: float
    mag_update_every: int
    mag_gate_sigmas: float
    cos_declination: float
    sin_declination: float
    g_m_s2: float


@dataclass
class ReplayResult:
    """The replayed filter: attitude (N, 4), 1-sigma of its body-frame error (N, 3) [rad], bias (N, 3)."""

    t_s: np.ndarray
    q_nb_wxyz: np.ndarray
    sigma_rad: np.ndarray
    gyro_bias_rad_s: np.ndarray

    def table(self) -> Any:
        """An attitude table (sigma columns: the error state's sigmas, body axes ~ roll, pitch, yaw)."""
        import pandas as pd

        q, s = self.q_nb_wxyz, self.sigma_rad
        return pd.DataFrame({"t": self.t_s, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                             "sigma_roll": s[:, 0], "sigma_pitch": s[:, 1], "sigma_yaw": s[:, 2]})


def replay(run: Any, params: EkfParams | None = None,
           calibration: Calibration | dict[str, Any] | None = None) -> ReplayResult:
    """Run the EKF over ``run``'s raw IMU and magnetometer data."""
    p = params or EkfParams()
    if run.mag is None:
        raise InputError(f"{run.name}: the EKF needs a magnetometer (mag.parquet) for its heading")
    streams = prepare_streams(run, as_calibration(calibration), use_speed=p.use_speed)
    assert streams.mag_b_ut is not None
    t = streams.t_s
    gyro = np.ascontiguousarray(streams.omega_b_rad_s, dtype=np.float64)
    f_b = np.ascontiguousarray(streams.f_b_m_s2, dtype=np.float64)
    mag, covered, dt = streams.mag_b_ut, streams.mag_covered, streams.dt_s
    if streams.speed is not None:
        speed, speed_rate = streams.speed.speed_m_s, streams.speed.rate_m_s2
    else:
        speed, speed_rate = np.zeros(t.size), np.zeros(t.size)
    bias0 = np.zeros(3)
    if streams.calibration.gyro_bias_rad_s is not None:
        bias0 = np.asarray(streams.calibration.gyro_bias_rad_s, dtype=np.float64)
    decl = p.declination_deg
    if not math.isfinite(decl):
        decl = streams.magnetic.declination_deg
    n0 = max(1, int(np.searchsorted(t, t[0] + p.init_s)))
    att_sigma = p.initial_attitude_sigma_rad
    if covered[:n0].any():
        m0 = mag[:n0][covered[:n0]].mean(axis=0)
    else:
        # no field yet: level from gravity, heading unknown (a wide sigma lets the
        # first heading update set it) rather than a field extrapolated from later
        m0 = np.cross(np.cross(-f_b[:n0].mean(axis=0), [1.0, 0.0, 0.0]), -f_b[:n0].mean(axis=0))
        att_sigma = max(att_sigma, 2.0)
    q0 = matrix_to_quat(triad(-f_b[:n0].mean(axis=0), m0, math.radians(decl)))
    consts = _Constants(
        gyro_noise_rad_s_rthz=float(p.gyro_noise_rad_s_rthz), gyro_bias_rw_rad_s_rts=float(p.gyro_bias_rw_rad_s_rts),
        initial_bias_sigma_rad_s=float(p.initial_bias_sigma_rad_s), initial_attitude_sigma_rad=float(att_sigma),
        sigma_accel_rad=float(p.sigma_accel_rad), accel_update_every=int(p.accel_update_every),
        gslave=bool(p.gslave), gslave_accel_m_s2=float(p.gslave_accel_m_s2),
        gslave_rate_rad_s=float(p.gslave_rate_rad_s), gslave_factor=float(p.gslave_factor),
        sigma_mag_rad=float(p.sigma_mag_rad), mag_update_every=int(p.mag_update_every),
        mag_gate_sigmas=float(p.mag_gate_sigmas), cos_declination=math.cos(math.radians(decl)),
        sin_declination=math.sin(math.radians(decl)), g_m_s2=float(G0_M_S2))
    from ahrsref.filters.kernel import _run  # numba, on the first replay only

    q, b, s = _run(gyro, f_b, np.ascontiguousarray(mag), covered.astype(np.bool_), dt, speed, speed_rate,
                   np.asarray(q0, dtype=np.float64), bias0, consts)
    if not (np.isfinite(q).all() and np.isfinite(s).all()):
        raise InputError(f"{run.name}: the EKF diverged with these parameters (non-finite attitude from sample "
                         f"{int(np.argmax(~np.isfinite(q).all(axis=1)))}); expected sigmas nearer the sensor's")
    return ReplayResult(t_s=t, q_nb_wxyz=q, sigma_rad=s, gyro_bias_rad_s=b)
