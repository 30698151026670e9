"""The compiled EKF kernel against an independent matrix-form MEKF in plain numpy.

The reference below is written from `ahrsref.filters.ekf`'s module docstring
(6 x 6 Phi = I + F dt, Q, a 3-row H for gravity and a 1-row H for heading,
Joseph-form covariance updates, the G-slave rule, the heading gate and its
re-acquisition), with whole matrices and ``np.linalg`` instead of the kernel's
scalar loops. Both run over the same 20 s of a simulated fms run that holds a
turn (the G-slave engages) and a planted magnet-like field disturbance (the
gate rejects it, and after `MAG_REACQUIRE` rejections takes one again).

And the replay on whole simulated runs: the seed spec per profile, the static bias, G-slave
holding tilt in turns without a speed, a late magnetometer's heading lock.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from ahrsref.datasets.run import Run
from ahrsref.datasets.sensor_model import SensorModel
from ahrsref.datasets.simulate import simulate
from ahrsref.eval.align import body_rates
from ahrsref.filters.ekf import MAG_REACQUIRE, EkfParams, replay
from ahrsref.geometry import G0_M_S2

DECLINATION_DEG = 8.0
#: The planted disturbance: a magnet's field along body y [uT], for 3 s (300 samples > MAG_REACQUIRE).
MAGNET_UT = 30.0
MAGNET_SPAN_S = (8.0, 11.0)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotation(q: np.ndarray) -> np.ndarray:
    """R_nb of a unit quaternion q_nb (w, x, y, z)."""
    w, v = q[0], q[1:]
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * _skew(v)


def _times_exp(q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """q (x) Exp(theta), normalised."""
    ang = float(np.linalg.norm(theta))
    d = np.concatenate([[math.cos(0.5 * ang)], math.sin(0.5 * ang) / ang * theta]) if ang > 1e-12 \
        else np.concatenate([[1.0], 0.5 * theta])
    w, v, dw, dv = q[0], q[1:], d[0], d[1:]
    out = np.concatenate([[w * dw - v @ dv], w * dv + dw * v + np.cross(v, dv)])
    return out / np.linalg.norm(out)


def _joseph(p_cov: np.ndarray, k_gain: np.ndarray, h: np.ndarray, r_cov: np.ndarray) -> np.ndarray:
    """(I - K H) P (I - K H)^T + K R K^T, symmetrised."""
    a = np.eye(6) - k_gain @ h
    out = a @ p_cov @ a.T + k_gain @ r_cov @ k_gain.T
    return 0.5 * (out + out.T)


def _reference(gyro: np.ndarray, f_b: np.ndarray, mag_b: np.ndarray, dt: np.ndarray, speed_m_s: float,
               q0: np.ndarray, b0: np.ndarray, p: EkfParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The MEKF of the module docstring, matrix by matrix: (q, b, sigma) per sample and event counts."""
    n = gyro.shape[0]
    q_out, b_out, s_out = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3))
    q, b = q0.copy(), b0.copy()
    p_cov = np.diag([p.initial_attitude_sigma_rad ** 2] * 3 + [p.initial_bias_sigma_rad_s ** 2] * 3)
    decl = math.radians(DECLINATION_DEG)
    e_down = np.array([0.0, 0.0, 1.0])
    count = {"gslave": 0, "gated": 0, "reacquired": 0}
    rejected = 0
    for k in range(n):
        q_out[k], b_out[k], s_out[k] = q, b, np.sqrt(np.diag(p_cov)[:3])
        omega = gyro[k] - b
        # gravity: the unit specific force, centripetal term removed, against h = -R^T e_down
        r_nb = _rotation(q)
        f = f_b[k] - np.cross(omega, [speed_m_s, 0.0, 0.0])
        sigma = p.sigma_accel_rad
        if p.gslave and (abs(np.linalg.norm(f) - G0_M_S2) > p.gslave_accel_m_s2
                         or np.linalg.norm(omega) > p.gslave_rate_rad_s):
            sigma *= p.gslave_factor
            count["gslave"] += 1
        h_pred = -r_nb.T @ e_down
        h = np.hstack([_skew(h_pred), np.zeros((3, 3))])
        r_cov = sigma ** 2 * np.eye(3)
        k_gain = p_cov @ h.T @ np.linalg.inv(h @ p_cov @ h.T + r_cov)
        dx = k_gain @ (f / np.linalg.norm(f) - h_pred)
        p_cov = _joseph(p_cov, k_gain, h, r_cov)
        q, b = _times_exp(q, dx[:3]), b + dx[3:]
        # heading: the field's azimuth from magnetic north, H = [e_z^T R, 0], gated
        r_nb = _rotation(q)
        m_n = r_nb @ mag_b[k]
        az = (math.atan2(m_n[1], m_n[0]) - decl + math.pi) % (2.0 * math.pi) - math.pi
        h = np.hstack([r_nb[2], np.zeros(3)])[None, :]
        s = float((h @ p_cov @ h.T)[0, 0]) + p.sigma_mag_rad ** 2
        if az ** 2 <= p.mag_gate_sigmas ** 2 * s or rejected >= MAG_REACQUIRE:
            count["reacquired"] += az ** 2 > p.mag_gate_sigmas ** 2 * s
            k_gain = p_cov @ h.T / s
            dx = k_gain[:, 0] * (0.0 - az)
            p_cov = _joseph(p_cov, k_gain, h, np.array([[p.sigma_mag_rad ** 2]]))
            q, b = _times_exp(q, dx[:3]), b + dx[3:]
            omega = gyro[k] - b  # the kernel's propagation sees the bias of a taken heading update
            rejected = 0
        else:
            rejected += 1
            count["gated"] += 1
        # propagation: q <- q (x) Exp(omega dt), P <- Phi P Phi^T + Q
        q = _times_exp(q, omega * dt[k])
        f_err = np.zeros((6, 6))
        f_err[:3, :3], f_err[:3, 3:] = -_skew(omega), -np.eye(3)
        phi = np.eye(6) + f_err * dt[k]
        q_noise = np.diag([p.gyro_noise_rad_s_rthz ** 2 * dt[k]] * 3 + [p.gyro_bias_rw_rad_s_rts ** 2 * dt[k]] * 3)
        p_cov = phi @ p_cov @ phi.T + q_noise
    return q_out, b_out, s_out, count


