"""DVL and position-fix factors (smoother/aiding.py) and the aided navigation model."""

from __future__ import annotations

import warnings
from dataclasses import replace

import gtsam
import numpy as np
import pytest

from ahrsref.calibration.model import as_calibration
from ahrsref.datasets.run import Run
from ahrsref.datasets.sensor_model import SensorModel
from ahrsref.datasets.simulate import Simulation, simulate
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.pipelines.simulate import true_calibration
from ahrsref.smoother import smooth
from ahrsref.smoother.aiding import dvl_error, local_north_east
from ahrsref.smoother.keys import X
from ahrsref.smoother.nav import choose_model, nav_inputs, solve_nav
from ahrsref.smoother.params import SmootherParams

SPAN = (100.0, 250.0)  # [s] the disturbed field


def test_dvl_jacobians_match_numerical_derivatives() -> None:
    rng = np.random.default_rng(4)
    r_nb = gtsam.Rot3.Expmap(rng.normal(0, 1, 3)).matrix()
    r_bd = gtsam.Rot3.Expmap(rng.normal(0, 0.5, 3)).matrix()
    v_n, lever, omega, z = rng.normal(0, 2, 3), rng.normal(0, 0.5, 3), rng.normal(0, 0.3, 3), rng.normal(0, 1, 3)
    e0, h_pose, h_v = dvl_error(r_nb, v_n, r_bd, lever, omega, z)
    eps = 1e-6
    num_pose = np.zeros((3, 6))
    num_v = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        r_pert = (gtsam.Rot3(r_nb) * gtsam.Rot3.Expmap(d)).matrix()  # right perturbation, as Pose3 retract
        num_pose[:, i] = (dvl_error(r_pert, v_n, r_bd, lever, omega, z)[0] - e0) / eps
        num_v[:, i] = (dvl_error(r_nb, v_n + d, r_bd, lever, omega, z)[0] - e0) / eps
    np.testing.assert_allclose(h_pose, num_pose, atol=1e-5)  # translation columns: zero
    np.testing.assert_allclose(h_v, num_v, atol=1e-5)
    # and the model itself: a DVL reading built as R_bd^T (v_b + omega x r) has zero residual
    z_true = r_bd.T @ (r_nb.T @ v_n + np.cross(omega, lever))
    np.testing.assert_allclose(dvl_error(r_nb, v_n, r_bd, lever, omega, z_true)[0], 0.0, atol=1e-12)


def test_local_north_east_metres_per_degree() -> None:
    ne = local_north_east(np.array([45.0, 45.001, 45.0]), np.array([10.0, 10.0, 10.001]))
    assert ne[1, 0] == pytest.approx(111.13, abs=0.05)  # 1 mdeg of latitude at 45 deg
    assert ne[2, 1] == pytest.approx(78.85, abs=0.05)   # 1 mdeg of longitude there


@pytest.fixture(scope="module")
def sim() -> Simulation:
    sensor = SensorModel(position_interval_s=60.0, dvl_dropouts_per_h=0.0)
    return simulate("mission", seed=5, duration_s=300.0, sensor=sensor)


def _disturbed(run: Run, bias_ut: float = 30.0) -> Run:
    assert run.mag is not None
    mag = run.mag.copy()
    span = ((mag["t"] >= SPAN[0]) & (mag["t"] < SPAN[1])).to_numpy()
    mag.loc[span, "mx"] += bias_ut
    return replace(run, mag=mag)


