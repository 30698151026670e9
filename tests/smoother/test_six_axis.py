"""6-axis runs (no magnetometer): a relative heading carried by the gyro from a yaw-only gauge
prior; roll and pitch as with the field, the heading right up to a constant, its sigma growing
from zero and covering the error; windows hand the heading over; a BROAD trial."""

from __future__ import annotations

import copy
from pathlib import Path

import gtsam
import numpy as np
import pytest

from ahrsref.calibration.model import as_calibration
from ahrsref.datasets.broad import import_broad
from ahrsref.eval.metrics import errors_deg as track_errors_deg
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.smoother import SmootherParams, smooth, smooth_attitude, smooth_nav
from ahrsref.smoother.attitude import part_setup
from ahrsref.smoother.heading import GAUGE_SIGMA_RAD, yaw_prior_rot3


def _six_axis(run):
    r6 = copy.deepcopy(run)
    r6.mag = None
    return r6


def _rp_rms_diff_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    d = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q_a) - quat_to_euler_zyx(q_b)))
    return np.sqrt(np.mean(d[:, 1:] ** 2, axis=0))  # pitch, roll


def _offset_removed(err_yaw_deg: np.ndarray) -> np.ndarray:
    offset = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(err_yaw_deg)))))
    return wrap_angle_deg(err_yaw_deg - offset)


def test_yaw_prior_is_tight_about_the_nav_vertical_only():
    """GTSAM perturbs on the right (R0 Exp(xi)): the tight direction is R0^T e_z."""
    r0 = gtsam.Rot3.Ypr(0.7, 0.4, -0.9)
    f = yaw_prior_rot3(0, r0.matrix(), GAUGE_SIGMA_RAD)
    angle = 1e-3  # rad

    def cost(r) -> float:
        v = gtsam.Values()
        v.insert(0, r)
        return float(f.error(v))

    about_vertical = gtsam.Rot3.Rz(angle).compose(r0)  # a nav-frame rotation about down
    about_north = gtsam.Rot3.Rx(angle).compose(r0)
    assert cost(about_vertical) == pytest.approx(0.5 * (angle / GAUGE_SIGMA_RAD) ** 2, rel=1e-3)
    assert cost(about_north) < 1e-6


def test_fms_without_magnetometer(sim, true_calibration, errors_deg):
    run = sim("fms", 3).run
    nine = smooth_attitude(run, calibration=true_calibration(run))
    res = smooth_attitude(_six_axis(run), calibration=true_calibration(run))
    assert res.heading_reference == "relative" and nine.heading_reference == "magnetic"
    assert (_rp_rms_diff_deg(res.q_nb_wxyz, nine.q_nb_wxyz) < 0.1).all()
    e_yaw = _offset_removed(errors_deg(res.q_nb_wxyz, run)[:, 2])
    assert np.sqrt(np.mean(e_yaw**2)) < 0.5  # deg, after the constant offset
    sig = np.degrees(res.sigma_rpy_rad[:, 2])
    assert sig[0] < 0.01  # the gauge: near zero at the start
    quarters = sig[np.linspace(0, sig.size - 1, 5).astype(int)]
    assert (np.diff(quarters) > 0).all(), quarters  # grows with time
    # the offset taken at the start (where sigma is ~0): the error relative to the start is covered
    e_rel = wrap_angle_deg(errors_deg(res.q_nb_wxyz, run)[:, 2] - errors_deg(res.q_nb_wxyz, run)[0, 2])
    assert np.mean(np.abs(e_rel) <= 3 * sig + 0.01) >= 0.95
    assert np.mean(np.abs(e_yaw) <= 3 * sig + 0.01) >= 0.95
    assert not np.isfinite(res.hard_iron_ut).any()


