"""Simulator self-consistency: kinematics, noise levels, specific force, centripetal term,
the magnetometer model, the turn-on gyro bias size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ahrsref.datasets.simulate import FMS_SPEED_M_S, SensorModel, simulate
from ahrsref.geometry import (
    G0_M_S2,
    integrate_body_rate,
    quat_angle,
    quat_conjugate,
    quat_multiply,
    quat_to_euler_zyx,
    quat_to_matrix,
    quat_to_rotvec,
)


def quats(df) -> np.ndarray:
    return df[["qw", "qx", "qy", "qz"]].to_numpy()


@pytest.mark.parametrize("profile", ["fms", "kinematic", "static"])
def test_noise_free_rate_integrates_to_truth(sim, profile: str):
    s = sim(profile, 1, 180.0)
    q_true = quats(s.run.attitude["truth"])
    q_int = integrate_body_rate(q_true[0], s.omega_b_rad_s[:-1], 0.01)
    err_deg = np.degrees(quat_angle(quat_multiply(quat_conjugate(q_true), q_int)))
    assert err_deg.max() < 0.01, err_deg.max()
    # and it moved: the check is not trivially met by a still body
    assert np.degrees(quat_angle(quat_multiply(quat_conjugate(q_true[0]), q_true))).max() > 25.0


def test_gyro_noise_drift_matches_density():
    """Integrating gyro - bias - Earth rate drifts like N_g sqrt(T) (3 axes: sqrt(3) N_g sqrt(T))."""
    model = SensorModel()
    t_end = 180.0
    errs = []
    for seed in range(8):
        sim = simulate("fms", seed=100 + seed, duration_s=t_end, sensor=model)
        gyro = sim.run.omega_b_rad_s - sim.gyro_bias_rad_s - sim.earth_rate_b_rad_s
        q_true = quats(sim.run.attitude["truth"])
        q_int = integrate_body_rate(q_true[0], gyro[:-1], 0.01)
        errs.append(np.linalg.norm(quat_to_rotvec(quat_multiply(quat_conjugate(q_true[-1]), q_int[-1]))))
    predicted = math.sqrt(3.0) * model.gyro_noise_rad_s_rthz * math.sqrt(t_end)
    ratio = math.sqrt(np.mean(np.square(errs))) / predicted
    assert 0.5 < ratio < 2.0, ratio


@pytest.mark.parametrize("profile", ["kinematic", "fms", "static"])
def test_accelerometer_is_specific_force(sim, profile: str):
    """accel - b_a = R_nb^T (a_n - g_n) within noise, a_n from differentiating the velocity."""
    s = sim(profile, 2, 120.0)
    dt = 0.01
    a_n = np.gradient(s.v_n_m_s, dt, axis=0)
    g_n = np.array([0.0, 0.0, G0_M_S2])
    r_nb = quat_to_matrix(quats(s.run.attitude["truth"]))
    expected = np.einsum("nji,nj->ni", r_nb, a_n - g_n)
    resid = (s.run.f_b_m_s2 - s.accel_bias_m_s2 - expected)[2:-2]
    sigma = s.sensor.accel_noise_m_s2_rthz * math.sqrt(100.0)
    assert np.all(np.abs(resid.mean(axis=0)) < 5 * sigma / math.sqrt(len(resid)))
    np.testing.assert_allclose(resid.std(axis=0), sigma, rtol=0.05)


def test_fms_turn_shows_centripetal_term(fms_sim):
    run = fms_sim.run
    q = quats(run.attitude["truth"])
    yaw = np.unwrap(quat_to_euler_zyx(q)[:, 0])
    r_rate = np.gradient(yaw, 0.01)  # yaw rate from truth, independent of the gyro
    r_nb = quat_to_matrix(q)
    gravity_part = -np.einsum("nji,j->ni", r_nb, [0.0, 0.0, G0_M_S2])
    lateral = (run.f_b_m_s2 - fms_sim.accel_bias_m_s2 - gravity_part)[:, 1]
    kernel = np.ones(100) / 100.0  # 1 s mean beats the noise down
    lateral = np.convolve(lateral, kernel, mode="same")
    expected = FMS_SPEED_M_S * np.abs(r_rate).max()
    assert expected > 0.2  # |omega x v| at 16 knots in a 30 deg heading change
    assert abs(np.abs(lateral[100:-100]).max() / expected - 1.0) < 0.05
    # heading changes by +30 deg (condition I) and comes back
    assert abs(np.degrees(yaw[9000] - yaw[0]) - 30.0) < 0.5
    assert abs(np.degrees(yaw[-1] - yaw[0])) < 0.5


def test_magnetometer_model_and_calibration_truth(fms_sim):
    run = fms_sim.run
    sim_meta = run.meta["simulation"]
    raw = run.mag[["mx", "my", "mz"]].to_numpy()
    cal = (raw - np.array(sim_meta["hard_iron_uT"])) @ np.array(sim_meta["soft_iron"]).T
    norm = np.linalg.norm(cal, axis=1)
    assert abs(norm.mean() - 50.0) < 0.05 and norm.std() < 0.5
    assert np.linalg.norm(raw - cal, axis=1).min() > 10.0  # raw really carries the hard iron
    # calibrated field in nav is the configured one: north and 60 deg down
    r_nb = quat_to_matrix(quats(run.attitude["truth"]))
    m_n = np.einsum("nij,nj->ni", r_nb, cal).mean(axis=0)
    assert abs(np.degrees(np.arctan2(m_n[2], m_n[0])) - 60.0) < 0.1 and abs(m_n[1]) < 0.1


def test_gyro_bias_is_of_table_1_size():
    biases = np.array([simulate("fms", seed=s, duration_s=5).gyro_bias_rad_s[0] for s in range(20)])
    rms_deg_h = np.degrees(np.sqrt(np.mean(biases**2))) * 3600
    assert 60 < rms_deg_h < 140
