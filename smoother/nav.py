"""Navigation-model smoother: preintegrated accelerometer and gyro, so that
translational acceleration is explained by motion instead of being read as tilt.

A second stage after the attitude model (`ahrsref.smoother.attitude`), whose
solution gives the initial rotations and gyro bias. Graph (built-in factors only):

* ``X(k)``: ``Pose3`` (R_nb, p_n) and ``V(k)``: velocity in NED, at the
  attitude model's keyframes; ``B(i)``: ``imuBias.ConstantBias``
  (accelerometer, gyro), one per ``bias_interval_s``.
* ``ImuFactor(X(k), V(k), X(k+1), V(k+1), B(i(k)), pim)`` over the interval's
  samples (NED, g = 9.80665). The gyro follows the run's ``gyro_sample_covers``;
  the accelerometer, instantaneous, is taken as the mean of the interval's two
  end samples (trapezoid).
* bias random walk (``BetweenFactorConstantBias``), a prior on ``B(0)``; where a
  sustained vibration starts, stops or changes its power, the gyro part may also
  step (vibration rectification, `ahrsref.smoother.vibration`).
* zero velocity (``PriorFactorVector`` on ``V(k)``) where the rest detector
  fires (with a speed source, only where the speed is near zero: a vehicle
  cruising straight passes the rest test); the first position pinned (gauge,
  at the first depth when there is one).
* hand-held and lab runs (no speed source): a weak bounded-motion prior on the
  position (``PoseTranslationPrior3D``, every 1 / ``nav_bounded_rate_hz`` s,
  rotation free).
* vehicles (a speed source): the body-frame velocity (speed ahead, zero
  sideways and down, ``nav_*_sigma_m_s``) as nav-frame velocity priors rotated
  by the attitude (built-in ``PriorFactorVector`` with a full covariance,
  linearised at the attitude model's solution and renewed once from the
  navigation solution), and aiding/depth as the NED z
  (``PoseTranslationPrior3D`` with loose x, y), every 1 / ``nav_aiding_rate_hz`` s.
  The weak gravity factors then use the specific force less the centripetal
  term, as the attitude model does (without it a steady fms turn tilted roll
  by 0.28 deg).
* DVL and position aiding (`ahrsref.smoother.aiding`): the DVL velocity
  ``z = R_bd^T (R_nb^T v_n + omega_b x r)`` [m/s] as a ``CustomFactor`` on
  (X(k), V(k)) with an analytic Jacobian (Huber, ``nav_dvl_sigma_m_s``, every
  1 / ``nav_dvl_rate_hz`` s where valid pings bracket the keyframe), position
  fixes as ``PoseTranslationPrior3D`` (Cauchy; north/east only without
  ``down_m``). Decisions with either: no bounded-motion prior (a vehicle); the
  first position keeps only its depth pinned when there are fixes (they place
  the track); the scalar body-velocity factor only where no DVL factor is within
  its spacing (bottom-lock losses): where both exist they measure the same
  velocity, and the speed's zero sideslip and heave would fight the DVL's; the
  magnetometer's kernel becomes Tukey (``nav_aided_mag_tukey_k``), which gives a
  disturbed field zero pull, where the Cauchy's many small pulls bent the heading
  by ~1 deg; the initial heading is the gyro's turned to join the DVL track to the
  fixes (`aided_rotations`), not the attitude model's (that follows a disturbed
  field tens of degrees off, and the solve from there followed it too); from
  such a start the graph is solved first without the magnetometer's heading
  factors, and those more than ``nav_aided_mag_gate_sigma`` sigma off that
  solution are left out of the full solve (`gated`: the Tukey kernel alone let the
  factors a disturbance left within its threshold pull a 1 h run's heading 10 deg
  off), and sigma_yaw takes `_aided_heading_evidence`; without a magnetometer
  (relative heading) no DVL or fixes yet (the
  marginals were numerically indeterminate, fms 60 s); the solve
  is Gauss-Newton driven from Python (`ahrsref.smoother.solve.gauss_newton`),
  since GTSAM's LM copies the Values for each Python callback (GTSAM_NOTES
  pitfall 5: 93 s for 2 iterations at 40k variables).
* heading and weak gravity factors: ``MagPoseFactorPose3`` (the Pose3 form of
  ``MagFactor1``: sign-aware) on the same window averages as the attitude model.
  Without a magnetometer (relative heading, `ahrsref.smoother.heading`) the
  gravity factors only, and a ``PriorFactorPose3`` on ``X(0)`` fixing its yaw
  at the attitude model's (with that model's sigma_yaw there), tilt and
  position free; the gyro-bias prior is the attitude model's (`bias_prior_sigma`).

Measured on BROAD's 14 trials (benchmarks/broad.py): a bounded-motion prior
at every 10 Hz keyframe, or a velocity prior, over-constrains the graph (real
hand speeds are 1-3 m/s) and bends the tilt; at 1 Hz on the position only it helps.
On trial 26 (a vibrating phone on the sensor: a 3.3 m/s^2 RMS line at 40 Hz as sampled,
0.1-0.6 m/s^2 of such content on the others) the tight gyro-bias walk could not follow
the bias the vibration shifts; the step took its total RMS from 1.76 to 1.51 deg
(offlineVQF 1.47), the 14-trial mean from 1.53 / 1.41 / 0.52 to 1.52 / 1.39 / 0.52.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import gtsam
import numpy as np

from ahrsref.calibration.model import Calibration, as_calibration
from ahrsref.calibration.streams import SensorStreams
from ahrsref.datasets.run import Run, RunLike
from ahrsref.geometry import matrix_to_quat, quat_to_matrix
from ahrsref.smoother import graph as gf
from ahrsref.smoother.aiding import (
    DvlSamples,
    PositionFixes,
    add_dvl_factors,
    add_position_factors,
    dvl_samples,
    position_fixes,
)
from ahrsref.smoother.attitude import (
    attitude_result,
    part_setup,
    smooth_attitude,
    solve_attitude_part,
    solve_rounds,
)
from ahrsref.smoother.heading import HEADING_RELATIVE, HeadingStart, yaw_prior_pose3
from ahrsref.smoother.integration import dead_reckoning, dense_attitude, keyframe_owner
from ahrsref.smoother.keys import B, V, X
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.parts import smooth_in_parts, stream_in_parts
from ahrsref.smoother.result import SmootherResult, SmootherSummary, interp_columns, rpy_sigma
from ahrsref.smoother.setup import bias_nodes
from ahrsref.smoother.solve import (
    NAV_DIMS,
    chain_ordering,
    gauss_newton,
    keyframe_covariances,
    lm_params,
    marginal_sigmas,
    marginals,
    optimize_lm,
    variance_factor,
)
from ahrsref.smoother.uncertainty import widen_sigma, windowed_rms
from ahrsref.smoother.vibration import vibration_power, vibration_step_sigma
from ahrsref.smoother.windows import window_averages
from ahrsref.timeseries import RestThresholds, rest_mask

__all__ = ["choose_model", "smooth", "smooth_nav", "smooth_stream", "solve_nav_part"]


def choose_model(run: RunLike, requested: str) -> str:
    """``attitude`` or ``nav`` for ``requested`` = attitude | nav | auto.

    auto: ``nav`` when the run has DVL or position aiding (aiding/dvl,
    aiding/position: they make heading observable without the magnetometer,
    `ahrsref.smoother.aiding`); else ``nav`` unless the run has a forward-speed source (aiding/speed or
    meta.nominal_speed_m_s). With one, the attitude model removes the vehicle's
    accelerations from the specific force by the speed correction, and the
    navigation model (body-frame velocity and depth instead of the
    bounded-motion prior) does no better for 3-4 x the time. Measured
    (benchmarks/models.py) on simulated runs with the true calibration, roll /
    pitch / heading RMS [deg], attitude vs nav: mission 900 s 0.008/0.045/0.058
    vs 0.013/0.045/0.059, kinematic 0.012/0.045/0.034 vs 0.013/0.044/0.020,
    fms I 0.009/0.045/0.053 vs 0.013/0.045/0.045. Without a speed source (hand-held
    or lab data) the navigation model lowered BROAD's inclination (0.56 -> 0.52 deg).
    """
    if requested in ("attitude", "nav"):
        return requested
    if "dvl" in run.aiding or "position" in run.aiding:
        return "nav"
    nominal = run.meta.get("nominal_speed_m_s")
    has_speed = "speed" in run.aiding or (isinstance(nominal, int | float) and nominal > 0)
    return "attitude" if has_speed else "nav"


def depth_at(run: Run, t: np.ndarray) -> np.ndarray | None:
    """aiding/depth [m, positive down] at ``t`` (None without it)."""
    if "depth" not in run.aiding or len(run.aiding["depth"]) < 2:
        return None
    d = run.aiding["depth"]
    return np.interp(t, d["t"].to_numpy(), d["depth_m"].to_numpy())


def nav_rest(params: SmootherParams) -> RestThresholds:
    """The navigation model's per-keyframe rest test (``rest_*`` parameters)."""
    return RestThresholds(window_s=params.rest_window_s, gyro_std_rad_s=params.rest_gyro_std_rad_s,
                          accel_std_m_s2=params.rest_accel_std_m_s2, gravity_dev_m_s2=params.rest_gravity_dev_m_s2,
                          rate_rad_s=params.rest_rate_rad_s)


