"""Window averages: at a constant attitude the averaged specific force is exactly -R^T g_n."""

from __future__ import annotations

import numpy as np

from ahrsref.geometry import G0_M_S2, quat_from_euler_zyx, quat_to_matrix
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.windows import window_averages, window_rotation_mean


def _constant(n: int = 1000):
    t = np.arange(n) * 0.01
    q = quat_from_euler_zyx(0.7, 0.2, -0.3)
    r_nb = quat_to_matrix(q)
    f_b = np.tile(r_nb.T @ np.array([0.0, 0.0, -G0_M_S2]), (n, 1))
    m_n = np.array([18.0, 2.0, 45.0])
    m_b = np.tile(r_nb.T @ m_n, (n, 1))
    t_kf = t[::10]
    frame = (np.tile(q, (n, 1)), np.tile(q, (t_kf.size, 1)))
    return t, t_kf, frame, f_b, m_b, r_nb, m_n


def test_constant_attitude_gives_gravity_and_the_horizontal_field():
    t, t_kf, frame, f_b, m_b, r_nb, m_n = _constant()
    p = SmootherParams()
    win = window_averages(t, t_kf, frame, f_b, m_b, np.zeros_like(f_b), 1.5, 1.0, p)
    np.testing.assert_allclose(win.f_b, np.tile(-r_nb.T @ [0.0, 0.0, G0_M_S2], (t_kf.size, 1)), atol=1e-12)
    np.testing.assert_allclose(win.f_norm, G0_M_S2, atol=1e-12)
    np.testing.assert_allclose(win.down_b, np.tile(r_nb.T @ [0.0, 0.0, 1.0], (t_kf.size, 1)), atol=1e-12)
    m_h_n = np.array([m_n[0], m_n[1], 0.0])
    np.testing.assert_allclose(win.mag_h_b, np.tile(r_nb.T @ m_h_n, (t_kf.size, 1)), atol=1e-10)
    # at rest with no rotation the gravity sigma is its floor
    np.testing.assert_allclose(win.gravity_sigma_rad, p.gravity_sigma_rad, atol=1e-12)
    np.testing.assert_allclose(window_rotation_mean(t, t_kf, frame, 1.0), np.broadcast_to(np.eye(3), (t_kf.size, 3, 3)),
                               atol=1e-12)


def test_gravity_sigma_grows_with_acceleration_and_rate():
    t, t_kf, frame, f_b, m_b, _, _ = _constant()
    p = SmootherParams(gravity_sigma_per_m_s2=0.1, gravity_sigma_per_rad_s=0.2)
    omega = np.tile([0.0, 0.0, 0.5], (t.size, 1))
    win = window_averages(t, t_kf, frame, f_b * 1.1, m_b, omega, 1.5, 1.0, p)
    expected = p.gravity_sigma_rad + 0.1 * 0.1 * G0_M_S2 + 0.2 * 0.5
    np.testing.assert_allclose(win.gravity_sigma_rad, expected, rtol=1e-9)
