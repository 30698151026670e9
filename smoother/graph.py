"""Factor families of both models, one function each (GTSAM built-in factors
unless named; keys from `ahrsref.smoother.keys`).

Attitude model:

* `add_bias_prior`, `add_bias_walk`: ``PriorFactorVector(B(0), b0, sigma_b0)``;
  ``BetweenFactorVector(B(i), B(i+1), 0, K_b sqrt(dt))`` (random walk).
* `add_gyro_factors`: ``AHRSFactor(X(k), X(k+1), B(i(k)), pim)``, the
  interval's gyro samples preintegrated with density N^2, plus
  ``gyro_scale_error^2 |omega|^2 dt`` for the scale/misalignment error.
* `add_gravity_factors`: ``MagFactor1(X(k), f_k, |f_k|, (0, 0, -1))``: it
  predicts R_nb^T |f| (0, 0, -1), a 3-D residual that, unlike
  ``AttitudeFactorRot3``'s sin-like one, punishes an upside-down solution;
  sigma ``sigma_g |f_k|``, Huber kernel.
* `add_heading_factors`: the same factor on the horizontal field against
  magnetic north (declination applied), sigma ``mag_sigma_rad |m_h|``, Cauchy.
* `add_mag_state_factors`: hard iron and field as states (smoother/factors.py):
  heading ``R^T n Bh - P (m - A h)`` and vertical ``d . (m - A h) - Bd``, at
  ``mag_state_rate_hz`` with the sigma scaled by sqrt(keyframe rate / that rate).

Navigation model:

* `add_imu_factors`: ``ImuFactor(X(k), V(k), X(k+1), V(k+1), B(i(k)), pim)``, NED, g = 9.80665.
* `add_nav_bias`: ``PriorFactorConstantBias`` and ``BetweenFactorConstantBias`` (the gyro's
  sigma with a vibration step in quadrature, `ahrsref.smoother.vibration`).
* `add_bounded_motion`: ``PoseTranslationPrior3D(X(k), 0, sigma)`` every 1 / ``nav_bounded_rate_hz`` s.
* `add_zupt`: ``PriorFactorVector(V(k), 0, nav_zupt_sigma_m_s)`` at rest.
* `add_depth`: ``PoseTranslationPrior3D(X(k), (0, 0, depth), (1e4, 1e4, sigma_d))``.
* `add_body_velocity`: ``PriorFactorVector(V(k), R_nb v_b, R_nb C_b R_nb^T)`` with
  v_b = (u, 0, 0): speed ahead, zero sideways and down.
* `add_pose_mag_gravity`: ``MagPoseFactorPose3`` for heading and weak gravity.
* DVL and position-fix factors: `ahrsref.smoother.aiding`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from ahrsref.geometry import G0_M_S2
from ahrsref.progress import progress
from ahrsref.smoother import factors
from ahrsref.smoother.integration import preintegrate_rotation
from ahrsref.smoother.keys import FIELD, HARD_IRON, B, V, X
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.windows import WindowAverages
from ahrsref.timeseries import window_mean

ZERO3 = np.zeros(3)
#: Nav-frame direction of the specific force at rest (up in NED).
UP_N = np.array([0.0, 0.0, -1.0])


def north_n(declination_rad: float) -> np.ndarray:
    """Unit magnetic north in NED (declination east of true positive)."""
    return np.array([math.cos(declination_rad), math.sin(declination_rad), 0.0])


@dataclass(frozen=True)
class Kernels:
    """Robust kernels, built once: Huber (gravity, field's vertical) and Cauchy (heading)."""

    huber: Any
    cauchy: Any

    @classmethod
    def of(cls, params: SmootherParams) -> Kernels:
        return cls(huber=gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k),
                   cauchy=gtsam.noiseModel.mEstimator.Cauchy.Create(params.mag_cauchy_k))


def robust_isotropic(kernel: Any, dim: int, sigma: float) -> Any:
    return gtsam.noiseModel.Robust.Create(kernel, gtsam.noiseModel.Isotropic.Sigma(dim, sigma))


