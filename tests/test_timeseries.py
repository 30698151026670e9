"""The numpy signal helpers: window means, spans, rest detection, noise density (analytic truth)."""

from __future__ import annotations

import numpy as np

from ahrsref.timeseries import (
    CALIBRATION_REST,
    RestThresholds,
    leading_rest,
    long_spans,
    rest_mask,
    rest_noise_density,
    sample_intervals,
    spans,
    window_mean,
    window_std,
)


def test_window_mean_of_a_ramp_is_its_centre_value():
    t = np.arange(0.0, 10.0, 0.01)
    x = np.column_stack([3.0 * t + 1.0, -t])
    tq = np.array([2.0, 5.0, 7.5])
    np.testing.assert_allclose(window_mean(x, t, tq, 0.5), np.column_stack([3.0 * tq + 1.0, -tq]), atol=1e-9)
    m, sd = window_std(np.ones((t.size, 2)), t, tq, 0.5)
    np.testing.assert_allclose(m, 1.0)
    np.testing.assert_allclose(sd, 0.0, atol=1e-12)
    # beyond the data: the nearest sample
    np.testing.assert_allclose(window_mean(x, t, np.array([20.0]), 0.1), x[-1:], atol=1e-12)


def test_spans_and_long_spans():
    mask = np.array([0, 1, 1, 0, 1, 1, 1, 1, 0, 1], dtype=bool)
    assert spans(mask) == [(1, 3), (4, 8), (9, 10)]
    t = np.arange(mask.size) * 1.0
    assert long_spans(t, mask, 2.0) == [(4, 8)]


def test_rest_detector_finds_the_still_spans():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 30.0, 0.01)
    gyro = rng.normal(0.0, 0.0017, (t.size, 3))
    accel = rng.normal(0.0, 0.01, (t.size, 3)) + np.array([0.0, 0.0, -9.80665])
    moving = (t > 10.0) & (t < 20.0)
    gyro[moving] += np.column_stack([0.5 * np.sin(2 * t[moving]), 0 * t[moving], 0 * t[moving]])
    found = spans(rest_mask(t, gyro, accel, CALIBRATION_REST))
    assert len(found) == 2
    (a0, b0), (a1, b1) = found
    assert t[a0] == 0.0 and abs(t[b0 - 1] - 10.0) < 0.6 and abs(t[a1] - 20.0) < 0.6 and b1 == t.size
    # a bias-corrected rate test: a constant rotation passes the std test, not the rate test
    spin = np.tile([0.0, 0.0, 0.2], (t.size, 1)) + gyro * 0
    thr = RestThresholds(window_s=1.0, gyro_std_rad_s=0.005, accel_std_m_s2=0.05, rate_rad_s=0.05)
    assert not rest_mask(t, spin, accel, thr).any()
    assert rest_mask(t, spin, accel, thr, bias_rad_s=np.array([0.0, 0.0, 0.2])).all()
    # the leading rest ends where the motion starts, within a window
    n = leading_rest(t, gyro, accel, RestThresholds(window_s=0.5, gyro_std_rad_s=0.01, accel_std_m_s2=0.2,
                                                    min_span_s=1.0))
    assert 9.4 <= t[n] <= 10.01


def test_rest_noise_density_of_white_noise():
    rng = np.random.default_rng(2)
    fs, density = 100.0, 2e-4
    x = rng.normal(0.0, density * np.sqrt(fs), (60_000, 3)) + 0.01  # a bias does not matter
    assert abs(rest_noise_density(x, fs) / density - 1.0) < 0.03
    assert np.isnan(rest_noise_density(x[:5], fs))


def test_sample_intervals_repeat_the_last():
    np.testing.assert_allclose(sample_intervals(np.array([0.0, 0.1, 0.3, 0.6])), [0.1, 0.2, 0.3, 0.3])
