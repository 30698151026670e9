"""Factors of ahrsref's own (GTSAM ``CustomFactor``), with analytic Jacobians.

The GTSAM wheel has no magnetometer factor with the hard iron or the field as
variables (``MagFactor2``/``MagFactor3`` are not exposed), so these two carry
them. Each has a pure-NumPy ``*_error`` function (residual and Jacobians) that
the factor wraps and that tests/smoother/test_factors.py checks against numerical
derivatives. Jacobians follow GTSAM's conventions: ``Rot3`` perturbed on the
right (R Exp(delta)), vectors additively.

Keyframe k of the attitude model averages the field over a window in the
dead-reckoned frame: m_k = mean_j (R_k^T R_j m_j). A body-frame hard iron h
enters it as A_k h with A_k = mean_j (R_k^T R_j) (close to I for a short
window), so the factors use m_k - A_k h.

* Heading: ``e = R_k^T n Bh - P_k (m_k - A_k h)`` (3-D), where n is the
  unit magnetic north in NED, Bh the horizontal field, and P_k = I - d_k d_k^T
  projects out the accelerometer's down d_k. Like ``MagFactor1`` on the
  projected field it bears on heading; unlike it, the hard iron and the
  horizontal field are variables.
* Vertical: ``e = d_k . (m_k - A_k h) - Bd`` (1-D): the field's down component,
  which does not involve the rotation at all, so magnetometer errors cannot
  reach roll and pitch through it (GTSAM_NOTES pitfall 2). With the tilt
  varying it makes the hard iron's z observable; with level motion only the
  sum d.h + Bd is, and the hard-iron prior decides.

The field variable is F = (Bh, Bd) [uT]; the dip is atan2(Bd, Bh).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def heading_error(r_nb: np.ndarray, h: np.ndarray, f: np.ndarray, m: np.ndarray, a: np.ndarray,
                  d: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residual (3,) and its Jacobians wrt R (3, 3), h (3, 3) and F (3, 2)."""
    p = np.eye(3) - np.outer(d, d)
    u = r_nb.T @ north
    e = u * f[0] - p @ (m - a @ h)
    h_f = np.zeros((3, 2))
    h_f[:, 0] = u
    return e, _skew(u * f[0]), p @ a, h_f


def vertical_error(h: np.ndarray, f: np.ndarray, m: np.ndarray, a: np.ndarray,
                   d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual (1,) and its Jacobians wrt h (1, 3) and F (1, 2)."""
    e = np.array([d @ (m - a @ h) - f[1]])
    return e, -(d @ a).reshape(1, 3), np.array([[0.0, -1.0]])


def heading_factor(key_r: int, key_h: int, key_f: int, m: np.ndarray, a: np.ndarray, d: np.ndarray,
                   north: np.ndarray, model: Any) -> Any:
    """``CustomFactor`` on (Rot3, hard iron, field) for one keyframe's window."""
    import gtsam

    m, a, d, north = (np.array(x, dtype=np.float64) for x in (m, a, d, north))

    def error(this: Any, values: Any, jacobians: Any) -> np.ndarray:
        keys = this.keys()
        e, j_r, j_h, j_f = heading_error(values.atRot3(keys[0]).matrix(), values.atVector(keys[1]),
                                         values.atVector(keys[2]), m, a, d, north)
        if jacobians is not None:  # assigned item by item, exact shapes (GTSAM_NOTES pitfall 4)
            jacobians[0] = j_r
            jacobians[1] = j_h
            jacobians[2] = j_f
        return e

    return gtsam.CustomFactor(model, [key_r, key_h, key_f], error)


def vertical_factor(key_h: int, key_f: int, m: np.ndarray, a: np.ndarray, d: np.ndarray, model: Any) -> Any:
    """``CustomFactor`` on (hard iron, field) for one keyframe's window."""
    import gtsam

    m, a, d = (np.array(x, dtype=np.float64) for x in (m, a, d))

    def error(this: Any, values: Any, jacobians: Any) -> np.ndarray:
        keys = this.keys()
        e, j_h, j_f = vertical_error(values.atVector(keys[0]), values.atVector(keys[1]), m, a, d)
        if jacobians is not None:
            jacobians[0] = j_h
            jacobians[1] = j_f
        return e

    return gtsam.CustomFactor(model, [key_h, key_f], error)
