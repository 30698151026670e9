"""Attitude-model smoother: rotation keyframes, gyro bias, gravity and heading factors.

Graph (GTSAM, built-in factors only: Python factors are slow inside GTSAM's
optimisers, see ../shared/GTSAM_NOTES.md):

* ``X(k)``: ``Rot3`` R_nb at keyframe k (about ``keyframe_rate_hz``);
  ``B(k)``: gyro bias, a plain 3-vector.
* ``AHRSFactor(X(k), X(k+1), B(k), pim)`` over the gyro samples between the
  keyframes (``PreintegratedAhrsMeasurements``); ``BetweenFactorVector`` for the
  bias random walk; a weak prior on ``B(0)``.
* gravity: ``AttitudeFactorRot3(X(k), nRef=(0, 0, -1), bMeasured=f_k)`` where
  ``f_k`` is the specific force (less ``omega x v_b + du/dt e_x`` when a
  forward speed ``u`` is known: the vehicle is assumed not to slip sideways)
  averaged over a centred window after rotating every sample into keyframe k's
  body frame with the gyro; Huber kernel; its sigma grows with the window's
  mean | |f| - g | and mean |omega| (the offline G-slave).
* heading: the same factor on the *horizontal* part of the window-averaged
  field (the field with its component along the estimated down direction
  removed) against magnetic north rotated by the declination; Cauchy kernel.
  Projecting out the vertical part keeps field errors out of roll and pitch
  (MagFactor1's 3-D residual lets them in).

The down direction used for the projection comes from the accelerometer
average in a first solve and from that solve's attitude in a second.
Dense output: the bias-corrected gyro integrated forward from each keyframe,
with the small mismatch at the next keyframe spread linearly over the interval.
Per-sample sigma: marginal covariance of each keyframe mapped to roll, pitch,
yaw, interpolated linearly between keyframes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ahrsref.datasets.run import Run
from ahrsref.errors import InputError
from ahrsref.geometry import (
    G0_M_S2,
    matrix_to_quat,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler_zyx,
    quat_to_matrix,
    quat_to_rotvec,
)
from ahrsref.progress import progress
from ahrsref.smoother.params import SmootherParams


@dataclass
class SmootherResult:
    """What the smoother estimated.

    Attributes:
        t_s: (N,) IMU sample times [s].
        q_nb_wxyz: (N, 4) smoothed attitude body -> NED.
        sigma_rpy_rad: (N, 3) 1-sigma of roll, pitch, yaw [rad].
        gyro_bias_rad_s: (N, 3) estimated gyro bias (piecewise constant per keyframe);
            with no Earth-rate model it holds the true bias plus the Earth rate in the body.
        gyro_bias_sigma_rad_s: (N, 3) 1-sigma of that bias (marginals, interpolated).
        keyframe_t_s: (K,) keyframe times [s].
        iterations: optimiser iterations; initial_error, final_error: graph errors.
        speed_source: where the centripetal correction's speed came from, or "none".
    """

    t_s: np.ndarray
    q_nb_wxyz: np.ndarray
    sigma_rpy_rad: np.ndarray
    gyro_bias_rad_s: np.ndarray
    gyro_bias_sigma_rad_s: np.ndarray
    keyframe_t_s: np.ndarray
    iterations: int
    initial_error: float
    final_error: float
    speed_source: str

    def table(self) -> Any:
        """The ``attitude/smoothed`` table (with bias columns ``bias_gx..`` [rad/s])."""
        import pandas as pd

        q, s, b = self.q_nb_wxyz, self.sigma_rpy_rad, self.gyro_bias_rad_s
        return pd.DataFrame({
            "t": self.t_s, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
            "sigma_roll": s[:, 0], "sigma_pitch": s[:, 1], "sigma_yaw": s[:, 2],
            "bias_gx": b[:, 0], "bias_gy": b[:, 1], "bias_gz": b[:, 2],
        })


def _segment_rotations(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gyro-integrated rotations inside keyframe intervals.

    Returns (N, 4): per sample j, keyframe k(j)'s body -> sample j's body; and
    (K - 1, 4): each whole interval, keyframe k -> keyframe k + 1.

    Vectorised over keyframe intervals: the loop runs over the position inside
    an interval (a few tens of steps), not over samples.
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


def _chain(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray, bias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dead-reckoned attitude (N, 4) relative to the first sample, and per keyframe (K, 4)."""
    seg, whole = _segment_rotations(omega - bias, dt, kf)
    q_kf = np.empty((kf.size, 4))
    q_kf[0] = (1.0, 0.0, 0.0, 0.0)
    qk = np.array([1.0, 0.0, 0.0, 0.0])
    for i in range(whole.shape[0]):
        qk = quat_normalize(quat_multiply(qk, whole[i]))
        q_kf[i + 1] = qk
    owner = np.searchsorted(kf, np.arange(omega.shape[0]), side="right") - 1
    owner = np.minimum(owner, kf.size - 1)
    q_all = quat_multiply(q_kf[owner], seg)
    return quat_normalize(q_all), q_kf