def add_bias_prior(graph: Any, bias0: np.ndarray, params: SmootherParams, sigma_rad_s: float | None = None) -> None:
    """The first bias state's prior: sigma ``sigma_rad_s`` (default ``bias_prior_rad_s``)."""
    sigma = params.bias_prior_rad_s if sigma_rad_s is None else sigma_rad_s
    graph.add(gtsam.PriorFactorVector(B(0), bias0, gtsam.noiseModel.Isotropic.Sigma(3, sigma)))


def add_gyro_factors(graph: Any, omega: np.ndarray, dt: np.ndarray, t: np.ndarray, kf: np.ndarray,
                     node: np.ndarray, bias0: np.ndarray, gyro_noise: float, params: SmootherParams) -> None:
    """One ``AHRSFactor`` per keyframe interval (scale error as extra density where it matters),
    built from the interval's preintegration done at once in numpy (`preintegrate_rotation`,
    equal to GTSAM's ``integrateMeasurement`` to 1e-14)."""
    t_kf = t[kf]
    base = gtsam.PreintegratedRotationParams()
    base.setGyroscopeCovariance(np.eye(3) * gyro_noise**2)
    half_kf = 0.5 / params.keyframe_rate_hz
    rate_kf = window_mean(np.linalg.norm(omega, axis=1)[:, None] ** 2, t, t_kf + half_kf, half_kf)[:, 0]
    # over an interval dt a scale error k gives k |omega| dt of angle: density^2 k^2 |omega|^2 dt
    extra = params.gyro_scale_error**2 * rate_kf[:-1] * np.diff(t_kf)
    density2 = gyro_noise**2 + np.where(extra > 1e-3 * gyro_noise**2, extra, 0.0)
    total, d_r, d_b, cov = preintegrate_rotation(omega, dt, kf, bias0)
    cov *= density2[:, None, None]
    for k in progress(range(kf.size - 1), "smooth: build", total=kf.size - 1, unit="kf"):
        pim = gtsam.PreintegratedAhrsMeasurements(base, bias0, float(total[k]), gtsam.Rot3(d_r[k]), d_b[k], cov[k])
        graph.add(gtsam.AHRSFactor(X(k), X(k + 1), B(int(node[k])), pim))


def add_bias_walk(graph: Any, t_node: np.ndarray, params: SmootherParams) -> None:
    """Random walk between consecutive bias states: sigma K_b sqrt(dt)."""
    for i in range(t_node.size - 1):
        dti = float(t_node[i + 1] - t_node[i])
        graph.add(gtsam.BetweenFactorVector(
            B(i), B(i + 1), ZERO3,
            gtsam.noiseModel.Isotropic.Sigma(3, max(params.bias_rw_rad_s_rts * math.sqrt(dti), 1e-12))))


def add_gravity_factors(graph: Any, win: WindowAverages, kernels: Kernels) -> None:
    """``MagFactor1`` on the averaged specific force against up, Huber, sigma_g |f|."""
    up = gtsam.Unit3(UP_N)
    for k in range(win.f_b.shape[0]):
        f_norm = float(win.f_norm[k])
        graph.add(gtsam.MagFactor1(X(k), win.f_b[k], f_norm, up, ZERO3,
                                   robust_isotropic(kernels.huber, 3, float(win.gravity_sigma_rad[k] * f_norm))))


def heading_keyframes(win: WindowAverages, mag_covered_kf: np.ndarray) -> np.ndarray:
    """Keyframes with a heading factor: a horizontal field, and a field sample near."""
    use: np.ndarray = (win.mag_h_norm > 1e-6) & mag_covered_kf
    return use


def add_heading_factors(graph: Any, win: WindowAverages, use: np.ndarray, declination_rad: float,
                        kernels: Kernels, params: SmootherParams) -> None:
    """``MagFactor1`` on the horizontal field against magnetic north, Cauchy, sigma_m |m_h|."""
    north = gtsam.Unit3(north_n(declination_rad))
    for k in np.flatnonzero(use).tolist():
        m_h_norm = float(win.mag_h_norm[k])
        graph.add(gtsam.MagFactor1(X(k), win.mag_h_b[k], m_h_norm, north, ZERO3,
                                   robust_isotropic(kernels.cauchy, 3, params.mag_sigma_rad * m_h_norm)))


