"""Inertial calibration: the six-position accelerometer fit and the gyro bias from rest."""

from __future__ import annotations

import numpy as np

from ahrsref.calibration import calibrate
from ahrsref.calibration.inertial import rest_spans
from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.geometry import G0_M_S2

MG = 1e-3 * G0_M_S2


def test_six_position_accelerometer_and_gyro_bias():
    sensor = SensorModel(accel_scale_error=(0.003, -0.002, 0.004))
    s = simulate("sixpos", seed=7, sensor=sensor)
    res = calibrate(s.run)
    acc = res.accel
    assert acc.estimable and acc.positions == 6
    true_b = np.asarray(s.run.meta["simulation"]["accel_bias_m_s2"])
    assert np.abs(acc.bias_m_s2 - true_b).max() < 0.3 * MG, (acc.bias_m_s2 - true_b) / MG
    assert np.abs(acc.scale_error - np.asarray(sensor.accel_scale_error)).max() < 1e-3
    # gyro: within 3 sigma of the truth over the rest samples (bias + the Earth rate seen there)
    spans = rest_spans(s.run.t_s, s.run.imu[["gx", "gy", "gz"]].to_numpy(), s.run.f_b_m_s2)
    idx = np.concatenate([np.arange(a, b) for a, b in spans])
    truth = (s.gyro_bias_rad_s + s.earth_rate_b_rad_s)[idx].mean(axis=0)
    assert res.gyro is not None
    assert (np.abs(res.gyro.bias_rad_s - truth) <= 3 * res.gyro.sigma_rad_s).all()
    assert (res.gyro.sigma_rad_s < np.radians(5.0 / 3600)).all()  # a real estimate: under 5 deg/h (bias ~100)