def _heading(sim: Simulation, run: Run, model: str) -> tuple[np.ndarray, np.ndarray]:
    """(heading error [deg], sigma_yaw [deg]) per sample."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = smooth(run, calibration=true_calibration(sim), model=model)
    q_true = sim.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    e = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz)[:, 0] - quat_to_euler_zyx(q_true)[:, 0]))
    return np.asarray(e), np.degrees(res.sigma_rpy_rad[:, 2])


def _heading_error_deg(sim: Simulation, run: Run, model: str) -> np.ndarray:
    return _heading(sim, run, model)[0]


def test_auto_chooses_nav_with_dvl_or_position(sim: Simulation) -> None:
    assert choose_model(sim.run, "auto") == "nav"
    speed_only = replace(sim.run, aiding={k: v for k, v in sim.run.aiding.items() if k not in ("dvl", "position")})
    assert choose_model(speed_only, "auto") == "attitude"


def test_dvl_aided_heading_outvotes_a_disturbed_field(sim: Simulation) -> None:
    run = _disturbed(sim.run)
    t = sim.run.t_s
    span = (t >= SPAN[0]) & (t < SPAN[1])
    att = _heading_error_deg(sim, run, "attitude")
    nav, sigma = _heading(sim, run, "nav")
    assert np.sqrt(np.mean(att[span] ** 2)) > 5.0  # the magnetometer-only heading follows the field
    assert np.sqrt(np.mean(nav[span] ** 2)) < 0.5
    assert np.abs(nav).max() < 1.5
    assert np.mean(np.abs(nav) <= 3.0 * sigma) >= 0.95
    assert np.mean(np.abs(nav[span]) <= 3.0 * sigma[span]) >= 0.95  # where only the DVL and fixes hold it
    assert np.median(sigma[span]) < 3.0  # [deg]: not the disturbed field's residual


def _with_outlier(run: Run, row: int = 2, metres: float = 100.0) -> Run:
    fixes = run.aiding["position"].copy()
    fixes.loc[row, "north_m"] += metres
    return replace(run, aiding={**run.aiding, "position": fixes})


def test_position_outlier_is_rejected(sim: Simulation) -> None:
    clean = _heading_error_deg(sim, sim.run, "nav")
    with_outlier = _heading_error_deg(sim, _with_outlier(sim.run), "nav")
    assert np.sqrt(np.mean(clean**2)) < 0.2
    assert np.abs(with_outlier - clean).max() < 0.1  # [deg]


def _positions(sim: Simulation, run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(fix keyframes, solved NED positions there [m])."""
    _, inp = nav_inputs(run, SmootherParams(), as_calibration(true_calibration(sim)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        values = solve_nav(inp, SmootherParams())[0]
    assert inp.fixes is not None
    return inp.t_kf[inp.fixes.k], np.stack([values.atPose3(X(int(k))).translation() for k in inp.fixes.k])


def test_position_outlier_leaves_the_track(sim: Simulation) -> None:
    t_fix, p_clean = _positions(sim, sim.run)
    _, p_bad = _positions(sim, _with_outlier(sim.run))
    p_true = np.cumsum(sim.v_n_m_s * np.diff(sim.run.t_s, prepend=0.0)[:, None], axis=0)
    i = np.searchsorted(sim.run.t_s, t_fix)
    assert np.abs(p_clean[:, :2] - p_true[i, :2]).max() < 5.0  # 2.5 m fixes, DVL between them
    assert np.abs(p_bad - p_clean).max() < 1.0  # the 100 m fix is outvoted


@pytest.mark.slow
def test_aided_sigma_covers_the_disturbed_span() -> None:
    """benchmarks/aiding.py's case, shorter: 1300 s of mission (fixes every 10 min), 30 uT on
    body x over 600-900 s. The heading there is held by the DVL and the fixes; its sigma is their
    marginal (not shrunk by the graph's variance factor: that left 92.8 % within 3 sigma here)."""
    sim7 = simulate("mission", seed=7, duration_s=1300.0)
    mag = sim7.run.mag.copy()
    t_mag = mag["t"].to_numpy()
    mag.loc[(t_mag >= 600.0) & (t_mag < 900.0), "mx"] += 30.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = smooth(replace(sim7.run, mag=mag), calibration=true_calibration(sim7), model="nav")
    q_true = sim7.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    e = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz) - quat_to_euler_zyx(q_true)))[:, ::-1]
    sig = np.degrees(res.sigma_rpy_rad)
    t = sim7.run.t_s
    span = (t >= 600.0) & (t < 900.0)
    inside = np.abs(e[span]) <= 3.0 * sig[span]
    assert inside.mean(axis=0).min() >= 0.95, inside.mean(axis=0)  # roll, pitch and heading
    assert np.sqrt(np.mean(e[span, 2] ** 2)) < 0.5  # [deg]
    assert np.median(sig[span, 2]) < 1.0  # [deg]: sharp enough to mean something