@dataclass(frozen=True)
class NavInputs:
    """The navigation model's view of a part: the attitude model's keyframes and solution."""

    streams: SensorStreams
    first: SmootherResult
    kf: np.ndarray
    t_kf: np.ndarray
    node: np.ndarray
    n_nodes: int
    t_node: np.ndarray
    bias_g_kf: np.ndarray
    mag_b_ut: np.ndarray
    speed_kf: np.ndarray | None
    depth_kf: np.ndarray | None
    gyro_bias_prior_rad_s: float | None = None
    dvl: DvlSamples | None = None
    fixes: PositionFixes | None = None
    r0_kf: np.ndarray | None = None

    def rotations0(self) -> np.ndarray:
        """(K, 3, 3) initial R_nb: `aided_rotations` where set, else the attitude model's."""
        return self.r0_kf if self.r0_kf is not None else quat_to_matrix(self.first.q_nb_wxyz[self.kf])

    def dvl_rates(self) -> np.ndarray:
        """(M, 3) bias-corrected body rates [rad/s] at the DVL samples' keyframes."""
        assert self.dvl is not None
        return np.asarray(self.streams.omega_b_rad_s[self.kf[self.dvl.k]] - self.bias_g_kf[self.dvl.k])


def _inputs(run: Run, streams: SensorStreams, first: SmootherResult, params: SmootherParams,
            gyro_bias_prior_rad_s: float | None = None) -> NavInputs:
    mag = streams.mag_b_ut if streams.mag_b_ut is not None else np.zeros((streams.n, 3))  # none: no heading factor
    if np.isfinite(first.hard_iron_ut).all():
        mag = mag - first.hard_iron_ut  # the attitude model's estimate of the residual
    kf = np.searchsorted(streams.t_s, first.keyframe_t_s)
    t_kf = streams.t_s[kf]
    node, n_nodes, t_node = bias_nodes(t_kf, params.bias_interval_s)
    speed = run.forward_speed(t_kf) if params.use_speed else None
    return NavInputs(streams=streams, first=first, kf=kf, t_kf=t_kf, node=node, n_nodes=n_nodes, t_node=t_node,
                     bias_g_kf=first.gyro_bias_rad_s[kf], mag_b_ut=mag,
                     speed_kf=None if speed is None else speed.speed_m_s, depth_kf=depth_at(run, t_kf),
                     gyro_bias_prior_rad_s=gyro_bias_prior_rad_s, dvl=dvl_samples(run, t_kf, params),
                     fixes=position_fixes(run, t_kf))