def test_nav_model_without_magnetometer(sim, true_calibration):
    """The navigation model as `auto` uses it: no speed source (hand-held or lab data)."""
    run = copy.deepcopy(sim("fms", 3, 60).run)
    run.aiding.pop("speed", None)
    run.meta.pop("nominal_speed_m_s", None)
    nine = smooth_nav(run, calibration=true_calibration(run))
    res = smooth_nav(_six_axis(run), calibration=true_calibration(run))
    assert res.model == "nav" and res.heading_reference == "relative"
    assert (_rp_rms_diff_deg(res.q_nb_wxyz, nine.q_nb_wxyz) < 0.1).all()
    assert np.degrees(res.sigma_rpy_rad[0, 2]) < 0.01 < np.degrees(res.sigma_rpy_rad[-1, 2])


def test_starting_rest_ends_where_the_slow_turn_begins(sim, true_calibration):
    """fms turns 30 deg from t = 30 s at up to 1.9 deg/s, every 0.5 s window steady: with a
    relative heading the rest (whose mean becomes a tight bias prior) stops at the turn, and
    its vertical bias is within 3 sigma of the truth; with a field the detector is unchanged."""
    run = sim("fms", 3).run
    p = SmootherParams()
    six = part_setup(_six_axis(run), p, as_calibration(true_calibration(run)), None)
    nine = part_setup(run, p, as_calibration(true_calibration(run)), None)
    t_rest = six.t_kf[0] + six.n_rest / six.streams.sample_rate_hz
    assert 25.0 < t_rest <= 31.0, t_rest  # s
    assert nine.n_rest / nine.streams.sample_rate_hz > 179.0  # s; std-only: the whole run (an initial value only)
    true_bz = run.meta["simulation"]["gyro_bias0_rad_s"][2]
    assert abs(six.bias0_rad_s[2] - true_bz) < 3 * six.bias0_sigma_rad_s


def test_windows_hand_the_heading_over(sim, true_calibration, errors_deg):
    """Three 80 s windows: the heading stays continuous (one constant offset for the whole
    run) and its sigma keeps growing across the windows."""
    run = _six_axis(sim("fms", 3).run)
    whole = smooth_attitude(run, calibration=true_calibration(run))
    parts = smooth_attitude(run, SmootherParams(window_s=80.0, window_overlap_s=20.0),
                            calibration=true_calibration(run))
    e_yaw = _offset_removed(errors_deg(parts.q_nb_wxyz, run)[:, 2])
    assert np.sqrt(np.mean(e_yaw**2)) < 0.5
    jumps = np.abs(np.diff(np.degrees(quat_to_euler_zyx(parts.q_nb_wxyz)[:, 0])))
    assert np.max(np.minimum(jumps, 360 - jumps)) < 1.0  # deg per sample: no jump at the stitches
    sig = np.degrees(parts.sigma_rpy_rad[:, 2])
    assert sig[0] < 0.01 and sig[-1] > sig[sig.size // 2] > sig[sig.size // 4]
    assert sig[-1] == pytest.approx(np.degrees(whole.sigma_rpy_rad[-1, 2]), rel=0.5)


def test_broad_trial_without_magnetometer(broad_dir: Path):
    """BROAD trial 21 (fast combined motion), nav model: roll/pitch within 0.1 deg of the
    9-axis result (measured: inclination 0.023 deg RMS apart)."""
    src = broad_dir / "21_undisturbed_fast_combined.hdf5"
    if not src.is_file():
        pytest.skip(f"{src} absent")
    run = import_broad(src)
    nine = smooth(run)
    res = smooth(_six_axis(run))
    assert res.heading_reference == "relative"
    incl = track_errors_deg(res.q_nb_wxyz, nine.q_nb_wxyz)["inclination"]
    assert np.sqrt(np.mean(incl**2)) < 0.1
    assert (_rp_rms_diff_deg(res.q_nb_wxyz, nine.q_nb_wxyz) < 0.1).all()


def test_relative_sigma_never_falls_across_windows(sim, true_calibration):
    """60 s windows: sigma_yaw (the uncertainty against the start) does not drop at the stitches."""
    run = _six_axis(sim("fms", 3).run)
    res = smooth_attitude(run, SmootherParams(window_s=60.0, window_overlap_s=15.0), true_calibration(run))
    sig = res.sigma_rpy_rad[:, 2]
    assert np.isfinite(sig).all() and (np.diff(sig) >= 0.0).all()
    assert np.degrees(sig[-1]) > 1.0
