"""Each refit recovers what was planted: a lever arm, a hard iron, a gyro scale/misalignment matrix;
the gyro-matrix rounds of the full smoother recover a simulated gyro's."""

from __future__ import annotations

import numpy as np

from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.geometry import quat_from_rotvec, quat_multiply, quat_to_matrix
from ahrsref.smoother import SmootherParams, smooth_attitude
from ahrsref.smoother.integration import dead_reckoning
from ahrsref.smoother.rounds import fit_hard_iron, fit_lever_arm, lever_arm_matrix, update_gyro_matrix
from ahrsref.smoother.setup import keyframes


def _tumbling_rates(n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    return np.column_stack([0.8 * np.sin(0.7 * t), 0.6 * np.cos(0.45 * t + 1.0), 0.5 * np.sin(0.3 * t + 2.0)])


def test_lever_arm_is_recovered():
    n, dt = 6000, 0.01
    t = np.arange(n) * dt
    omega = _tumbling_rates(n, dt)
    a = lever_arm_matrix(omega, t)
    r_true = np.array([0.12, -0.05, 0.30])
    resid = np.einsum("nij,j->ni", a, r_true) + np.random.default_rng(3).normal(0.0, 0.02, (n, 3))
    r = fit_lever_arm(a, resid, prior_m=0.5)
    assert np.abs(r - r_true).max() < 0.005  # m


def test_hard_iron_is_recovered_despite_a_disturbed_stretch():
    rng = np.random.default_rng(4)
    r_nb = quat_to_matrix(quat_from_rotvec(rng.normal(scale=1.5, size=(300, 3))))
    m_n, h = np.array([20.0, -3.0, 42.0]), np.array([4.0, -2.5, 1.5])
    m_b = np.einsum("kji,j->ki", r_nb, m_n) + h + rng.normal(0.0, 0.2, (300, 3))
    m_b[:20] += 30.0  # a magnet near the sensor for a while: the Cauchy weight ignores it
    h_fit, m_fit, _ = fit_hard_iron(r_nb, m_b, prior_ut=20.0)
    assert np.abs(h_fit - h).max() < 0.15 and np.abs(m_fit - m_n).max() < 0.15  # uT


def test_gyro_matrix_is_recovered():
    n, dt = 20_001, 0.01
    omega_true = _tumbling_rates(n, dt)
    e_true = np.array([[0.02, 0.004, -0.003], [0.002, -0.015, 0.005], [-0.004, 0.003, 0.01]])
    omega_raw = omega_true @ np.linalg.inv(np.eye(3) + e_true).T  # (I + E) omega_raw = omega_true
    kf = keyframes(n, 100.0, 10.0)
    zero = np.zeros(3)
    _, q_true_kf = dead_reckoning(omega_true, np.full(n, dt), kf, zero)
    m = update_gyro_matrix(np.eye(3), omega_raw, np.full(n, dt), kf, np.zeros((kf.size, 3)), q_true_kf, 10)
    for _ in range(3):  # first order per call: iterate as the rounds do
        m = update_gyro_matrix(m, omega_raw @ m.T, np.full(n, dt), kf, np.zeros((kf.size, 3)), q_true_kf, 10)
    assert np.abs(m - (np.eye(3) + e_true)).max() < 1e-3
    # sanity: the fitted matrix turns the raw gyro into the true rotation
    q_fix = dead_reckoning(omega_raw @ m.T, np.full(n, dt), kf, zero)[1]
    assert np.abs(quat_multiply(q_fix[-1], [1.0, 0, 0, 0]) - q_true_kf[-1]).max() < 5e-3


def test_gyro_scale_and_misalignment_rounds(true_calibration, errors_deg):
    """Rounds of the gyro-matrix fit recover the x/y scale and misalignment a
    simulated gyro has (the z scale only in part: see the README)."""
    e_true = np.array([[0.01, 0.005, 0.0], [-0.004, -0.01, 0.003], [0.002, 0.0, 0.02]])
    s = simulate("static", seed=4, sensor=SensorModel(gyro_scale_misalignment=tuple(map(tuple, e_true))))
    cal = true_calibration(s.run)
    off = smooth_attitude(s.run, calibration=cal)
    fit = smooth_attitude(s.run, SmootherParams(gyro_scale_rounds=3), calibration=cal)
    resid = fit.gyro_matrix @ (np.eye(3) + e_true) - np.eye(3)
    xy = resid[:2, :2]
    assert np.abs(xy).max() < 0.003, resid  # was up to 0.01
    assert np.abs(resid).max() < 0.019  # z scale: 2 % before
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(errors_deg(fit.q_nb_wxyz, s.run)[:, 2]) < rms(errors_deg(off.q_nb_wxyz, s.run)[:, 2])
