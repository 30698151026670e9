"""Attitude errors and their statistics (DESIGN.md's metrics).

The error is the rotation ``est * ref^-1`` in the nav frame:

* heading: its signed rotation about the vertical, 2 atan2(z, w), wrapped;
* inclination: the remaining tilt, 2 acos sqrt(w^2 + z^2) (unsigned, BROAD);
* total: its full angle, 2 acos |w| (unsigned);
* roll and pitch: differences of the ZYX Euler angles (est - ref), wrapped to
  (-180, 180].

Statistics (``STATS``): mean, mean_abs, std, rms, max_abs, p95_abs, over the
samples where both attitudes are finite (and the run's ``scored`` mask, when
it has one, is true).

Segments: ``rest`` / ``motion`` by the IMU's rest detector
(`ahrsref.calibration.inertial.rest_spans`, and a speed below 0.05 m/s when
the run has aiding/speed: a vehicle cruising straight is not at rest), and
``turn`` / ``straight`` by the reference's yaw rate about the vertical
(above / below 2 deg/s, smoothed over 1 s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ahrsref.geometry import quat_conjugate, quat_multiply, quat_to_euler_zyx, wrap_angle_deg

AXES = ("roll", "pitch", "heading", "inclination", "total")
REST_RATE_DEG_S = 1.0
TURN_RATE_DEG_S = 2.0


def errors_deg(q_est: np.ndarray, q_ref: np.ndarray) -> dict[str, np.ndarray]:
    """Per-sample errors [deg] for each of `AXES` (NaN where either is NaN)."""
    e = quat_multiply(q_est, quat_conjugate(q_ref))
    w, z = e[:, 0], e[:, 3]
    eul_e, eul_r = quat_to_euler_zyx(q_est), quat_to_euler_zyx(q_ref)
    d = wrap_angle_deg(np.degrees(eul_e - eul_r))
    heading = np.degrees(2.0 * np.arctan2(z, w))
    return {
        "roll": d[:, 2],
        "pitch": d[:, 1],
        "heading": wrap_angle_deg(heading),
        "inclination": np.degrees(2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))),
        "total": np.degrees(2.0 * np.arccos(np.clip(np.abs(w), 0.0, 1.0))),
    }


def stats(x: np.ndarray) -> dict[str, float | None]:
    """STATS of DESIGN.md over the finite values (None for all when there are none)."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict.fromkeys(("mean", "mean_abs", "std", "rms", "max_abs", "p95_abs"))
    a = np.abs(x)
    return {"mean": float(x.mean()), "mean_abs": float(a.mean()), "std": float(x.std()),
            "rms": float(math.sqrt(float(np.mean(x * x)))), "max_abs": float(a.max()),
            "p95_abs": float(np.percentile(a, 95))}


def segments(t: np.ndarray, q_ref: np.ndarray, rest: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Boolean masks ``rest``, ``motion`` (from ``rest``, the run's IMU rest detector,
    or else the reference's body rate below 1 deg/s smoothed over 1 s) and
    ``turn``, ``straight`` (the reference's yaw rate about the vertical above /
    below 2 deg/s)."""
    from ahrsref.eval.align import body_rates
    from ahrsref.geometry import quat_rotate

    ok = np.isfinite(q_ref).all(axis=1)
    out = {k: np.zeros(t.size, dtype=bool) for k in ("rest", "motion", "turn", "straight")}
    if ok.sum() < 3:
        return out
    tt, qq = t[ok], q_ref[ok]
    w_b = body_rates(tt, qq)
    w_n = quat_rotate(qq, w_b)
    dt = float(np.median(np.diff(tt)))
    k = max(1, min(round(1.0 / dt), tt.size))
    rate = np.degrees(_moving_mean(np.linalg.norm(w_b, axis=1), k))
    yaw = np.degrees(np.abs(_moving_mean(w_n[:, 2], k)))
    idx = np.flatnonzero(ok)
    still = rest[idx] if rest is not None else rate < REST_RATE_DEG_S
    out["rest"][idx] = still
    out["motion"][idx] = ~still
    out["turn"][idx] = yaw >= TURN_RATE_DEG_S
    out["straight"][idx] = yaw < TURN_RATE_DEG_S
    return out


def _moving_mean(x: np.ndarray, k: int) -> np.ndarray:
    """``np.convolve(x, ones(k) / k, mode="same")`` (zeros beyond the ends) from cumulative sums: O(N), not O(N k)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(x.size) + (k - 1) // 2
    out: np.ndarray = (c[np.minimum(i + 1, x.size)] - c[np.clip(i - k + 1, 0, x.size)]) / k
    return out


def all_stats(err: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
    return {k: stats(err[k][mask]) for k in AXES}