def _window_mean(values_n: np.ndarray, t: np.ndarray, t_kf: np.ndarray, half_s: float) -> np.ndarray:
    """Mean of ``values_n`` over ``[t_k - half, t_k + half]`` for each keyframe time."""
    c = np.vstack([np.zeros((1, values_n.shape[1])), np.cumsum(values_n, axis=0)])
    lo = np.searchsorted(t, t_kf - half_s, side="left")
    hi = np.searchsorted(t, t_kf + half_s, side="right")
    hi = np.maximum(hi, lo + 1)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def _triad(down_b: np.ndarray, mag_b: np.ndarray, declination_rad: float) -> np.ndarray:
    """R_nb (3, 3) from the body-frame down direction and field."""
    d = down_b / np.linalg.norm(down_b)
    e = np.cross(d, mag_b)
    if np.linalg.norm(e) < 1e-9:
        e = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e = e / np.linalg.norm(e)
    n = np.cross(e, d)
    # rows: the magnetic nav axes in body coordinates, so this maps v_b to v_n
    r_nb_magnetic = np.vstack([n, e, d])
    c, s = math.cos(declination_rad), math.sin(declination_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ r_nb_magnetic


def _speed(run: Run, t: np.ndarray,
           params: SmootherParams) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Forward speed [m/s] and its rate [m/s^2] at ``t``, and where they came from."""
    if not params.use_speed:
        return None, None, "none"
    if "speed" in run.aiding and len(run.aiding["speed"]) >= 2:
        sp = run.aiding["speed"]
        ts, us = sp["t"].to_numpy(), sp["speed_m_s"].to_numpy()
        return np.interp(t, ts, us), np.interp(t, ts, np.gradient(us, ts)), "aiding/speed"
    nominal = run.meta.get("nominal_speed_m_s")
    if isinstance(nominal, int | float) and nominal > 0:
        return np.full(t.shape, float(nominal)), np.zeros(t.shape), "meta.nominal_speed_m_s"
    return None, None, "none"


def _euler_jacobian(q: np.ndarray) -> np.ndarray:
    """d(roll, pitch, yaw)/d(body-frame perturbation) (K, 3, 3), numerically."""
    eps = 1e-6
    base = quat_to_euler_zyx(q)[:, ::-1]
    jac = np.empty((q.shape[0], 3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        e = quat_to_euler_zyx(quat_multiply(q, quat_from_rotvec(d)))[:, ::-1]
        diff = e - base
        diff = (diff + np.pi) % (2 * np.pi) - np.pi
        jac[:, :, i] = diff / eps
    return jac


def smooth_attitude(run: Run, params: SmootherParams | None = None,
                    calibration: dict[str, Any] | None = None) -> SmootherResult:
    """Smooth ``run`` with the attitude model; never reads an attitude table."""
    import gtsam
    from gtsam.symbol_shorthand import B, X

    params = params or SmootherParams()
    if run.mag is None:
        raise InputError(f"{run.name}: no magnetometer (mag.parquet): the attitude model needs it for heading")
    t = run.t_s
    n = t.size
    fs = run.sample_rate_hz
    if run.duration_s < 2.0 / params.keyframe_rate_hz:
        raise InputError(f"{run.name}: {run.duration_s:.3f} s of data is too short to smooth")
    omega = run.omega_b_rad_s.copy()
    f_b = run.f_b_m_s2.copy()
    mt = run.mag["t"].to_numpy()
    mag_raw = run.mag[["mx", "my", "mz"]].to_numpy()
    mag = np.column_stack([np.interp(t, mt, mag_raw[:, i]) for i in range(3)])
    bias0 = np.zeros(3)
    if calibration:
        cal_mag = calibration.get("mag") or {}
        if "hard_iron_uT" in cal_mag:
            mag = mag - np.asarray(cal_mag["hard_iron_uT"], dtype=np.float64)
        if "soft_iron" in cal_mag:
            mag = mag @ np.asarray(cal_mag["soft_iron"], dtype=np.float64).T
        if "gyro_bias_rad_s" in calibration:
            bias0 = np.asarray(calibration["gyro_bias_rad_s"], dtype=np.float64)
    decl = math.radians(float((run.meta.get("magnetic") or {}).get("declination_deg", 0.0)))

    dt = np.empty(n)
    dt[:-1] = np.diff(t)
    dt[-1] = dt[-2]
    step = max(1, round(fs / params.keyframe_rate_hz))
    kf = np.arange(0, n, step)
    if kf[-1] != n - 1:
        kf = np.append(kf, n - 1)
    t_kf = t[kf]

    speed, speed_rate, speed_source = _speed(run, t, params)
    if speed is not None and speed_rate is not None:
        v_b = np.zeros((n, 3))
        v_b[:, 0] = speed
        f_b = f_b - np.cross(omega, v_b)  # centripetal
        f_b[:, 0] -= speed_rate  # along-track acceleration (no sideslip)

    q_dr, q_dr_kf = _chain(omega, dt, kf, bias0)
    f_n = quat_rotate(q_dr, f_b)
    m_n = quat_rotate(q_dr, mag)
    f_avg_b = quat_rotate(quat_conjugate(q_dr_kf), _window_mean(f_n, t, t_kf, params.gravity_window_s / 2))
    m_avg_b = quat_rotate(quat_conjugate(q_dr_kf), _window_mean(m_n, t, t_kf, params.mag_window_s / 2))
    dev = _window_mean(np.abs(np.linalg.norm(f_b, axis=1) - G0_M_S2)[:, None], t, t_kf,
                       params.gravity_window_s / 2)[:, 0]
    rate = _window_mean(np.linalg.norm(omega, axis=1)[:, None], t, t_kf, params.gravity_window_s / 2)[:, 0]
    sig_g = params.gravity_sigma_rad + params.gravity_sigma_per_m_s2 * dev + params.gravity_sigma_per_rad_s * rate

    # initial values: TRIAD at the first keyframe, then the gyro
    r0 = _triad(-f_avg_b[0], m_avg_b[0], decl)  # R_nb
    q0 = matrix_to_quat(r0)
    q_init = quat_multiply(q0, q_dr_kf)

    pim_params = gtsam.PreintegratedRotationParams()
    pim_params.setGyroscopeCovariance(np.eye(3) * params.gyro_noise_rad_s_rthz**2)
    graph = gtsam.NonlinearFactorGraph()
    north = gtsam.Unit3(np.array([math.cos(decl), math.sin(decl), 0.0]))
    up_ref = gtsam.Unit3(np.array([0.0, 0.0, -1.0]))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k)
    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(params.mag_cauchy_k)
    mag_model = gtsam.noiseModel.Robust.Create(cauchy, gtsam.noiseModel.Isotropic.Sigma(2, params.mag_sigma_rad))
    graph.add(gtsam.PriorFactorVector(B(0), bias0, gtsam.noiseModel.Isotropic.Sigma(3, params.bias_prior_rad_s)))
    for k in progress(range(kf.size - 1), "smooth: build", total=kf.size - 1, unit="kf"):
        pim = gtsam.PreintegratedAhrsMeasurements(pim_params, bias0)
        for j in range(kf[k], kf[k + 1]):
            pim.integrateMeasurement(omega[j], float(dt[j]))
        graph.add(gtsam.AHRSFactor(X(k), X(k + 1), B(k), pim))
        dtk = float(t_kf[k + 1] - t_kf[k])
        graph.add(gtsam.BetweenFactorVector(
            B(k), B(k + 1), np.zeros(3),
            gtsam.noiseModel.Isotropic.Sigma(3, max(params.bias_rw_rad_s_rts * math.sqrt(dtk), 1e-12))))
    for k in range(kf.size):
        graph.add(gtsam.AttitudeFactorRot3(
            X(k), up_ref,
            gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(2, float(sig_g[k]))),
            gtsam.Unit3(f_avg_b[k])))

    values = gtsam.Values()
    r_init = quat_to_matrix(q_init)
    for k in range(kf.size):
        values.insert(X(k), gtsam.Rot3(r_init[k]))
        values.insert(B(k), bias0)

    lm = gtsam.LevenbergMarquardtParams()
    lm.setOrderingType("METIS")
    lm.setMaxIterations(params.max_iterations)
    iterations = 0
    initial_error = final_error = float("nan")
    down_b = -f_avg_b
    for solve in range(2):
        g2 = gtsam.NonlinearFactorGraph(graph)  # the base graph plus this solve's heading factors
        for k in range(kf.size):
            d = down_b[k] / np.linalg.norm(down_b[k])
            m_h = m_avg_b[k] - (m_avg_b[k] @ d) * d
            if np.linalg.norm(m_h) < 1e-6:
                continue
            g2.add(gtsam.AttitudeFactorRot3(X(k), north, mag_model, gtsam.Unit3(m_h)))
        if solve == 0:
            initial_error = float(g2.error(values))
        opt = gtsam.LevenbergMarquardtOptimizer(g2, values, lm)
        values = opt.optimize()
        iterations += int(opt.iterations())
        final_error = float(g2.error(values))
        graph_final = g2
        r_est = np.stack([values.atRot3(X(k)).matrix() for k in range(kf.size)])
        down_b = np.einsum("kji,j->ki", r_est, [0.0, 0.0, 1.0])

    q_kf = matrix_to_quat(r_est)
    bias_kf = np.stack([values.atVector(B(k)) for k in range(kf.size)])
    marg = gtsam.Marginals(graph_final, values)
    cov = np.empty((kf.size, 3, 3))
    bias_sig_kf = np.empty((kf.size, 3))
    for k in progress(range(kf.size), "smooth: sigma", total=kf.size, unit="kf"):
        cov[k] = marg.marginalCovariance(X(k))
        bias_sig_kf[k] = np.sqrt(np.maximum(np.diag(marg.marginalCovariance(B(k))), 0.0))
    jac = _euler_jacobian(q_kf)
    cov_rpy = np.einsum("kij,kjl,kml->kim", jac, cov, jac)
    sig_kf = np.sqrt(np.maximum(np.diagonal(cov_rpy, axis1=1, axis2=2), 0.0))

    # dense output: bias-corrected gyro forward from each keyframe, end mismatch spread linearly
    owner = np.minimum(np.searchsorted(kf, np.arange(n), side="right") - 1, kf.size - 2)
    omega_c = omega - bias_kf[owner]
    seg, whole = _segment_rotations(omega_c, dt, kf)
    q_fwd = quat_multiply(q_kf[owner], seg)
    q_end = quat_multiply(q_kf[:-1], whole)
    mismatch = quat_to_rotvec(quat_multiply(quat_conjugate(q_end), q_kf[1:]))
    frac = (t - t_kf[owner]) / (t_kf[owner + 1] - t_kf[owner])
    q_out = quat_normalize(quat_multiply(q_fwd, quat_from_rotvec(mismatch[owner] * frac[:, None])))
    q_out[kf] = q_kf
    sigma = np.column_stack([np.interp(t, t_kf, sig_kf[:, i]) for i in range(3)])
    bias_sig = np.column_stack([np.interp(t, t_kf, bias_sig_kf[:, i]) for i in range(3)])
    return SmootherResult(t_s=t, q_nb_wxyz=q_out, sigma_rpy_rad=sigma, gyro_bias_rad_s=bias_kf[owner],
                          gyro_bias_sigma_rad_s=bias_sig,
                          keyframe_t_s=t_kf, iterations=iterations, initial_error=initial_error,
                          final_error=final_error, speed_source=speed_source)