@pytest.fixture(scope="module")
def disturbed_turn() -> Run:
    """20 s (2000 samples) of an fms run from 25 s, through its first turn, no hard or soft iron, a
    nominal forward speed (no speed table), and a magnet near the sensor for 3 s."""
    sensor = SensorModel(hard_iron_ut=(0.0, 0.0, 0.0), soft_iron_distortion=tuple(map(tuple, np.eye(3))),
                         declination_deg=DECLINATION_DEG)
    part = simulate("fms", seed=11, duration_s=60.0, sensor=sensor).run.slice(2500, 4500)
    mag = part.mag.copy()
    t_rel = mag["t"].to_numpy() - part.t_s[0]
    mag.loc[(t_rel >= MAGNET_SPAN_S[0]) & (t_rel < MAGNET_SPAN_S[1]), "my"] += MAGNET_UT
    assert part.meta.get("gyro_sample_covers", "next_interval") == "next_interval"
    return Run(imu=part.imu, meta=dict(part.meta), mag=mag, aiding={})


def test_kernel_equals_a_matrix_form_mekf(disturbed_turn: Run):
    run = disturbed_turn
    p = dataclasses.replace(EkfParams(), declination_deg=DECLINATION_DEG)
    res = replay(run, p)
    t = run.t_s
    assert t.size == 2000 and res.sigma_rad[0] == pytest.approx([p.initial_attitude_sigma_rad] * 3, abs=0.0)
    # the same inputs as the replay: gyro samples cover [t_k, t_k+1], the field at the IMU times
    dt = np.append(np.diff(t), t[-1] - t[-2])
    mag_b = np.column_stack([np.interp(t, run.mag["t"].to_numpy(), run.mag[c].to_numpy()) for c in ("mx", "my", "mz")])
    q, b, s, count = _reference(run.omega_b_rad_s, run.f_b_m_s2, mag_b, dt, float(run.meta["nominal_speed_m_s"]),
                                res.q_nb_wxyz[0], res.gyro_bias_rad_s[0], p)
    # every branch ran: G-slave in the turn, the gate on the magnet, a re-acquisition within it
    assert count["gslave"] > 100 and count["gated"] >= MAG_REACQUIRE and count["reacquired"] >= 1, count
    # attitude difference as a rotation angle [rad]: 2 |vec(q_ref^-1 (x) q)|
    dq_vec = (q[:, :1] * res.q_nb_wxyz[:, 1:] - res.q_nb_wxyz[:, :1] * q[:, 1:]
              - np.cross(q[:, 1:], res.q_nb_wxyz[:, 1:]))
    assert 2.0 * np.abs(np.linalg.norm(dq_vec, axis=1)).max() < 1e-10
    assert np.abs(res.gyro_bias_rad_s - b).max() < 1e-10  # rad/s
    assert np.abs(res.sigma_rad - s).max() < 1e-10  # rad
    # and the filter is a filter: tilt sigma well below its start after 20 s
    assert (res.sigma_rad[-1, :2] < 0.2 * p.initial_attitude_sigma_rad).all()


