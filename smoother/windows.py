"""Window averages at the keyframes: what the gravity and heading factors measure.

For keyframe k the specific force and the field are averaged over centred
windows after rotating every sample into keyframe k's body frame with an
attitude ``frame`` (the gyro's dead reckoning, or a solution once one exists):

    f_k = R_k^T mean_j (R_j f_j),   m_k = R_k^T mean_j (R_j m_j)

over ``half_g`` and ``half_m`` either side. The down direction used to split
the field is the accelerometer's, averaged over the field's own window (a tilt
error d becomes about tan(dip) d of heading); the field's horizontal part is
``m_h = m - (m . d) d``. The gravity sigma grows with the window's mean
| |f| - g |, mean |omega| (the offline G-slave) and the RMS spread of the
nav-frame specific force:

    sigma_g = gravity_sigma_rad + per_m_s2 dev + per_rad_s rate + per_spread spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahrsref.geometry import G0_M_S2, quat_conjugate, quat_rotate, quat_to_matrix
from ahrsref.smoother.params import SmootherParams
from ahrsref.timeseries import window_mean


@dataclass(frozen=True)
class WindowAverages:
    """Per keyframe (K rows).

    Attributes:
        f_b: (K, 3) averaged specific force in the keyframe's body frame [m/s^2]; f_norm: (K,) its norm.
        mag_b: (K, 3) averaged field [uT]; down_b: (K, 3) unit down over the field's window.
        mag_h_b: (K, 3) the field's horizontal part; mag_h_norm: (K,) its norm [uT].
        gravity_sigma_rad: (K,) sigma of the gravity direction [rad].
    """

    f_b: np.ndarray
    f_norm: np.ndarray
    mag_b: np.ndarray
    down_b: np.ndarray
    mag_h_b: np.ndarray
    mag_h_norm: np.ndarray
    gravity_sigma_rad: np.ndarray


def window_averages(t: np.ndarray, t_kf: np.ndarray, frame: tuple[np.ndarray, np.ndarray], f_b: np.ndarray,
                    mag_b: np.ndarray, omega: np.ndarray, half_g: float, half_m: float,
                    params: SmootherParams) -> WindowAverages:
    """The averages of the module docs; ``frame`` = (per-sample (N, 4), per-keyframe (K, 4)) attitudes."""
    q_dr, q_dr_kf = frame
    q_kf_inv = quat_conjugate(q_dr_kf)
    f_n = quat_rotate(q_dr, f_b)
    f_avg_n = window_mean(f_n, t, t_kf, half_g)
    spread = np.sqrt(np.maximum(
        window_mean(np.sum(f_n**2, axis=1)[:, None], t, t_kf, half_g)[:, 0] - np.sum(f_avg_n**2, axis=1), 0.0))
    f_avg_b = quat_rotate(q_kf_inv, f_avg_n)
    m_avg_b = quat_rotate(q_kf_inv, window_mean(quat_rotate(q_dr, mag_b), t, t_kf, half_m))
    dev = window_mean(np.abs(np.linalg.norm(f_b, axis=1) - G0_M_S2)[:, None], t, t_kf, half_g)[:, 0]
    rate = window_mean(np.linalg.norm(omega, axis=1)[:, None], t, t_kf, half_g)[:, 0]
    sig_g = (params.gravity_sigma_rad + params.gravity_sigma_per_m_s2 * dev + params.gravity_sigma_per_rad_s * rate
             + params.gravity_sigma_per_spread * spread)
    f_mwin_b = f_avg_b if half_m == half_g else quat_rotate(q_kf_inv, window_mean(f_n, t, t_kf, half_m))
    d = -f_mwin_b / np.linalg.norm(f_mwin_b, axis=1, keepdims=True)
    m_h = m_avg_b - np.sum(m_avg_b * d, axis=1, keepdims=True) * d
    return WindowAverages(f_b=f_avg_b, f_norm=np.linalg.norm(f_avg_b, axis=1), mag_b=m_avg_b, down_b=d,
                          mag_h_b=m_h, mag_h_norm=np.linalg.norm(m_h, axis=1), gravity_sigma_rad=sig_g)


def window_rotation_mean(t: np.ndarray, t_kf: np.ndarray, frame: tuple[np.ndarray, np.ndarray],
                         half_m: float) -> np.ndarray:
    """(K, 3, 3) A_k = mean_j (R_k^T R_j) over the field's window: how a body-frame
    hard iron enters the averaged field (smoother/factors.py)."""
    q_dr, q_dr_kf = frame
    r_dr = quat_to_matrix(q_dr).reshape(q_dr.shape[0], 9)
    out: np.ndarray = np.einsum("kji,kjl->kil", quat_to_matrix(q_dr_kf),
                                window_mean(r_dr, t, t_kf, half_m).reshape(-1, 3, 3))
    return out
