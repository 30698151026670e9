"""Gyro integration on keyframe intervals against the analytic rotation of a constant rate."""

from __future__ import annotations

import numpy as np

from ahrsref.geometry import quat_angle, quat_conjugate, quat_from_rotvec, quat_multiply
from ahrsref.smoother.integration import dead_reckoning, dense_attitude, keyframe_owner
from ahrsref.smoother.setup import keyframes


def test_constant_rate_integrates_to_the_analytic_rotation():
    n, dt = 1001, 0.01
    w = np.array([0.3, -0.2, 0.5])
    bias = np.array([0.01, 0.02, -0.01])
    omega = np.tile(w + bias, (n, 1))
    t = np.arange(n) * dt
    kf = keyframes(n, 100.0, 10.0)
    q_all, q_kf = dead_reckoning(omega, np.full(n, dt), kf, bias)
    expected = quat_from_rotvec(np.outer(t, w))
    assert np.degrees(quat_angle(quat_multiply(quat_conjugate(expected), q_all))).max() < 1e-9
    assert np.degrees(quat_angle(quat_multiply(quat_conjugate(expected[kf]), q_kf))).max() < 1e-9
    # dense attitude from exact keyframes reproduces the samples and hits the keyframes exactly
    dense = dense_attitude(expected[kf], omega, np.full(n, dt), kf, t, np.tile(bias, (kf.size, 1)))
    assert np.degrees(quat_angle(quat_multiply(quat_conjugate(expected), dense))).max() < 1e-9
    np.testing.assert_array_equal(dense[kf], expected[kf])


def test_keyframes_end_on_the_last_sample_without_a_sliver():
    assert keyframes(101, 100.0, 10.0).tolist() == list(range(0, 101, 10))
    kf = keyframes(104, 100.0, 10.0)  # 3 trailing samples join the last interval
    assert kf[-1] == 103 and np.diff(kf).min() >= 10
    kf = keyframes(108, 100.0, 10.0)  # 7 trailing samples make an interval of their own
    assert kf[-2:].tolist() == [100, 107]
    owner = keyframe_owner(kf, 108)
    assert owner[0] == 0 and owner[-1] == kf.size - 1 and (np.diff(owner) >= 0).all()
