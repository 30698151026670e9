"""The sigma widened by the run's own evidence covers errors the graph's noise model leaves out.

Each case injects one error source into a simulated run with the true
calibration: a magnetic disturbance passing by, linear accelerations the
smoother does not know (no speed source on the land-vehicle run), and a 2 %
gyro scale error. The marginal sigma alone misses them; the widened one covers
them without being absurdly wide.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ahrsref.datasets.sensor_model import SensorModel
from ahrsref.datasets.simulate import simulate
from ahrsref.geometry import quat_conjugate, quat_from_euler_zyx, quat_rotate
from ahrsref.smoother import SmootherParams, smooth
from ahrsref.smoother.uncertainty import field_nav, heading_residual, tan_dip, tilt_residual, windowed_rms


def _coverage(err_deg: np.ndarray, sigma_rad: np.ndarray, k: float = 3.0) -> np.ndarray:
    return np.mean(np.abs(err_deg) <= k * np.degrees(sigma_rad), axis=0)


def test_residuals_and_their_windowed_rms():
    t = np.arange(0.0, 60.0, 0.01)
    q = np.tile(quat_from_euler_zyx(0.4, 0.1, -0.2), (t.size, 1))
    m_n = np.array([20.0, 0.0, 40.0])
    m_b = quat_rotate(quat_conjugate(q), m_n)
    f_b = quat_rotate(quat_conjugate(q), [0.0, 0.0, -9.80665])
    covered = np.ones(t.size, dtype=bool)
    np.testing.assert_allclose(heading_residual(field_nav(t, q, m_b, 1.0), covered, 0.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(tan_dip(field_nav(t, q, m_b, 1.0), covered), 2.0, rtol=1e-9)  # 40 down / 20 north
    # magnetic north 5 deg east of true north: a residual of 5 deg against declination 0
    m_rot = quat_rotate(quat_conjugate(q), quat_rotate(quat_from_euler_zyx(np.radians(5.0), 0.0, 0.0), m_n))
    np.testing.assert_allclose(np.degrees(heading_residual(field_nav(t, q, m_rot, 1.0), covered, 0.0)), 5.0,
                               atol=1e-9)
    np.testing.assert_allclose(tilt_residual(t, q, f_b, 1.5), 0.0, atol=1e-7)
    e = np.where(t < 30.0, 0.02, np.nan)  # a constant residual, then no field: held
    np.testing.assert_allclose(windowed_rms(t, e, 5.0), 0.02, atol=1e-12)


def test_a_magnetic_disturbance_is_covered(sim, true_calibration, errors_deg):
    s = sim("fms", 5)
    run = copy.deepcopy(s.run)
    t = run.t_s
    q_true = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    # 12 uT toward east around t = 60 s (a steel structure passed by), seen through the soft iron
    bump_n = np.exp(-0.5 * ((t - 60.0) / 8.0) ** 2)[:, None] * np.array([0.0, 12.0, 0.0])
    distortion = np.linalg.inv(np.asarray(run.meta["simulation"]["soft_iron"]))
    run.mag[["mx", "my", "mz"]] += quat_rotate(quat_conjugate(q_true), bump_n) @ distortion.T
    res = smooth(run, calibration=true_calibration(run), model="attitude")  # the magnetometer-only reference
    span = (t > 40.0) & (t < 80.0)
    err = errors_deg(res.q_nb_wxyz, run)[span]
    rms_heading = float(np.sqrt(np.mean(err[:, 2] ** 2)))
    assert rms_heading > 1.0  # the disturbance does bend the heading
    assert _coverage(err, res.sigma_rpy_rad[span])[2] >= 0.95
    assert _coverage(err, res.sigma_marginal_rpy_rad[span])[2] < 0.5  # the marginal alone misses it
    assert np.degrees(np.median(res.sigma_rpy_rad[span, 2])) < 6.0 * rms_heading  # not absurdly wide
    # away from the disturbance the heading sigma stays near the undisturbed level
    calm = t > 140.0
    assert np.median(res.sigma_rpy_rad[calm, 2]) < 0.2 * np.median(res.sigma_rpy_rad[span, 2])


def test_unknown_linear_accelerations_are_covered(sim, true_calibration, errors_deg):
    run = copy.deepcopy(sim("kinematic", 5).run)
    run.aiding.pop("speed")
    run.meta.pop("nominal_speed_m_s")
    res = smooth(run, calibration=true_calibration(run), model="attitude")
    moving = run.t_s > 10.0
    err = errors_deg(res.q_nb_wxyz, run)[moving]
    assert np.sqrt(np.mean(err[:, 1] ** 2)) > 1.0  # pitch bent by the accelerations
    assert (_coverage(err, res.sigma_rpy_rad[moving])[:2] >= 0.95).all()
    assert _coverage(err, res.sigma_marginal_rpy_rad[moving])[1] < 0.5


def test_a_mis_scaled_gyro_is_covered(true_calibration, errors_deg):
    scale = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.02))
    run = simulate("kinematic", seed=5, sensor=SensorModel(gyro_scale_misalignment=scale)).run
    res = smooth(run, calibration=true_calibration(run))
    moving = run.t_s > 10.0
    err = errors_deg(res.q_nb_wxyz, run)[moving]
    assert _coverage(err, res.sigma_rpy_rad[moving])[2] >= 0.95
    assert _coverage(err, res.sigma_marginal_rpy_rad[moving])[2] < 0.9


def test_an_accelerometer_bias_is_covered(sim, true_calibration, errors_deg):
    """A 3 mg bias on the forward accelerometer of a static run, from a sensor declared at 2 mg:
    the attitude model cannot see it (no residual shows it), the pitch errs by about b / g = 0.17
    deg and the heading by its coupling through the dip. The accelerometer-bias term covers both
    within 3 sigma; without it the sigma misses the pitch."""
    run = copy.deepcopy(sim("static", 5, 120.0).run)
    run.imu["ax"] += 3e-3 * 9.80665
    cover = {}
    for b in (2e-3 * 9.80665, 0.0):
        res = smooth(run, SmootherParams(accel_bias_sigma_m_s2=b), true_calibration(run), model="attitude")
        err = errors_deg(res.q_nb_wxyz, run)
        cover[b > 0] = _coverage(err, res.sigma_rpy_rad)
        if b > 0:
            assert abs(float(np.mean(err[:, 1]))) > 0.12  # the bias does tilt the solution
            # and not absurdly wide: under 0.3 deg of pitch, 0.6 deg of heading
            assert np.degrees(np.median(res.sigma_rpy_rad[:, 1])) < 0.3
            assert np.degrees(np.median(res.sigma_rpy_rad[:, 2])) < 0.6
    assert cover[True][1] >= 0.95 and cover[True][2] >= 0.95, cover
    assert cover[False][1] < 0.5, cover


def test_the_variance_factor_sharpens_a_clean_run(sim, true_calibration, errors_deg):
    """On a clean simulated run the residuals are far inside the noise floors: the variance factor
    brings the heading sigma down from the floors' 0.18 deg to what the run supports, still
    covering the error."""
    run = sim("fms", 5).run
    res = smooth(run, calibration=true_calibration(run), model="attitude")
    off = smooth(run, SmootherParams(evidence_window_s=0.0), true_calibration(run), model="attitude")
    err = errors_deg(res.q_nb_wxyz, run)
    assert np.median(res.sigma_marginal_rpy_rad[:, 2]) < 0.3 * np.median(off.sigma_rpy_rad[:, 2])
    assert _coverage(err, res.sigma_rpy_rad)[2] >= 0.95


@pytest.mark.parametrize("window_s", [0.0])
def test_evidence_off_keeps_the_marginals(sim, true_calibration, window_s: float):
    run = sim("fms", 5, 60.0).run
    res = smooth(run, SmootherParams(evidence_window_s=window_s), true_calibration(run))
    assert res.sigma_marginal_rpy_rad is None and np.isfinite(res.sigma_rpy_rad).all()


def test_a_vertical_field_leaves_the_heading_unknown(sim, true_calibration):
    """A field with no horizontal part gives no heading: sigma_yaw 180 deg and a warning, not a
    small sigma on a meaningless heading."""
    from ahrsref.errors import AhrsrefWarning

    run = copy.deepcopy(sim("fms", 1, 30.0).run)
    q = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    m_b = quat_rotate(quat_conjugate(q), np.array([0.0, 0.0, 45.0]))
    run.mag = run.mag.iloc[: len(run.imu)].copy()
    run.mag["t"] = run.t_s
    run.mag[["mx", "my", "mz"]] = m_b
    with pytest.warns(AhrsrefWarning, match="no horizontal component"):
        res = smooth(run, SmootherParams(mag_states="off"), model="attitude")
    assert np.allclose(res.sigma_rpy_rad[:, 2], np.pi)


def test_a_relative_heading_carries_the_gyro_scale_error():
    """No magnetometer and a 0.5 % gyro scale error on a tumbling run: the heading drifts with the
    rotation; the relative sigma's scale term covers it, the gyro's noise and bias walk alone do not."""
    from ahrsref.geometry import quat_multiply, wrap_angle_deg

    scale = ((0.005, 0.0, 0.0), (0.0, 0.005, 0.0), (0.0, 0.0, 0.005))
    run = simulate("tumble", seed=5, duration_s=60.0, sensor=SensorModel(gyro_scale_misalignment=scale)).run
    run.mag = None
    q_true = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    cover = {}
    for k in (0.005, 0.0):
        res = smooth(run, SmootherParams(relative_scale_sigma=k), model="attitude")
        e = quat_multiply(res.q_nb_wxyz, quat_conjugate(q_true))
        e = np.where(e[:, :1] < 0, -e, e)
        heading = np.degrees(2.0 * np.arctan2(e[:, 3], e[:, 0]))  # about the vertical, against the start
        heading = wrap_angle_deg(heading - heading[0])
        cover[k] = float(np.mean(np.abs(heading) <= 3.0 * np.degrees(res.sigma_rpy_rad[:, 2])))
    assert cover[0.005] >= 0.95 and cover[0.0] < 0.9, cover


def test_a_poor_coverage_calibration_keeps_the_soft_iron_term(sim, errors_deg):
    """The fms run's own magnetometer fit is the plane fallback (coverage poor: the run stays
    within +-30 deg of level), whose soft iron is only the in-plane shape: 2-3 deg of heading
    error remain. Given as a calibration, it must not take the uncalibrated soft-iron term out of
    the sigma (it did: 0.22 deg of median sigma_yaw, 0 % within 3 sigma)."""
    from ahrsref.calibration import calibrate

    run = sim("fms", 21).run
    fit = calibrate(run).mag
    assert fit.coverage == "poor"
    cal = {"mag": {"hard_iron_uT": fit.hard_iron_ut.tolist(), "soft_iron": fit.soft_iron.tolist(),
                   "coverage": fit.coverage}}
    res = smooth(run, calibration=cal, model="attitude")
    err = errors_deg(res.q_nb_wxyz, run)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) > 1.0  # the plane fit does leave a heading error
    assert _coverage(err, res.sigma_rpy_rad)[2] >= 0.95
    # the same fit declared good is trusted: the term is gone, the sigma far narrower
    good = smooth(run, calibration={"mag": cal["mag"] | {"coverage": "good"}}, model="attitude")
    assert np.median(good.sigma_rpy_rad[:, 2]) < 0.5 * np.median(res.sigma_rpy_rad[:, 2])
