"""Relative heading: a run without a magnetometer (6-axis), its heading carried by the gyro.

Without a field nothing in either model sees the heading: the gravity factors,
the gyro factors, the bias walk (and in the navigation model the IMU factors,
the bounded-motion, zero-velocity and depth priors) are all unchanged by one
rotation of the whole trajectory about the nav z axis. That gauge is fixed by
a prior on the first keyframe's yaw only:

* ``PriorFactorRot3(X(0), R0, model)`` (``PriorFactorPose3`` in the
  navigation model, its translation left free), whose sqrt information is
  ``diag(1/s, 1/s, 1/sigma_yaw) @ R0``. GTSAM perturbs a rotation on the
  right, R0 Exp(xi), so a body-frame tangent xi turns the nav frame by R0 xi
  and the rotation about the nav vertical is ``e_z . R0 xi = (R0^T e_z) . xi``:
  tight (``sigma_yaw``) about it, loose (``LOOSE_SIGMA_RAD``) about the two
  horizontal axes, which only gravity decides.
* R0: the level attitude from gravity (TRIAD of the window-averaged specific
  force with the body x axis as a pseudo-field) with heading 0 at the first
  keyframe; the initial values follow the gyro from there, their tilt pulled
  toward gravity by the same complementary filter as with a field (the
  pseudo-field of each keyframe is the gyro's own north, so the pull leaves
  the gyro's heading alone).
* ``sigma_yaw``: `GAUGE_SIGMA_RAD` (near zero) for the first window of a part,
  so that the marginal sigma_yaw grows from zero with the gyro's noise and
  bias uncertainty: it is the uncertainty of the heading relative to the start.
* the first bias state's prior: the starting rest's (or, once the heading
  is handed over, the previous window's) evidence instead of the weak
  default (`bias_prior_sigma`): the vertical bias, which the heading would
  otherwise pin, is integrated into it. A rest counts only while its vertical
  rate is constant (`ahrsref.smoother.setup.steady_rest`): fms's slow 30 deg
  turns pass the std-only detector, and each 80 s window's "rest" mean held
  its turn (+-1300 deg/h: 12.5 deg yaw RMS in windows).

Long runs are solved in overlapping windows (`ahrsref.smoother.parts`), each
with its own free heading. The heading is handed over (`HeadingStart`): the
next window's first keyframe gets the prior above with the previous window's
solution there as R0 and its sigma_yaw, and its initial values start from that
heading; so the heading stays continuous across windows and its sigma keeps
growing over the part. After a time-stamp gap each part starts a new relative
heading (nothing carries it over missing data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from ahrsref.geometry import matrix_to_quat, quat_conjugate, quat_multiply, quat_rotate, quat_to_matrix, triad

#: Yaw sigma of the gauge prior at the first keyframe of a part [rad] (near zero,
#: not zero: a zero-sigma model has no information form).
GAUGE_SIGMA_RAD = 1e-5
#: Sigma about the horizontal axes [rad]: far weaker than any gravity factor.
LOOSE_SIGMA_RAD = 10.0
#: Translation sigma of the Pose3 form [m] (the position has its own gauge).
LOOSE_POSITION_M = 1e4

HEADING_MAGNETIC = "magnetic"
HEADING_RELATIVE = "relative"


@dataclass(frozen=True)
class HeadingStart:
    """The heading a window starts from: the previous window's solution at its first sample.

    Attributes:
        q_nb_wxyz: (4,) attitude body -> NED there.
        sigma_yaw_rad: its 1-sigma yaw [rad].
        bias_sigma_rad_s: the largest 1-sigma of its gyro bias [rad/s] (the next window's bias prior).
    """

    q_nb_wxyz: np.ndarray
    sigma_yaw_rad: float
    bias_sigma_rad_s: float = float("inf")


def bias_prior_sigma(prior_rad_s: float, source: str, rest_s: float, gyro_noise_rad_s_rthz: float,
                     start: HeadingStart | None) -> float:
    """Sigma of the first bias state's prior with a relative heading [rad/s].

    Without a field only gravity sees the gyro bias, and only its components
    off the vertical: the weak default prior (``bias_prior_rad_s``) let the
    vertical bias wander to fit accelerations (BROAD trial 21: +4500 deg/h,
    0.23 deg of inclination off the 9-axis solution). The data do say more:
    a bias taken from the starting rest is that rest's gyro mean, known to
    the graph's density / sqrt(rest duration); one handed over from the
    previous window is known to that window's sigma. The smaller of that and
    the parameter is used.
    """
    if source == "rest" and rest_s > 0:
        return min(prior_rad_s, gyro_noise_rad_s_rthz / math.sqrt(rest_s))
    if source == "previous window" and start is not None and math.isfinite(start.bias_sigma_rad_s):
        return min(prior_rad_s, max(start.bias_sigma_rad_s, 1e-9))
    return prior_rad_s


def yaw_sqrt_information(r_nb: np.ndarray, sigma_yaw_rad: float) -> np.ndarray:
    """(3, 3) sqrt information of a rotation prior at ``r_nb``: tight about nav z only."""
    w = np.array([1.0 / LOOSE_SIGMA_RAD, 1.0 / LOOSE_SIGMA_RAD, 1.0 / max(sigma_yaw_rad, GAUGE_SIGMA_RAD)])
    out: np.ndarray = w[:, None] * r_nb
    return out


def yaw_prior_rot3(key: int, r_nb: np.ndarray, sigma_yaw_rad: float) -> Any:
    """``PriorFactorRot3`` fixing the yaw of ``key`` at that of ``r_nb`` (see the module docs)."""
    model = gtsam.noiseModel.Gaussian.SqrtInformation(yaw_sqrt_information(r_nb, sigma_yaw_rad))
    return gtsam.PriorFactorRot3(key, gtsam.Rot3(r_nb), model)


def yaw_prior_pose3(key: int, pose: Any, sigma_yaw_rad: float) -> Any:
    """``PriorFactorPose3``: the yaw of ``pose`` fixed, its tilt and position loose (tangent: rotation first)."""
    info = np.zeros((6, 6))
    info[:3, :3] = yaw_sqrt_information(pose.rotation().matrix(), sigma_yaw_rad)
    info[3:, 3:] = np.eye(3) / LOOSE_POSITION_M
    return gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Gaussian.SqrtInformation(info))


def gyro_level_attitudes(down_b: np.ndarray, q_gyro_kf: np.ndarray, start: HeadingStart | None) -> np.ndarray:
    """(K, 4) TRIAD at each keyframe of the averaged down direction ``down_b`` (K, 3) and, as the
    field, the gyro's north: ``q_gyro_kf`` (K, 4) is the gyro's dead reckoning relative to the
    first keyframe, started at ``start`` (without one: level from gravity, heading 0)."""
    q0 = matrix_to_quat(gauge_rotation(down_b[0], start)[0])
    q_kf = quat_multiply(q0, q_gyro_kf)
    north_b = quat_rotate(quat_conjugate(q_kf), np.array([1.0, 0.0, 0.0]))  # the gyro's nav north in each body
    out: np.ndarray = matrix_to_quat(triad(down_b, north_b, 0.0))
    return out


def gauge_rotation(down_b0: np.ndarray, start: HeadingStart | None) -> tuple[np.ndarray, float]:
    """(R0 (3, 3), sigma_yaw [rad]) of the yaw prior at the first keyframe, whose averaged down
    direction is ``down_b0`` (3,): level from gravity with heading 0, or ``start``'s."""
    if start is not None:
        return quat_to_matrix(start.q_nb_wxyz), float(start.sigma_yaw_rad)
    return triad(down_b0, np.array([1.0, 0.0, 0.0]), 0.0), GAUGE_SIGMA_RAD
