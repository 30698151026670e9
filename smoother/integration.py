"""Gyro integration on keyframe intervals: segment rotations, dead reckoning, dense attitude.

All pure numpy (body -> nav quaternions, scalar first). Keyframes ``kf`` (K,)
are sample indices; interval k runs from sample kf[k] to kf[k+1].
"""

from __future__ import annotations

import numpy as np

from ahrsref.geometry import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_running_product,
    quat_to_rotvec,
)


def keyframe_owner(kf: np.ndarray, n: int, last: int | None = None) -> np.ndarray:
    """(N,) the keyframe interval each sample belongs to, at most ``last`` (default K - 1)."""
    cap = kf.size - 1 if last is None else last
    return np.minimum(np.searchsorted(kf, np.arange(n), side="right") - 1, cap)


def segment_rotations(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gyro-integrated rotations inside keyframe intervals.

    Returns (N, 4): per sample j, keyframe k(j)'s body -> sample j's body; and
    (K - 1, 4): each whole interval, keyframe k -> keyframe k + 1.
    Vectorised over intervals: the loop runs over the position inside an
    interval (a few tens of steps), not over samples.
    """
    n = omega.shape[0]
    out = np.empty((n, 4))
    out[:] = (1.0, 0.0, 0.0, 0.0)
    starts = kf[:-1]
    lengths = np.diff(kf)
    dq = quat_from_rotvec(omega * dt[:, None])  # sample j -> j+1 step
    cur = np.tile([1.0, 0.0, 0.0, 0.0], (starts.size, 1))
    for m in range(1, int(lengths.max())):
        live = lengths > m
        idx = starts[live] + m
        cur[live] = quat_multiply(cur[live], dq[idx - 1])
        out[idx] = cur[live]
    last = kf[1:] - 1
    return out, quat_multiply(out[last], dq[last])


def dead_reckoning(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray,
                   bias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gyro (less ``bias``) integrated from the first sample: (N, 4) per sample, (K, 4) per keyframe."""
    seg, whole = segment_rotations(omega - bias, dt, kf)
    q_kf = quat_running_product(whole)
    q_all = quat_multiply(q_kf[keyframe_owner(kf, omega.shape[0])], seg)
    return quat_normalize(q_all), q_kf


def dense_attitude(q_kf: np.ndarray, omega: np.ndarray, dt: np.ndarray, kf: np.ndarray, t: np.ndarray,
                   bias_kf: np.ndarray) -> np.ndarray:
    """Attitude (N, 4) at every sample: the bias-corrected gyro integrated forward
    from each keyframe, its mismatch at the next keyframe spread linearly."""
    owner = keyframe_owner(kf, omega.shape[0], kf.size - 2)
    seg, whole = segment_rotations(omega - bias_kf[owner], dt, kf)
    q_fwd = quat_multiply(q_kf[owner], seg)
    q_end = quat_multiply(q_kf[:-1], whole)
    mismatch = quat_to_rotvec(quat_multiply(quat_conjugate(q_end), q_kf[1:]))
    t_kf = t[kf]
    frac = (t - t_kf[owner]) / (t_kf[owner + 1] - t_kf[owner])
    q_out = quat_normalize(quat_multiply(q_fwd, quat_from_rotvec(mismatch[owner] * frac[:, None])))
    q_out[kf] = q_kf
    return q_out


def so3_exp_and_right_jacobian(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3, 3) Exp(theta) and its right Jacobian Jr(theta) for rotation vectors (M, 3):

        Exp = I + sin(a)/a K + (1 - cos a)/a^2 K^2,   Jr = I - (1 - cos a)/a^2 K + (a - sin a)/a^3 K^2,

    K = [theta]x, a = |theta|; below a = 1e-4 their Taylor series to second order (GTSAM's
    ``Rot3::Expmap`` and ``SO3::ExpmapDerivative``, which the preintegrated factors use)."""
    a2 = np.einsum("mi,mi->m", theta, theta)
    a = np.sqrt(a2)
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    sin_a, cos_a = np.sin(safe), np.cos(safe)
    c1 = np.where(small, 1.0 - a2 / 6.0, sin_a / safe)
    c2 = np.where(small, 0.5 - a2 / 24.0, (1.0 - cos_a) / safe**2)
    c3 = np.where(small, 1.0 / 6.0 - a2 / 120.0, (safe - sin_a) / safe**3)
    k = np.zeros((theta.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -theta[:, 2], theta[:, 1], -theta[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = theta[:, 2], -theta[:, 1], theta[:, 0]
    k2 = k @ k
    eye = np.eye(3)
    exp = eye + c1[:, None, None] * k + c2[:, None, None] * k2
    jr = eye - c2[:, None, None] * k + c3[:, None, None] * k2
    return exp, jr


def preintegrate_rotation(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray,
                          bias: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """GTSAM's ``PreintegratedAhrsMeasurements.integrateMeasurement`` over every keyframe
    interval at once (sample j of interval k: increment E_j = Exp((omega_j - bias) dt_j)):

        dR <- dR E_j,   D <- E_j^T D - Jr((omega_j - bias) dt_j) dt_j,   P <- E_j^T P E_j + dt_j I,

    starting from I, 0, 0. Returns (K - 1,) the interval lengths [s] and (K - 1, 3, 3) each of
    dR, D = d(dR)/d(bias) and P, the covariance for a unit gyro density: GTSAM's is the density
    squared times P (its noise term is isotropic). The loop runs over the position inside an
    interval, vectorised over intervals. P is not propagated: E_j^T (c I) E_j = c I for a
    rotation E_j, so P is the interval's length times I (what GTSAM's recursion gives, to rounding).
    """
    starts, lengths = kf[:-1], np.diff(kf)
    m_int = starts.size
    exp, jr = so3_exp_and_right_jacobian((omega - bias) * dt[:, None])
    d_r = np.tile(np.eye(3), (m_int, 1, 1))
    d_b = np.zeros((m_int, 3, 3))
    total = np.zeros(m_int)
    for m in range(int(lengths.max()) if m_int else 0):
        live = np.flatnonzero(lengths > m)
        j = starts[live] + m
        e_j = exp[j]
        d_r[live] = d_r[live] @ e_j
        d_b[live] = np.swapaxes(e_j, 1, 2) @ d_b[live] - jr[j] * dt[j, None, None]
        total[live] += dt[j]
    cov = total[:, None, None] * np.eye(3)
    return total, d_r, d_b, cov