def add_mag_state_factors(graph: Any, win: WindowAverages, use: np.ndarray, a_win: np.ndarray,
                          declination_rad: float, hard_iron_prior_ut: float, kernels: Kernels,
                          params: SmootherParams) -> np.ndarray:
    """Heading and vertical factors on (X(k), `HARD_IRON`, `FIELD`), their priors; returns the initial field (2,)."""
    every = max(1, round(params.keyframe_rate_hz / params.mag_state_rate_hz))
    scale = math.sqrt(every)
    north = north_n(declination_rad)
    vert_model = robust_isotropic(gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k), 1,
                                  params.mag_vertical_sigma_ut * scale)
    for k in np.flatnonzero(use)[::every].tolist():
        heading_model = robust_isotropic(kernels.cauchy, 3, params.mag_sigma_rad * float(win.mag_h_norm[k]) * scale)
        graph.add(factors.heading_factor(X(k), HARD_IRON, FIELD, win.mag_b[k], a_win[k], win.down_b[k], north,
                                         heading_model))
        graph.add(factors.vertical_factor(HARD_IRON, FIELD, win.mag_b[k], a_win[k], win.down_b[k], vert_model))
    graph.add(gtsam.PriorFactorVector(HARD_IRON, ZERO3, gtsam.noiseModel.Isotropic.Sigma(3, hard_iron_prior_ut)))
    field0 = np.array([np.median(win.mag_h_norm[use]) if use.any() else 1.0,
                       np.median(np.sum(win.mag_b * win.down_b, axis=1)[use]) if use.any() else 0.0])
    graph.add(gtsam.PriorFactorVector(FIELD, field0, gtsam.noiseModel.Isotropic.Sigma(2, 1e3)))
    return field0


# --------------------------------------------------------------------------- navigation model


def add_imu_factors(graph: Any, f_int: np.ndarray, omega: np.ndarray, dt: np.ndarray, kf: np.ndarray,
                    node: np.ndarray, bias_hat: Any, gyro_noise: float, params: SmootherParams) -> None:
    """One ``ImuFactor`` per keyframe interval (NED, g = 9.80665)."""
    pre = gtsam.PreintegrationParams.MakeSharedD(G0_M_S2)
    pre.setGyroscopeCovariance(np.eye(3) * gyro_noise**2)
    pre.setAccelerometerCovariance(np.eye(3) * params.nav_accel_noise_m_s2_rthz**2)
    pre.setIntegrationCovariance(np.eye(3) * params.nav_integration_sigma_m_s**2)
    for k in progress(range(kf.size - 1), "smooth: nav build", total=kf.size - 1, unit="kf"):
        pim = gtsam.PreintegratedImuMeasurements(pre, bias_hat)
        for j in range(kf[k], kf[k + 1]):
            pim.integrateMeasurement(f_int[j], omega[j], float(dt[j]))
        graph.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(int(node[k])), pim))


def add_nav_bias(graph: Any, bias_hat: Any, t_node: np.ndarray, params: SmootherParams,
                 gyro_prior_rad_s: float | None = None, gyro_step_rad_s: np.ndarray | None = None) -> None:
    """Prior on B(0) (accelerometer, gyro: ``gyro_prior_rad_s``, default ``bias_prior_rad_s``)
    and the random walk between bias states; ``gyro_step_rad_s`` (M - 1,): a gyro step sigma
    added in quadrature between states i and i + 1."""
    gyro_sigma = params.bias_prior_rad_s if gyro_prior_rad_s is None else gyro_prior_rad_s
    graph.add(gtsam.PriorFactorConstantBias(
        B(0), bias_hat, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[[params.nav_accel_bias_prior_m_s2] * 3, [gyro_sigma] * 3])))
    for i in range(t_node.size - 1):
        s = math.sqrt(float(t_node[i + 1] - t_node[i]))
        step = 0.0 if gyro_step_rad_s is None else float(gyro_step_rad_s[i])
        gyro = math.hypot(params.nav_gyro_bias_rw_rad_s_rts * s, step)
        graph.add(gtsam.BetweenFactorConstantBias(
            B(i), B(i + 1), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
                np.r_[[params.nav_accel_bias_rw_m_s2_rts * s] * 3, [gyro] * 3])))