@pytest.mark.parametrize(("profile", "condition"), [("static", "I"), ("kinematic", "I"), ("fms", "I"), ("fms", "II")])
def test_ekf_meets_the_seed_spec(sim, true_calibration, errors_deg, profile: str, condition: str):
    run = sim(profile, 5, condition=condition).run
    e = errors_deg(replay(run, calibration=true_calibration(run)).q_nb_wxyz, run)[run.t_s > 30.0]
    mx = np.abs(e).max(axis=0)
    assert mx[0] < 1.0 and mx[1] < 1.0 and mx[2] < 3.0, mx


def test_static_bias_converges(sim, true_calibration):
    s = sim("static", 6)
    res = replay(s.run, calibration=true_calibration(s.run))
    truth = s.gyro_bias_rad_s + s.earth_rate_b_rad_s
    err_deg_h = np.degrees(np.abs(res.gyro_bias_rad_s[-1000:] - truth[-1000:]).mean(axis=0)) * 3600
    assert (err_deg_h < 30.0).all(), err_deg_h  # from a 100 deg/h turn-on bias per axis


def test_gslave_keeps_tilt_in_turns_without_a_speed(sim, true_calibration, errors_deg):
    run = sim("fms", 21).run
    qt = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    turn = np.abs(np.degrees(body_rates(run.t_s, qt)[:, 2])) > 1.0
    roll = {}
    for gs in (False, True):
        p = dataclasses.replace(EkfParams(), gslave=gs, use_speed=False)
        roll[gs] = float(np.sqrt(np.mean(errors_deg(replay(run, p, true_calibration(run)).q_nb_wxyz,
                                                    run)[turn, 0] ** 2)))
    assert roll[False] > 0.5 and roll[True] < 0.25, roll  # the centripetal term tilts it, G-slave holds


def test_late_magnetometer_heading_recovers(sim, true_calibration, errors_deg):
    """A field that starts at 100 s: the filter starts level with an open heading and
    locks on when the field comes (it used to start from a field extrapolated back)."""
    run = copy.deepcopy(sim("fms", 1).run)
    run.mag = run.mag[run.mag["t"] >= 100.0].reset_index(drop=True)
    with pytest.warns(Warning, match="covers"):
        res = replay(run, calibration=true_calibration(run))
    e = errors_deg(res.q_nb_wxyz, run)
    late = run.t_s > 120.0
    assert np.sqrt(np.mean(e[late, 2] ** 2)) < 1.0
