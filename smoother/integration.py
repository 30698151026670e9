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
