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


def test_vectorised_preintegration_equals_gtsam():
    """`preintegrate_rotation` against GTSAM's own integrateMeasurement, interval by interval
    (uneven intervals, uneven sample times, a near-zero rate span): rotation, covariance, and
    the bias Jacobian seen through the AHRSFactor's error and Jacobians at a perturbed bias."""
    import gtsam

    from ahrsref.smoother.integration import preintegrate_rotation

    rng = np.random.default_rng(1)
    n = 103
    omega = rng.normal(0.0, 1.0, (n, 3))
    omega[20:30] *= 1e-6  # below the small-angle switch
    dt = 0.01 + 0.001 * rng.random(n)
    kf = np.array([0, 10, 20, 30, 45, 60, 61, 80, 102])
    bias = np.array([0.01, -0.02, 0.005])
    total, d_r, d_b, cov = preintegrate_rotation(omega, dt, kf, bias)
    density = 0.003
    p = gtsam.PreintegratedRotationParams()
    p.setGyroscopeCovariance(np.eye(3) * density**2)
    values = gtsam.Values()
    values.insert(1, gtsam.Rot3.Ypr(0.1, 0.2, 0.3))
    values.insert(2, gtsam.Rot3.Ypr(0.4, -0.1, 0.2))
    values.insert(3, bias + np.array([0.003, -0.002, 0.004]))
    for k in range(kf.size - 1):
        ref = gtsam.PreintegratedAhrsMeasurements(p, bias)
        for j in range(kf[k], kf[k + 1]):
            ref.integrateMeasurement(omega[j], float(dt[j]))
        mine = gtsam.PreintegratedAhrsMeasurements(p, bias, float(total[k]), gtsam.Rot3(d_r[k]), d_b[k],
                                                   density**2 * cov[k])
        assert abs(ref.deltaTij() - total[k]) < 1e-15
        np.testing.assert_allclose(d_r[k], ref.deltaRij().matrix(), rtol=0, atol=1e-14)
        np.testing.assert_allclose(density**2 * cov[k], ref.preintMeasCov(), rtol=0,
                                   atol=1e-12 * np.abs(ref.preintMeasCov()).max())
        f_ref, f_mine = gtsam.AHRSFactor(1, 2, 3, ref), gtsam.AHRSFactor(1, 2, 3, mine)
        a_ref = f_ref.linearize(values).jacobian()[0]
        np.testing.assert_allclose(f_mine.linearize(values).jacobian()[0], a_ref, rtol=0,
                                   atol=1e-12 * np.abs(a_ref).max())
        assert abs(f_mine.error(values) / f_ref.error(values) - 1.0) < 1e-12
