"""Navigation-model smoother: preintegrated accelerometer and gyro, so that
translational acceleration is explained by motion instead of being read as tilt.

A second stage after the attitude model (`ahrsref.smoother.attitude`), whose
solution gives the initial rotations and gyro bias. Graph (built-in factors only):

* ``X(k)``: ``Pose3`` (R_nb, p_n) and ``V(k)``: velocity in NED, at the
  attitude model's keyframes; ``B(i)``: ``imuBias.ConstantBias``
  (accelerometer, gyro), one per ``bias_interval_s``.
* ``ImuFactor(X(k), V(k), X(k+1), V(k+1), B(i(k)), pim)`` over the interval's
  samples (NED, g = 9.80665). The gyro follows the run's ``gyro_sample_covers``;
  the accelerometer, instantaneous, is taken as the mean of the interval's two
  end samples (trapezoid).
* bias random walk (``BetweenFactorConstantBias``), a prior on ``B(0)``.
* zero velocity (``PriorFactorVector`` on ``V(k)``) where the rest detector
  fires (with a speed source, only where the speed is near zero: a vehicle
  cruising straight passes the rest test); the first position pinned (gauge,
  at the first depth when there is one).
* hand-held and lab runs (no speed source): a weak bounded-motion prior on the
  position (``PoseTranslationPrior3D``, every 1 / ``nav_bounded_rate_hz`` s,
  rotation free).
* vehicles (a speed source): the body-frame velocity (speed ahead, zero
  sideways and down, ``nav_*_sigma_m_s``) as nav-frame velocity priors rotated
  by the attitude (built-in ``PriorFactorVector`` with a full covariance,
  linearised at the attitude model's solution and renewed once from the
  navigation solution), and aiding/depth as the NED z
  (``PoseTranslationPrior3D`` with loose x, y), every 1 / ``nav_aiding_rate_hz`` s.
  The weak gravity factors then use the specific force less the centripetal
  term, as the attitude model does (without it a steady fms turn tilted roll
  by 0.28 deg).
* heading and weak gravity factors: ``MagPoseFactorPose3`` (the Pose3 form of
  ``MagFactor1``: sign-aware) on the same window averages as the attitude model.

Measured on BROAD's 14 trials (benchmarks/broad.py): a bounded-motion prior
at every 10 Hz keyframe, or a velocity prior, over-constrains the graph (real
hand speeds are 1-3 m/s) and bends the tilt; at 1 Hz on the position only it helps.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ahrsref.datasets.run import Run
from ahrsref.geometry import G0_M_S2, matrix_to_quat, quat_conjugate, quat_rotate, quat_to_matrix
from ahrsref.progress import progress
from ahrsref.smoother import attitude as att
from ahrsref.smoother.params import SmootherParams


def choose_model(run: Run, requested: str) -> str:
    """``attitude`` or ``nav`` for ``requested`` = attitude | nav | auto.

    auto: ``nav`` unless the run has a forward-speed source (aiding/speed or
    meta.nominal_speed_m_s). With one, the attitude model removes the vehicle's
    accelerations from the specific force by the speed correction, and the
    navigation model (body-frame velocity and depth instead of the
    bounded-motion prior) does no better for 3-5 x the time. Measured on
    simulated runs with the true calibration, roll / pitch / heading RMS [deg],
    attitude vs nav: mission 900 s 0.066/0.099/0.134 vs 0.040/0.098/0.111,
    kinematic 0.020/0.062/0.101 vs 0.013/0.060/0.081, fms I
    0.042/0.047/0.048 vs 0.062/0.047/0.039. Without a speed source (hand-held
    or lab data) the navigation model lowered BROAD's inclination (0.56 -> 0.52 deg).
    """
    if requested in ("attitude", "nav"):
        return requested
    nominal = run.meta.get("nominal_speed_m_s")
    has_speed = "speed" in run.aiding or (isinstance(nominal, int | float) and nominal > 0)
    return "attitude" if has_speed else "nav"


def _depth(run: Run, t: np.ndarray) -> np.ndarray | None:
    """aiding/depth [m, positive down] at ``t`` (None without it)."""
    if "depth" not in run.aiding or len(run.aiding["depth"]) < 2:
        return None
    d = run.aiding["depth"]
    return np.interp(t, d["t"].to_numpy(), d["depth_m"].to_numpy())


def _rest_keyframes(t: np.ndarray, omega: np.ndarray, f_b: np.ndarray, t_kf: np.ndarray,
                    bias_kf: np.ndarray, params: SmootherParams) -> np.ndarray:
    """Per keyframe: at rest over the centred ``rest_window_s``."""
    half = params.rest_window_s / 2
    og, og2 = att._window_mean(omega, t, t_kf, half), att._window_mean(omega**2, t, t_kf, half)
    fa, fa2 = att._window_mean(f_b, t, t_kf, half), att._window_mean(f_b**2, t, t_kf, half)
    sd_g = np.sqrt(np.maximum(og2 - og**2, 0.0)).max(axis=1)
    sd_a = np.sqrt(np.maximum(fa2 - fa**2, 0.0)).max(axis=1)
    rate = np.linalg.norm(og - bias_kf, axis=1)
    dev = np.abs(np.linalg.norm(fa, axis=1) - G0_M_S2)
    still: np.ndarray = ((sd_g < params.rest_gyro_std_rad_s) & (sd_a < params.rest_accel_std_m_s2)
                         & (rate < params.rest_rate_rad_s) & (dev < params.rest_gravity_dev_m_s2))
    return still


def _nav_part(run: Run, params: SmootherParams, calibration: dict[str, Any] | None,
              bias_start: np.ndarray | None) -> att.SmootherResult:
    """Attitude model, then the navigation model from its solution, on one part."""
    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    first = att._smooth_part(run, params, calibration, bias_start)
    assert run.mag is not None
    t = run.t_s
    n = t.size
    omega = att.interval_gyro(run)
    f_b = run.f_b_m_s2
    f_int = 0.5 * (f_b + np.vstack([f_b[1:], f_b[-1:]]))  # trapezoid over [t_k, t_k+1]
    mag, mag_covered = att.calibrated_mag(run, calibration)
    if np.isfinite(first.hard_iron_ut).all():
        mag = mag - first.hard_iron_ut  # the attitude model's estimate of the residual
    decl = math.radians(float((run.meta.get("magnetic") or {}).get("declination_deg", 0.0)))
    dt = att.sample_intervals(t)
    kf = np.searchsorted(t, first.keyframe_t_s)
    t_kf = t[kf]
    n_kf = kf.size
    node, n_nodes, t_node = att.bias_nodes(t_kf, params.bias_interval_s)
    bias_g_kf = first.gyro_bias_rad_s[kf]
    zero3 = np.zeros(3)

    pre = gtsam.PreintegrationParams.MakeSharedD(G0_M_S2)
    pre.setGyroscopeCovariance(np.eye(3) * first.gyro_noise_rad_s_rthz**2)
    pre.setAccelerometerCovariance(np.eye(3) * params.nav_accel_noise_m_s2_rthz**2)
    pre.setIntegrationCovariance(np.eye(3) * params.nav_integration_sigma_m_s**2)
    bias_hat = gtsam.imuBias.ConstantBias(zero3, bias_g_kf[0])
    graph = gtsam.NonlinearFactorGraph()
    for k in progress(range(n_kf - 1), "smooth: nav build", total=n_kf - 1, unit="kf"):
        pim = gtsam.PreintegratedImuMeasurements(pre, bias_hat)
        for j in range(kf[k], kf[k + 1]):
            pim.integrateMeasurement(f_int[j], omega[j], float(dt[j]))
        graph.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(int(node[k])), pim))
    graph.add(gtsam.PriorFactorConstantBias(
        B(0), bias_hat, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[[params.nav_accel_bias_prior_m_s2] * 3, [params.bias_prior_rad_s] * 3])))
    for i in range(n_nodes - 1):
        s = math.sqrt(float(t_node[i + 1] - t_node[i]))
        graph.add(gtsam.BetweenFactorConstantBias(
            B(i), B(i + 1), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
                np.r_[[params.nav_accel_bias_rw_m_s2_rts * s] * 3,
              [params.nav_gyro_bias_rw_rad_s_rts * s] * 3])))
    speed, _, _ = att._speed(run, t_kf, params)
    depth = _depth(run, t_kf)
    p0 = np.array([0.0, 0.0, depth[0] if depth is not None else 0.0])
    graph.add(gtsam.PoseTranslationPrior3D(X(0), p0, gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    r0 = quat_to_matrix(first.q_nb_wxyz[kf])
    v_init = np.zeros((n_kf, 3))
    if speed is None:
        # hand-held or lab data: a weak bounded-motion prior
        every = max(1, round(params.keyframe_rate_hz / params.nav_bounded_rate_hz))
        bound = gtsam.noiseModel.Isotropic.Sigma(3, params.nav_bounded_position_m)
        for k in range(0, n_kf, every):
            graph.add(gtsam.PoseTranslationPrior3D(X(k), zero3, bound))
    else:
        v_init[:, 0] = speed
        v_init = np.einsum("kij,kj->ki", r0, v_init)
    still = _rest_keyframes(t, omega, f_b, t_kf, bias_g_kf, params)
    if speed is not None:
        still &= speed < params.rest_speed_m_s  # a vehicle cruising straight passes the rest test
    zupt = gtsam.noiseModel.Isotropic.Sigma(3, params.nav_zupt_sigma_m_s)
    for k in np.flatnonzero(still).tolist():
        graph.add(gtsam.PriorFactorVector(V(k), zero3, zupt))
    every = max(1, round(params.keyframe_rate_hz / params.nav_aiding_rate_hz))
    if depth is not None:  # NED z is depth
        depth_model = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e4, 1e4, params.nav_depth_sigma_m]))
        for k in range(0, n_kf, every):
            graph.add(gtsam.PoseTranslationPrior3D(X(k), np.array([0.0, 0.0, depth[k]]), depth_model))
    body_vel_keys = np.arange(0, n_kf, every) if speed is not None else np.zeros(0, dtype=np.int64)
    body_sig = np.array([params.nav_speed_sigma_m_s, params.nav_lateral_sigma_m_s, params.nav_vertical_sigma_m_s])

    # heading and weak gravity: the attitude model's window averages, sign-aware factors
    q_dr, q_dr_kf = att._chain(omega, dt, kf, bias_g_kf[0])
    f_grav = f_b
    speed_s, speed_rate_s, _ = att._speed(run, t, params)
    if speed_s is not None and speed_rate_s is not None:
        # a vehicle in a steady turn: the window average holds its centripetal
        # acceleration, which would tilt the weak gravity factors (fms: 0.28 deg of roll)
        v_b = np.zeros((n, 3))
        v_b[:, 0] = speed_s
        f_grav = f_b - np.cross(omega - bias_g_kf[0], v_b)
        f_grav[:, 0] -= speed_rate_s
    f_n = quat_rotate(q_dr, f_grav)
    half_g, half_m = params.gravity_window_s / 2, params.mag_window_s / 2
    f_avg_b = quat_rotate(quat_conjugate(q_dr_kf), att._window_mean(f_n, t, t_kf, half_g))
    f_mwin_b = quat_rotate(quat_conjugate(q_dr_kf), att._window_mean(f_n, t, t_kf, half_m))
    m_avg_b = quat_rotate(quat_conjugate(q_dr_kf), att._window_mean(quat_rotate(q_dr, mag), t, t_kf, half_m))
    d = -f_mwin_b / np.linalg.norm(f_mwin_b, axis=1, keepdims=True)
    m_h = m_avg_b - np.sum(m_avg_b * d, axis=1, keepdims=True) * d
    m_h_norm = np.linalg.norm(m_h, axis=1)
    north = np.array([math.cos(decl), math.sin(decl), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(params.mag_cauchy_k)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k)
    f_norm = np.linalg.norm(f_avg_b, axis=1)
    for k in range(n_kf):
        if m_h_norm[k] > 1e-6 and mag_covered[kf[k]]:
            mag_model = gtsam.noiseModel.Robust.Create(
                cauchy, gtsam.noiseModel.Isotropic.Sigma(3, params.mag_sigma_rad * float(m_h_norm[k])))
            graph.add(gtsam.MagPoseFactorPose3(X(k), m_h[k], float(m_h_norm[k]), north, zero3, mag_model))
        grav_model = gtsam.noiseModel.Robust.Create(
            huber, gtsam.noiseModel.Isotropic.Sigma(3, params.nav_gravity_sigma_rad * float(f_norm[k])))
        graph.add(gtsam.MagPoseFactorPose3(X(k), f_avg_b[k], float(f_norm[k]), up, zero3, grav_model))

    def body_velocity(graph: Any, r_nb: np.ndarray) -> Any:
        """The vehicle's body-frame velocity (speed ahead, near zero sideways and
        down) as nav-frame velocity priors, rotated by the attitude ``r_nb``: a
        linearisation in the attitude (its error, ~0.1 deg, moves them by mm/s),
        renewed once from the solution."""
        g = graph.clone()
        cov_b = np.diag(body_sig**2)
        assert speed is not None
        for k in body_vel_keys.tolist():
            v_b = np.array([speed[k], 0.0, 0.0])
            g.add(gtsam.PriorFactorVector(V(k), r_nb[k] @ v_b, gtsam.noiseModel.Gaussian.Covariance(
                r_nb[k] @ cov_b @ r_nb[k].T)))
        return g

    values = gtsam.Values()
    dt_kf = np.diff(t_kf, prepend=t_kf[0])
    p_init = p0 + np.cumsum(v_init * dt_kf[:, None], axis=0)
    for k in range(n_kf):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(r0[k]), p_init[k]))
        values.insert(V(k), v_init[k])
    for i in range(n_nodes):
        values.insert(B(i), gtsam.imuBias.ConstantBias(zero3, bias_g_kf[int(np.searchsorted(node, i))]))
    lm = gtsam.LevenbergMarquardtParams()
    lm.setOrderingType("METIS")
    lm.setMaxIterations(params.max_iterations)
    lm.setRelativeErrorTol(params.nav_relative_error_tol)
    base_graph = graph
    if body_vel_keys.size:
        graph = body_velocity(base_graph, r0)
    initial_error = float(graph.error(values))
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    values = opt.optimize()
    iterations = int(opt.iterations())
    if body_vel_keys.size:
        r1 = np.stack([values.atPose3(X(k)).rotation().matrix() for k in range(n_kf)])
        graph = body_velocity(base_graph, r1)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
        values = opt.optimize()
        iterations += int(opt.iterations())
    final_error = float(graph.error(values))

    q_kf = matrix_to_quat(np.stack([values.atPose3(X(k)).rotation().matrix() for k in range(n_kf)]))
    biases = [values.atConstantBias(B(i)) for i in range(n_nodes)]
    bias_g = np.stack([b.gyroscope() for b in biases])[node]
    def weak(g: Any) -> None:
        pose_sigma = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[10.0] * 3, [params.nav_weak_position_m] * 3])
        for k in range(n_kf):
            g.add(gtsam.PriorFactorPose3(X(k), values.atPose3(X(k)), pose_sigma))
            g.add(gtsam.PriorFactorVector(V(k), values.atVector(V(k)), gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        for i in range(n_nodes):
            g.add(gtsam.PriorFactorConstantBias(B(i), values.atConstantBias(B(i)),
                                                gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))

    marg = att.marginals(graph, values, weak)
    cov = np.empty((n_kf, 3, 3))
    for k in progress(range(n_kf), "smooth: nav sigma", total=n_kf, unit="kf"):
        cov[k] = marg.marginalCovariance(X(k))[:3, :3]  # Pose3 tangent: rotation first
    bias_sig_node = np.stack([np.sqrt(np.maximum(np.diag(marg.marginalCovariance(B(i)))[3:], 0.0))
                              for i in range(n_nodes)])
    jac = att._euler_jacobian(q_kf)
    cov_rpy = np.einsum("kij,kjl,kml->kim", jac, cov, jac)
    sig_kf = np.sqrt(np.maximum(np.diagonal(cov_rpy, axis1=1, axis2=2), 0.0))
    owner = np.minimum(np.searchsorted(kf, np.arange(n), side="right") - 1, n_kf - 2)
    q_out = att._dense(q_kf, omega, dt, kf, t, bias_g)
    return att.SmootherResult(
        t_s=t, q_nb_wxyz=q_out,
        sigma_rpy_rad=np.column_stack([np.interp(t, t_kf, sig_kf[:, i]) for i in range(3)]),
        gyro_bias_rad_s=bias_g[owner],
        gyro_bias_sigma_rad_s=np.column_stack([np.interp(t, t_kf, bias_sig_node[node][:, i]) for i in range(3)]),
        keyframe_t_s=t_kf, iterations=first.iterations + iterations,
        initial_error=initial_error, final_error=final_error, speed_source=first.speed_source,
        hard_iron_ut=first.hard_iron_ut, hard_iron_sigma_ut=first.hard_iron_sigma_ut, field_n_ut=first.field_n_ut,
        gyro_matrix=first.gyro_matrix,
        lever_arm_m=first.lever_arm_m, model="nav", gyro_noise_rad_s_rthz=first.gyro_noise_rad_s_rthz,
        gyro_noise_measured_rad_s_rthz=first.gyro_noise_measured_rad_s_rthz)


def smooth_nav(run: Run, params: SmootherParams | None = None,
               calibration: dict[str, Any] | None = None) -> att.SmootherResult:
    """Smooth ``run`` with the navigation model (gaps and long runs as `smooth_attitude`)."""
    return att.smooth_in_parts(run, params or SmootherParams(), calibration, _nav_part)


def smooth(run: Run, params: SmootherParams | None = None, calibration: dict[str, Any] | None = None,
           model: str = "auto") -> att.SmootherResult:
    """Smooth ``run`` with ``model`` = attitude | nav | auto (see `choose_model`)."""
    chosen = choose_model(run, model)
    if chosen == "nav":
        return smooth_nav(run, params, calibration)
    return att.smooth_attitude(run, params, calibration)