def _yaw(r: np.ndarray) -> np.ndarray:
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def _rz(psi: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros((*np.shape(psi), 3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def aided_rotations(inp: NavInputs) -> np.ndarray | None:
    """(K, 3, 3) initial R_nb whose heading does not come from the magnetometer, or None
    (without DVL samples and two position fixes).

    The attitude model's heading follows a disturbed field, and from a start tens of
    degrees off the navigation solve would too (its Cauchy magnetometer factors are
    only outvoted near the right answer). Here the tilt stays the attitude model's; the
    heading is the gyro's (less the attitude model's median bias) from the first
    keyframe, turned between fixes so that the DVL track (that heading) joins them: the
    turn is the angle from the DVL displacement to the fixes' over each leg, interpolated
    between the legs' middles."""
    fx, dvl = inp.fixes, inp.dvl
    if fx is None or dvl is None or dvl.k.size < 2 or fx.k.size < 2:
        return None
    s, r_att = inp.streams, quat_to_matrix(inp.first.q_nb_wxyz[inp.kf])
    _, q_rel = dead_reckoning(s.omega_b_rad_s, s.dt_s, inp.kf, np.median(inp.bias_g_kf, axis=0))
    r1 = np.einsum("kij,kjl->kil", _rz(_yaw(r_att[0] @ quat_to_matrix(q_rel)) - _yaw(r_att)), r_att)
    v_n = np.einsum("kij,kj->ki", r1[dvl.k], dvl.body_velocity(inp.dvl_rates()))
    v_kf = np.stack([np.interp(np.arange(inp.kf.size), dvl.k, v_n[:, a]) for a in range(2)], axis=1)
    track = np.cumsum(v_kf * np.diff(inp.t_kf, prepend=inp.t_kf[0])[:, None], axis=0)
    d_pred, d_fix = np.diff(track[fx.k], axis=0), np.diff(fx.p_n[:, :2], axis=0)
    ok = (np.linalg.norm(d_fix, axis=1) > 10.0 * fx.sigma[1:, 0]) & (np.diff(fx.k) > 0)
    if not ok.any():
        return r1
    turn = np.unwrap(np.arctan2(d_fix[ok, 1], d_fix[ok, 0]) - np.arctan2(d_pred[ok, 1], d_pred[ok, 0]))
    mid = 0.5 * (fx.k[:-1] + fx.k[1:])[ok]
    return np.asarray(np.einsum("kij,kjl->kil", _rz(np.interp(np.arange(inp.kf.size), mid, turn)), r1))


def _gravity_force(inp: NavInputs) -> np.ndarray:
    """The specific force less the centripetal term of a known speed, with the
    bias-corrected rate (a steady fms turn otherwise tilted roll by 0.28 deg)."""
    s = inp.streams
    if s.speed is None:
        return s.f_b_m_s2
    v_b = np.zeros((s.n, 3))
    v_b[:, 0] = s.speed.speed_m_s
    f_grav = s.f_b_m_s2 - np.cross(s.omega_b_rad_s - inp.bias_g_kf[0], v_b)
    f_grav[:, 0] -= s.speed.rate_m_s2
    return f_grav


def _kernels(inp: NavInputs, params: SmootherParams) -> gf.Kernels:
    """The magnetometer's kernel: Cauchy, or with DVL or position aiding Tukey (``nav_aided_mag_tukey_k``):
    a Cauchy factor's pull decays only as 1 / residual, and a disturbed span's thousands of
    them bent the aided heading by about 1 deg; Tukey's is zero beyond its threshold."""
    kernels = gf.Kernels.of(params)
    if inp.dvl is None and inp.fixes is None:
        return kernels
    tukey = gtsam.noiseModel.mEstimator.Tukey.Create(params.nav_aided_mag_tukey_k)
    return gf.Kernels(huber=kernels.huber, cauchy=tukey)


def nav_graph(inp: NavInputs, params: SmootherParams, heading: bool = True,
              heading_index: list[tuple[int, float]] | None = None) -> tuple[Any, np.ndarray]:
    """Every factor family but the body velocity (``heading`` False: no magnetometer factor either;
    the magnetometer factors' positions in the graph appended to ``heading_index``); returns (graph, p0_n)."""
    s, kf, n_kf = inp.streams, inp.kf, inp.kf.size
    f_b = s.f_b_m_s2
    f_int = 0.5 * (f_b + np.vstack([f_b[1:], f_b[-1:]]))  # trapezoid over [t_k, t_k+1]
    bias_hat = gtsam.imuBias.ConstantBias(np.zeros(3), inp.bias_g_kf[0])
    graph = gtsam.NonlinearFactorGraph()
    gf.add_imu_factors(graph, f_int, s.omega_b_rad_s, s.dt_s, kf, inp.node, bias_hat,
                       inp.first.gyro_noise_rad_s_rthz, params)
    step = vibration_step_sigma(vibration_power(s.t_s, f_b, inp.t_node, params.vibration_window_s),
                                params.vibration_bias_per_m2_s4)
    gf.add_nav_bias(graph, bias_hat, inp.t_node, params, inp.gyro_bias_prior_rad_s, step)
    p0 = _origin(inp)
    # with fixes they place the track: the origin keeps only the depth (or nothing) pinned
    gf.add_position_origin(graph, p0, None if inp.fixes is None else np.array([100.0, 100.0, 1e-3]))
    if inp.speed_kf is None and inp.dvl is None and inp.fixes is None:
        gf.add_bounded_motion(graph, n_kf, params)  # hand-held or lab data
    if inp.dvl is not None:
        add_dvl_factors(graph, inp.dvl, inp.dvl_rates(), params)
    if inp.fixes is not None:
        add_position_factors(graph, inp.fixes, params)
    still = rest_mask(s.t_s, s.omega_b_rad_s, f_b, nav_rest(params), t_query=inp.t_kf, bias_rad_s=inp.bias_g_kf)
    if inp.speed_kf is not None:
        still &= inp.speed_kf < params.rest_speed_m_s  # a vehicle cruising straight passes the rest test
    gf.add_zupt(graph, still, params)
    if inp.depth_kf is not None:  # NED z is depth
        gf.add_depth(graph, inp.depth_kf, _aiding_every(params), params)
    frame = dead_reckoning(s.omega_b_rad_s, s.dt_s, kf, inp.bias_g_kf[0])
    win = window_averages(s.t_s, inp.t_kf, frame, _gravity_force(inp), inp.mag_b_ut, s.omega_b_rad_s,
                          params.gravity_window_s / 2, params.mag_window_s / 2, params)
    gf.add_pose_mag_gravity(graph, win, gf.heading_keyframes(win, s.mag_covered[kf]) & heading,
                            s.magnetic.declination_rad, _kernels(inp, params), params, heading_index)
    if inp.first.heading_reference == HEADING_RELATIVE:  # the heading gauge: the attitude model's first yaw
        k0 = int(kf[0])
        pose0 = gtsam.Pose3(gtsam.Rot3(quat_to_matrix(inp.first.q_nb_wxyz[k0])), p0)
        graph.add(yaw_prior_pose3(X(0), pose0, float(inp.first.sigma_rpy_rad[k0, 2])))
    return graph, p0


def _aiding_every(params: SmootherParams) -> int:
    return max(1, round(params.keyframe_rate_hz / params.nav_aiding_rate_hz))


def _initial_velocity(inp: NavInputs) -> np.ndarray:
    """(K, 3) NED velocity [m/s]: the DVL's (interpolated between its samples) or the speed ahead,
    rotated by the attitude model's solution; zero without either."""
    n_kf = inp.kf.size
    r0 = inp.rotations0()
    v_init = np.zeros((n_kf, 3))
    if inp.dvl is not None and inp.dvl.k.size >= 2:
        v_dvl = np.einsum("kij,kj->ki", r0[inp.dvl.k], inp.dvl.body_velocity(inp.dvl_rates()))
        return np.stack([np.interp(np.arange(n_kf), inp.dvl.k, v_dvl[:, a]) for a in range(3)], axis=1)
    if inp.speed_kf is not None:
        v_init[:, 0] = inp.speed_kf
        v_init = np.einsum("kij,kj->ki", r0, v_init)
    return v_init


def _track(inp: NavInputs) -> np.ndarray:
    """(K, 3) positions [m] integrated from `_initial_velocity`, from zero."""
    dt_kf = np.diff(inp.t_kf, prepend=inp.t_kf[0])
    return np.cumsum(_initial_velocity(inp) * dt_kf[:, None], axis=0)


def _origin(inp: NavInputs) -> np.ndarray:
    """The first position: z at the first depth (or 0); north, east the fixes' mean offset from
    the integrated track (0 without fixes)."""
    p0 = np.array([0.0, 0.0, inp.depth_kf[0] if inp.depth_kf is not None else 0.0])
    if inp.fixes is not None:
        p0[:2] = np.mean(inp.fixes.p_n[:, :2] - _track(inp)[inp.fixes.k, :2], axis=0)
    return p0


def nav_values(inp: NavInputs, p0: np.ndarray) -> Any:
    """Poses from the attitude solution, velocities from the DVL or the speed, positions integrated from them."""
    n_kf = inp.kf.size
    r0 = inp.rotations0()
    v_init = _initial_velocity(inp)
    p_init = p0 + _track(inp)
    values = gtsam.Values()
    for k in range(n_kf):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(r0[k]), p_init[k]))
        values.insert(V(k), v_init[k])
    for i in range(inp.n_nodes):
        values.insert(B(i), gtsam.imuBias.ConstantBias(np.zeros(3), inp.bias_g_kf[int(np.searchsorted(inp.node, i))]))
    return values


def _rotations(values: Any, n_kf: int) -> np.ndarray:
    return np.stack([values.atPose3(X(k)).rotation().matrix() for k in range(n_kf)])


def _speed_keys(inp: NavInputs, params: SmootherParams) -> np.ndarray:
    """Keyframes of the scalar body-velocity factor (`ahrsref.smoother.graph.add_body_velocity`):
    every 1 / ``nav_aiding_rate_hz`` s with a speed source, but none within a DVL factor's spacing
    of one (the DVL measures the same velocity, sideslip and heave included, ten times better):
    they remain in bottom-lock losses only."""
    if inp.speed_kf is None:
        return np.zeros(0, np.int64)
    keys = np.arange(0, inp.kf.size, _aiding_every(params))
    if inp.dvl is None or inp.dvl.k.size == 0:
        return keys
    reach = max(1, round(params.keyframe_rate_hz / params.nav_dvl_rate_hz))
    j = np.clip(np.searchsorted(inp.dvl.k, keys), 1, inp.dvl.k.size - 1)
    near = np.minimum(np.abs(inp.dvl.k[j] - keys), np.abs(inp.dvl.k[j - 1] - keys)) <= reach
    out: np.ndarray = keys[~near]
    return out


def gated(graph: Any, heading_index: list[tuple[int, float]], values: Any, params: SmootherParams) -> Any:
    """``graph`` less the magnetometer factors (at ``heading_index``) whose field direction is more than
    ``nav_aided_mag_gate_sigma`` x ``mag_sigma_rad`` off the aided solution ``values`` (a disturbed field:
    under the Tukey kernel alone, the factors a disturbance left within its threshold drew the heading
    step by step into the disturbance's minimum, 10 deg off over a 1 h run)."""
    drop = set()
    gate = params.nav_aided_mag_gate_sigma * params.mag_sigma_rad
    for i, m_h_norm in heading_index:  # MagPoseFactorPose3's error: field units, |e| ~ angle x |m_h|
        if float(np.linalg.norm(graph.at(i).unwhitenedError(values))) > gate * max(m_h_norm, 1e-9):
            drop.add(i)
    out = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        if i not in drop:
            out.add(graph.at(i))
    return out


def solve_nav(inp: NavInputs, params: SmootherParams) -> tuple[Any, Any, int, float, float, np.ndarray | None]:
    """LM on the navigation graph; with a speed, the body velocity is linearised at the
    attitude model's solution, then renewed once from the navigation solution. With an
    aided start (`aided_rotations`) the graph is first solved without the magnetometer's
    heading factors: undamped Gauss-Newton from the start straight into the full graph
    took 25 iterations on 1 h and ended in the disturbed field's minimum (10 deg off).
    Returns (values, graph, iterations, initial error, final error, the rotations (K, 3, 3) solved
    without the magnetometer or None)."""
    heading_index: list[tuple[int, float]] = []
    base, p0 = nav_graph(inp, params, heading_index=heading_index)
    values = nav_values(inp, p0)
    lm = lm_params(params.max_iterations, params.nav_relative_error_tol, chain_ordering(base.keys(), inp.node))
    t = inp.streams.t_s
    where = f"{inp.streams.name}: {t[0]:.2f}-{t[-1]:.2f} s (navigation model)"
    keys = _speed_keys(inp, params)

    def with_velocity(r_nb: np.ndarray, start: Any) -> Any:
        g = gtsam.NonlinearFactorGraph(start)  # shares the factors (a CustomFactor has no clone())
        assert inp.speed_kf is not None
        gf.add_body_velocity(g, inp.speed_kf, keys, r_nb, params)
        return g

    graph = with_velocity(inp.rotations0(), base) if keys.size else base
    initial_error = float(graph.error(values))

    def optimize(g: Any, v: Any) -> tuple[Any, int]:
        if inp.dvl is None:
            return optimize_lm(g, v, lm, where)
        # Python DVL factors: GTSAM's optimisers would copy the Values for each callback (GTSAM_NOTES pitfall 5)
        return gauss_newton(g, v, params.max_iterations, params.nav_relative_error_tol, NAV_DIMS, inp.node)

    iterations, free_r = 0, None
    if inp.r0_kf is not None:
        free = nav_graph(inp, params, heading=False)[0]
        values, iterations = optimize(with_velocity(inp.rotations0(), free) if keys.size else free, values)
        base, free_r = gated(base, heading_index, values, params), _rotations(values, inp.kf.size)
        graph = with_velocity(_rotations(values, inp.kf.size), base) if keys.size else base
    values, its = optimize(graph, values)
    iterations += its
    if keys.size:
        graph = with_velocity(_rotations(values, inp.kf.size), base)
        values, its = optimize(graph, values)
        iterations += its
    return values, graph, iterations, initial_error, float(graph.error(values)), free_r


def _nav_weak_priors(values: Any, n_kf: int, n_nodes: int, params: SmootherParams, position_scale: float = 1.0) -> Any:
    """Weak priors on every state; the positions' sigma is ``nav_weak_position_m`` x ``position_scale``."""
    def add(g: Any) -> None:
        pose_sigma = gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[[10.0] * 3, [params.nav_weak_position_m * position_scale] * 3])
        for k in range(n_kf):
            g.add(gtsam.PriorFactorPose3(X(k), values.atPose3(X(k)), pose_sigma))
            g.add(gtsam.PriorFactorVector(V(k), values.atVector(V(k)), gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        for i in range(n_nodes):
            g.add(gtsam.PriorFactorConstantBias(B(i), values.atConstantBias(B(i)),
                                                gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
    return add


def nav_inputs(run: Run, params: SmootherParams, calibration: Calibration, bias_start: np.ndarray | None = None,
               heading_start: HeadingStart | None = None) -> tuple[Any, NavInputs]:
    """(the part's set-up, the navigation model's inputs): the attitude model solved on ``run``,
    the aiding at its keyframes, the initial rotations (`aided_rotations` where there is aiding)."""
    setup = part_setup(run, params, calibration, bias_start, heading_start)
    first = attitude_result(setup, solve_rounds(setup, params), params, widen=False, sigma=False)
    inp = _inputs(run, setup.streams, first, params, setup.bias0_sigma_rad_s if setup.relative_heading else None)
    if first.heading_reference == HEADING_RELATIVE:
        # no magnetometer: the aided graph's marginals were numerically indeterminate (fms 60 s,
        # DVL only: at V(599), with the weak priors too); until that is understood, no DVL or fixes
        return setup, replace(inp, dvl=None, fixes=None)
    return setup, replace(inp, r0_kf=aided_rotations(inp))


def solve_nav_part(run: Run, params: SmootherParams, calibration: Calibration, bias_start: np.ndarray | None,
                   heading_start: HeadingStart | None = None) -> SmootherResult:
    """Attitude model, then the navigation model from its solution, on one part."""
    setup, inp = nav_inputs(run, params, calibration, bias_start, heading_start)
    first = inp.first
    values, graph, iterations, initial_error, final_error, free_r = solve_nav(inp, params)
    s, kf, n_kf = inp.streams, inp.kf, inp.kf.size
    q_kf = matrix_to_quat(_rotations(values, n_kf))
    bias_g = np.stack([values.atConstantBias(B(i)).gyroscope() for i in range(inp.n_nodes)])[inp.node]
    weak = _nav_weak_priors(values, n_kf, inp.n_nodes, params)
    if first.heading_reference == HEADING_RELATIVE:
        # without a heading the last bias states' marginals were indeterminate (fms 60 s): weak priors at once
        graph = gtsam.NonlinearFactorGraph(graph)
        weak(graph)
    # the second regulariser: positions at a tenth of nav_weak_position_m (`RobustMarginals`). Without
    # position fixes the horizontal position is free and the plain graph's marginals were indeterminate
    # on most windows (fms: 7 of 9): the weak priors from the start (they moved the rotation sigma by
    # at most 0.1 % where both existed), which saves the failed factorisation (0.2-0.4 s on 15 min)
    marg = marginals(graph, values, [weak, _nav_weak_priors(values, n_kf, inp.n_nodes, params, 0.1)], s.name,
                     regularised=inp.fixes is None)
    cov = keyframe_covariances(marg, [X(k) for k in range(n_kf)], 0, 3, "smooth: nav sigma",  # Pose3: rotation first
                               params.sigma_keyframe_stride)
    sig_kf = rpy_sigma(q_kf, cov)
    if params.evidence_window_s > 0 and first.heading_reference != HEADING_RELATIVE:
        scaled = rpy_sigma(q_kf, cov * variance_factor(graph, values, final_error))
        # with DVL and fixes the heading's information is theirs, and their noise models are the
        # sensors' (not floors): the one factor of the whole graph, set by the gyro's and the
        # field's floors, shrank it to 0.03 deg over 0.3-0.6 deg errors (85 % within 3 sigma over
        # the disturbed span of benchmarks/aiding.py, seed 3); their heading keeps the marginal
        sig_kf = scaled if free_r is None else np.column_stack([scaled[:, :2], sig_kf[:, 2]])
    bias_sig = marginal_sigmas(marg, [B(i) for i in range(inp.n_nodes)], 3, 6)[inp.node]
    result = SmootherResult(
        t_s=s.t_s, q_nb_wxyz=dense_attitude(q_kf, s.omega_b_rad_s, s.dt_s, kf, s.t_s, bias_g),
        sigma_rpy_rad=interp_columns(s.t_s, inp.t_kf, sig_kf),
        gyro_bias_rad_s=bias_g[keyframe_owner(kf, s.n, n_kf - 2)],
        gyro_bias_sigma_rad_s=interp_columns(s.t_s, inp.t_kf, bias_sig),
        keyframe_t_s=inp.t_kf, iterations=first.iterations + iterations,
        initial_error=initial_error, final_error=final_error, speed_source=first.speed_source,
        hard_iron_ut=first.hard_iron_ut, hard_iron_sigma_ut=first.hard_iron_sigma_ut, field_n_ut=first.field_n_ut,
        gyro_matrix=first.gyro_matrix, lever_arm_m=first.lever_arm_m, model="nav",
        gyro_noise_rad_s_rthz=first.gyro_noise_rad_s_rthz,
        gyro_noise_measured_rad_s_rthz=first.gyro_noise_measured_rad_s_rthz, bias0_source=first.bias0_source,
        mag_states=first.mag_states, heading_reference=first.heading_reference)
    widened = widen_sigma(result, s, _gravity_force(inp), None if s.mag_b_ut is None else inp.mag_b_ut, params,
                          setup.soft_iron_known)
    if free_r is None:
        return widened
    return _aided_heading_evidence(widened, inp, _rotations(values, n_kf), free_r, params)


def _aided_heading_evidence(widened: SmootherResult, inp: NavInputs, r_kf: np.ndarray, free_r: np.ndarray,
                            params: SmootherParams) -> SmootherResult:
    """sigma_yaw of an aided solve: per sample the smaller of the magnetometer-evidence sigma
    (``widened``: the attitude model's term, the field's residual) and the marginal's with, in
    quadrature, the windowed RMS (over ``evidence_window_s``) of how far
    the magnetometer moved the heading from the solution without it. A heuristic: where the field
    is disturbed its residual is large however well the DVL and the fixes hold the heading (35 deg
    of sigma over a 0.45 deg error), and on a clean field the pull mostly measures the
    magnetometer-free solution's own error (0.87 deg of sigma over a 0.03 deg error). The
    marginal's heading here is not scaled by the variance factor (`solve_nav_part`)."""
    marginal = widened.sigma_marginal_rpy_rad
    if params.evidence_window_s <= 0 or marginal is None:
        return widened
    d_psi = np.angle(np.exp(1j * (_yaw(r_kf) - _yaw(free_r))))
    pull = np.interp(inp.streams.t_s, inp.t_kf, windowed_rms(inp.t_kf, d_psi, params.evidence_window_s / 2))
    sig = widened.sigma_rpy_rad.copy()
    sig[:, 2] = np.minimum(sig[:, 2], np.hypot(marginal[:, 2], pull))
    return replace(widened, sigma_rpy_rad=sig)


def smooth_nav(run: RunLike, params: SmootherParams | None = None,
               calibration: Calibration | dict[str, Any] | None = None, workers: int = 1) -> SmootherResult:
    """Smooth ``run`` with the navigation model (gaps and long runs as `smooth_attitude`, in windows
    of ``nav_window_s``)."""
    return smooth_in_parts(run, _nav_windows(run, params or SmootherParams()), as_calibration(calibration),
                           solve_nav_part, workers)


def _nav_windows(run: RunLike, params: SmootherParams) -> SmootherParams:
    """``params`` with ``window_s`` = ``nav_window_s`` (the navigation model's windows)."""
    return replace(params, window_s=params.nav_window_s)


def smooth(run: RunLike, params: SmootherParams | None = None,
           calibration: Calibration | dict[str, Any] | None = None, model: str = "auto",
           workers: int = 1) -> SmootherResult:
    """Smooth ``run`` with ``model`` = attitude | nav | auto (see `choose_model`); ``workers``
    processes solve independent windows at once (`ahrsref.smoother.parts`; the result does not
    depend on it)."""
    if choose_model(run, model) == "nav":
        return smooth_nav(run, params, calibration, workers)
    return smooth_attitude(run, params, calibration, workers)


def smooth_stream(run: RunLike, sink: Callable[[SmootherResult], None], params: SmootherParams | None = None,
                  calibration: Calibration | dict[str, Any] | None = None, model: str = "auto",
                  workers: int = 1) -> SmootherSummary:
    """`smooth`, each window's kept rows handed to ``sink`` in time order as they are solved
    (`ahrsref.smoother.parts.stream_in_parts`): for a run read window by window
    (`ahrsref.datasets.stream.RunSource`) memory is bounded by a window, not by the log."""
    nav = choose_model(run, model) == "nav"
    p = _nav_windows(run, params or SmootherParams()) if nav else params or SmootherParams()
    return stream_in_parts(run, p, as_calibration(calibration), solve_nav_part if nav else solve_attitude_part,
                           sink, workers)
