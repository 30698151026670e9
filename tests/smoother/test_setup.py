"""The per-part setup as the smoother reports it: keyframes end on the last sample, the gyro
density measured over the starting rest, the magnetometer-state rule."""

from __future__ import annotations

import copy

import numpy as np

from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.smoother import SmootherParams, smooth_attitude


def test_short_last_interval_joins_the_previous(sim):
    """A last keyframe interval of a few samples is merged (no stiff tiny factor)."""
    run = sim("fms", 2, 30.03).run  # 3004 samples: 4 after the last 10 Hz keyframe
    res = smooth_attitude(run)
    gaps = np.diff(res.keyframe_t_s)
    assert gaps.min() > 0.05 and abs(res.keyframe_t_s[-1] - run.t_s[-1]) < 1e-9


def test_gyro_noise_from_the_starting_rest(sim):
    """The white noise measured over the first rest; it raises the density only when larger."""
    quiet = sim("static", 3, 120).run
    res = smooth_attitude(quiet)
    assert abs(res.gyro_noise_measured_rad_s_rthz / 1.7e-4 - 1.0) < 0.1  # the simulated density
    assert res.gyro_noise_rad_s_rthz == SmootherParams().gyro_noise_rad_s_rthz  # below the floor: unchanged
    noisy = simulate("static", seed=3, duration_s=25, sensor=SensorModel(gyro_noise_rad_s_rthz=5e-3)).run  # all rest
    res = smooth_attitude(noisy, SmootherParams(rest_gyro_std_rad_s=0.2))  # a rest test that fits this sensor
    assert abs(res.gyro_noise_measured_rad_s_rthz / 5e-3 - 1.0) < 0.1
    assert res.gyro_noise_rad_s_rthz == res.gyro_noise_measured_rad_s_rthz


def test_mag_states_rule(sim, true_calibration):
    """auto: states for an uncalibrated field only (BROAD measured worse with them)."""
    run = copy.deepcopy(sim("fms", 3, 30).run)  # meta is changed below
    cal = true_calibration(run)
    assert np.isfinite(smooth_attitude(run).hard_iron_ut).all()
    assert np.isnan(smooth_attitude(run, calibration=cal).hard_iron_ut).all()
    assert np.isfinite(smooth_attitude(run, SmootherParams(mag_states="on"), calibration=cal).hard_iron_ut).all()
    poor = {"mag": dict(cal["mag"], coverage="poor")}  # calibrate's plane fallback: the hard iron stays open
    assert np.isfinite(smooth_attitude(run, calibration=poor).hard_iron_ut).all()
    run.meta["magnetometer_calibrated"] = True
    assert np.isnan(smooth_attitude(run).hard_iron_ut).all()


def test_bias_nodes_one_state_per_interval():
    from ahrsref.smoother.setup import bias_nodes

    t_kf = np.arange(0.0, 5.05, 0.1)  # 51 keyframes over 5 s
    node, n_nodes, t_node = bias_nodes(t_kf, 1.0)
    assert n_nodes == 6 and node[0] == 0 and node[-1] == 5
    assert (np.diff(node) >= 0).all() and (np.diff(node) <= 1).all()
    np.testing.assert_allclose(t_node, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0], atol=1e-9)
    # every keyframe belongs to the state whose interval holds it
    np.testing.assert_array_equal(node, np.minimum(np.floor(t_kf / 1.0 + 1e-9), 5).astype(int))