def add_position_origin(graph: Any, p0_n: np.ndarray, sigma_m: np.ndarray | None = None) -> None:
    """The first position pinned (the gauge): sigma 1 mm per axis, or ``sigma_m`` (3,)."""
    sig = np.full(3, 1e-3) if sigma_m is None else np.asarray(sigma_m, dtype=np.float64)
    graph.add(gtsam.PoseTranslationPrior3D(X(0), p0_n, gtsam.noiseModel.Diagonal.Sigmas(sig)))


def add_bounded_motion(graph: Any, n_kf: int, params: SmootherParams) -> None:
    """Hand-held or lab data: the position stays near the start (weak, rotation free)."""
    every = max(1, round(params.keyframe_rate_hz / params.nav_bounded_rate_hz))
    bound = gtsam.noiseModel.Isotropic.Sigma(3, params.nav_bounded_position_m)
    for k in range(0, n_kf, every):
        graph.add(gtsam.PoseTranslationPrior3D(X(k), ZERO3, bound))


def add_zupt(graph: Any, still: np.ndarray, params: SmootherParams) -> None:
    """Zero velocity at the keyframes at rest."""
    zupt = gtsam.noiseModel.Isotropic.Sigma(3, params.nav_zupt_sigma_m_s)
    for k in np.flatnonzero(still).tolist():
        graph.add(gtsam.PriorFactorVector(V(k), ZERO3, zupt))


def add_depth(graph: Any, depth_m: np.ndarray, every: int, params: SmootherParams) -> None:
    """aiding/depth as the NED z, x and y loose."""
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e4, 1e4, params.nav_depth_sigma_m]))
    for k in range(0, depth_m.size, every):
        graph.add(gtsam.PoseTranslationPrior3D(X(k), np.array([0.0, 0.0, depth_m[k]]), model))


def add_body_velocity(graph: Any, speed_m_s: np.ndarray, keys: np.ndarray, r_nb: np.ndarray,
                      params: SmootherParams) -> None:
    """The body-frame velocity (u, 0, 0) as nav-frame priors rotated by ``r_nb`` (K, 3, 3).

    A linearisation in the attitude (its error, ~0.1 deg, moves them by mm/s).
    """
    sig_b = np.array([params.nav_speed_sigma_m_s, params.nav_lateral_sigma_m_s, params.nav_vertical_sigma_m_s])
    cov_b = np.diag(sig_b**2)
    for k in keys.tolist():
        v_b = np.array([speed_m_s[k], 0.0, 0.0])
        graph.add(gtsam.PriorFactorVector(V(k), r_nb[k] @ v_b, gtsam.noiseModel.Gaussian.Covariance(
            r_nb[k] @ cov_b @ r_nb[k].T)))


def add_pose_mag_gravity(graph: Any, win: WindowAverages, use: np.ndarray, declination_rad: float,
                         kernels: Kernels, params: SmootherParams,
                         heading_index: list[tuple[int, float]] | None = None) -> None:
    """``MagPoseFactorPose3`` (sign-aware, as `add_heading_factors` and `add_gravity_factors`) per keyframe;
    (position in ``graph``, horizontal field [uT]) of each heading factor appended to ``heading_index``."""
    north = north_n(declination_rad)
    for k in range(win.f_b.shape[0]):
        if use[k]:
            m_h_norm = float(win.mag_h_norm[k])
            if heading_index is not None:
                heading_index.append((int(graph.size()), m_h_norm))
            graph.add(gtsam.MagPoseFactorPose3(X(k), win.mag_h_b[k], m_h_norm, north, ZERO3,
                                               robust_isotropic(kernels.cauchy, 3, params.mag_sigma_rad * m_h_norm)))
        f_norm = float(win.f_norm[k])
        graph.add(gtsam.MagPoseFactorPose3(X(k), win.f_b[k], f_norm, UP_N, ZERO3,
                                           robust_isotropic(kernels.huber, 3, params.nav_gravity_sigma_rad * f_norm)))
