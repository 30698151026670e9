"""Attitude-model smoother: rotation keyframes, gyro bias, gravity and heading factors.

Graph (GTSAM, built-in factors only: Python factors are slow inside GTSAM's
optimisers, see ../shared/GTSAM_NOTES.md):

* ``X(k)``: ``Rot3`` R_nb at keyframe k (about ``keyframe_rate_hz``);
  ``B(i)``: gyro bias, a plain 3-vector, one per ``bias_interval_s``.
* ``AHRSFactor(X(k), X(k+1), B(i(k)), pim)`` over the gyro samples between the
  keyframes (``PreintegratedAhrsMeasurements``); ``BetweenFactorVector`` for the
  bias random walk between bias states; a weak prior on ``B(0)``.
* gravity: ``MagFactor1(X(k), measured=f_k, scale=|f_k|, direction=(0, 0, -1))``
  (it predicts ``R_nb^T scale direction``: a 3-D residual that, unlike
  ``AttitudeFactorRot3``'s sin-like one, punishes an upside-down solution) where
  ``f_k`` is the specific force (less ``omega x v_b + du/dt e_x`` when a
  forward speed ``u`` is known: the vehicle is assumed not to slip sideways)
  averaged over a centred window after rotating every sample into keyframe k's
  body frame with the gyro; Huber kernel; its sigma grows with the window's
  mean | |f| - g | and mean |omega| (the offline G-slave).
* heading: (with a magnetometer; without one the heading is relative, carried by
  the gyro from a yaw prior on the first keyframe: `ahrsref.smoother.heading`)
  the same factor on the *horizontal* part of the window-averaged
  field (the field with its component along the estimated down direction
  removed) against magnetic north rotated by the declination; Cauchy kernel.
  Projecting out the vertical part keeps field errors out of roll and pitch
  (MagFactor1's 3-D residual lets them in).

The down direction used for the projection comes from the accelerometer
average. Gyro scale factor and misalignment: a 3x3 correction
``omega_true = (I + E) omega_raw - bias`` is fitted between solves
(``gyro_scale_rounds``) by regressing the solution's keyframe-to-keyframe
rotation, less the bias-corrected gyro's, on the rate integral; the gyro
factors carry extra noise proportional to the rate (``gyro_scale_error``),
which lets the solution depart from a mis-scaled gyro so E can be seen.
Dense output: the bias-corrected gyro integrated forward from each keyframe,
with the small mismatch at the next keyframe spread linearly over the interval.
Per-sample sigma: marginal covariance of each keyframe mapped to roll, pitch,
yaw, interpolated linearly between keyframes.

The stages, each its own module: setup (`ahrsref.smoother.setup`) -> window
averages (`windows`) -> graph (`graph`, one function per factor family) ->
initial values (`initial`) -> refit rounds (`rounds`) -> solve and marginals
(`solve`) -> result (`result`); gaps and long runs in `parts`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from ahrsref.calibration.model import Calibration, as_calibration
from ahrsref.calibration.streams import prepare_streams
from ahrsref.datasets.run import Run, RunLike
from ahrsref.geometry import matrix_to_quat
from ahrsref.smoother import graph as gf
from ahrsref.smoother.heading import HEADING_MAGNETIC, HEADING_RELATIVE, HeadingStart, gauge_rotation, yaw_prior_rot3
from ahrsref.smoother.initial import attitude_values, initial_rotations
from ahrsref.smoother.integration import dead_reckoning, dense_attitude, keyframe_owner
from ahrsref.smoother.keys import FIELD, HARD_IRON, B, X
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.parts import smooth_in_parts
from ahrsref.smoother.result import SmootherResult, interp_columns, rpy_sigma
from ahrsref.smoother.rounds import REFITS, Corrections, Solution, schedule, specific_force
from ahrsref.smoother.setup import PartSetup, prepare_part
from ahrsref.smoother.solve import (
    chain_ordering,
    gauss_newton,
    keyframe_covariances,
    lm_params,
    marginal_blocks,
    marginal_sigmas,
    marginals,
    optimize_lm,
    variance_factor,
)
from ahrsref.smoother.uncertainty import widen_sigma
from ahrsref.smoother.windows import WindowAverages, window_averages, window_rotation_mean

__all__ = ["SmootherResult", "smooth_attitude", "solve_attitude_part"]


@dataclass
class RoundGraphs:
    """One round's graphs: ``graph`` (heading by ``MagFactor1``), and with magnetometer
    states the ``joint`` graph (their factors instead) and its initial field (2,)."""

    graph: Any
    win: WindowAverages
    joint: Any = None
    field0: np.ndarray | None = None


@dataclass
class Solved:
    """Where the rounds left the solve."""

    values: Any
    graph: Any
    omega: np.ndarray
    corrections: Corrections
    iterations: int
    initial_error: float
    final_error: float


def _where(setup: PartSetup) -> str:
    t = setup.streams.t_s
    return f"{setup.streams.name}: {t[0]:.2f}-{t[-1]:.2f} s"


def build_round(setup: PartSetup, omega: np.ndarray, corr: Corrections, joint: bool, kernels: gf.Kernels,
                params: SmootherParams) -> RoundGraphs:
    """Window averages in the round's frame, then the graph of every factor family."""
    s = setup.streams
    frame = corr.frame or dead_reckoning(omega, s.dt_s, setup.kf, setup.bias0_rad_s)
    if corr.frame is None:
        half_g, half_m = params.gravity_window_s / 2, params.mag_window_s / 2
    else:
        half_g, half_m = params.refined_gravity_window_s / 2, params.refined_mag_window_s / 2
    # no field (relative heading): zeros, and no keyframe is covered, so no heading factor
    mag_b = s.mag_b_ut - corr.hard_iron_ut if s.mag_b_ut is not None else np.zeros((s.n, 3))
    win = window_averages(s.t_s, setup.t_kf, frame, specific_force(s, omega, corr), mag_b, omega, half_g, half_m,
                          params)
    graph = gtsam.NonlinearFactorGraph()
    gf.add_bias_prior(graph, setup.bias0_rad_s, params, setup.bias0_sigma_rad_s if setup.relative_heading else None)
    gf.add_gyro_factors(graph, omega, s.dt_s, s.t_s, setup.kf, setup.node, setup.bias0_rad_s,
                        setup.gyro_noise_rad_s_rthz, params)
    gf.add_bias_walk(graph, setup.t_node, params)
    gf.add_gravity_factors(graph, win, kernels)
    if setup.relative_heading:  # the heading gauge: a prior on the first keyframe's yaw only
        graph.add(yaw_prior_rot3(X(0), *gauge_rotation(-win.f_b[0], setup.heading_start)))
    use = gf.heading_keyframes(win, s.mag_covered[setup.kf])
    out = RoundGraphs(graph=graph, win=win)
    if joint:  # the same gyro and gravity factors, shared, with the magnetometer-state factors
        out.joint = gtsam.NonlinearFactorGraph()
        out.joint.push_back(graph)
        a_win = window_rotation_mean(s.t_s, setup.t_kf, frame, half_m)
        out.field0 = gf.add_mag_state_factors(out.joint, win, use, a_win, s.magnetic.declination_rad,
                                              setup.hard_iron_prior_ut, kernels, params)
    gf.add_heading_factors(graph, win, use, s.magnetic.declination_rad, kernels, params)
    return out


def _solution(values: Any, setup: PartSetup, omega: np.ndarray, win: WindowAverages) -> Solution:
    r_sol = np.stack([values.atRot3(X(k)).matrix() for k in range(setup.kf.size)])
    bias_kf = np.stack([values.atVector(B(i)) for i in range(setup.n_nodes)])[setup.node]
    return Solution(r_nb=r_sol, q_nb_wxyz=matrix_to_quat(r_sol), bias_kf=bias_kf, omega=omega, mag_b_ut=win.mag_b)


def solve_rounds(setup: PartSetup, params: SmootherParams) -> Solved:
    """Solve, refit (`ahrsref.smoother.rounds`), solve again; with magnetometer
    states the last solve is Gauss-Newton on the joint graph: from the same start
    it reached the LM-then-GN solution in half the time (BROAD mean total 2.04 vs
    2.03 deg with states forced on; simulated runs identical)."""
    s = setup.streams
    kernels, lm = gf.Kernels.of(params), None
    corr = Corrections.start(s, params)
    actions = [a for a in schedule(params) if a != "hard_iron" or not setup.relative_heading]
    values: Any = None
    iterations, initial_error = 0, float("nan")
    for rnd in range(len(actions) + 1):
        omega = s.omega_b_rad_s @ corr.gyro_matrix.T
        last = rnd == len(actions)
        rg = build_round(setup, omega, corr, setup.mag_states and last, kernels, params)
        if values is None:
            r_init = initial_rotations(omega, s.dt_s, setup.kf, setup.bias0_rad_s, rg.win,
                                       s.magnetic.declination_rad, params, setup.relative_heading,
                                       setup.heading_start)
            values = attitude_values(r_init, setup.bias0_rad_s, setup.n_nodes)
            initial_error = float(rg.graph.error(values))
        if rg.joint is None:
            if lm is None:  # every round's graph has the same keys
                lm = lm_params(params.max_iterations, params.relative_error_tol,
                               chain_ordering(rg.graph.keys(), setup.node))
            values, its = optimize_lm(rg.graph, values, lm, _where(setup))
            iterations += its
        final_error = float(rg.graph.error(values))
        if last:
            break
        corr = REFITS[actions[rnd]](corr, setup, _solution(values, setup, omega, rg.win), params)
    graph = rg.graph
    if rg.joint is not None and rg.field0 is not None:
        values.insert(HARD_IRON, np.zeros(3))
        values.insert(FIELD, rg.field0.copy())
        values, its = gauss_newton(rg.joint, values, params.max_iterations, params.relative_error_tol,
                                   node=setup.node)
        iterations += its
        graph = rg.joint
        final_error = float(graph.error(values))
    return Solved(values=values, graph=graph, omega=omega, corrections=corr, iterations=iterations,
                  initial_error=initial_error, final_error=final_error)


def _weak_priors(values: Any, setup: PartSetup) -> Any:
    """Priors far weaker than any data on every variable (the marginals' fallback)."""
    def add(g: Any) -> None:
        for k in range(setup.kf.size):
            g.add(gtsam.PriorFactorRot3(X(k), values.atRot3(X(k)), gtsam.noiseModel.Isotropic.Sigma(3, 10.0)))
        for i in range(setup.n_nodes):
            g.add(gtsam.PriorFactorVector(B(i), values.atVector(B(i)), gtsam.noiseModel.Isotropic.Sigma(3, 10.0)))
        if setup.mag_states:
            g.add(gtsam.PriorFactorVector(HARD_IRON, values.atVector(HARD_IRON),
                                          gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
            g.add(gtsam.PriorFactorVector(FIELD, values.atVector(FIELD), gtsam.noiseModel.Isotropic.Sigma(2, 1e3)))
    return add


def attitude_result(setup: PartSetup, solved: Solved, params: SmootherParams, widen: bool = True,
                    sigma: bool = True) -> SmootherResult:
    """Marginals, per-sample attitude and sigma, the magnetometer states; ``widen``: the sigma
    widened by the run's evidence (`ahrsref.smoother.uncertainty`); ``sigma=False`` (the nav
    model's first stage, whose sigma the navigation graph's replaces): only the marginals it
    reads, the hard iron's and the first keyframe's (a relative heading's gauge), the other
    sigmas NaN; with neither, no marginals at all (0.4 s of a 15-min window)."""
    s, values, kf = setup.streams, solved.values, setup.kf
    q_kf = matrix_to_quat(np.stack([values.atRot3(X(k)).matrix() for k in range(kf.size)]))
    bias_kf = np.stack([values.atVector(B(i)) for i in range(setup.n_nodes)])[setup.node]
    marg = (marginals(solved.graph, values, _weak_priors(values, setup), _where(setup))
            if sigma or setup.mag_states or setup.relative_heading else None)
    hard_iron, field_n = solved.corrections.hard_iron_ut, solved.corrections.field_n_ut
    hard_iron_sigma = np.full(3, np.nan)
    if setup.mag_states:
        hard_iron = hard_iron + values.atVector(HARD_IRON)
        hard_iron_sigma = marginal_sigmas(marg, [HARD_IRON], 0, 3)[0]
        bh, bd = values.atVector(FIELD)
        decl = s.magnetic.declination_rad
        field_n = np.array([bh * math.cos(decl), bh * math.sin(decl), bd])
    cov = np.full((kf.size, 3, 3), np.nan)
    bias_sig_kf = np.full((kf.size, 3), np.nan)
    if sigma:
        cov = keyframe_covariances(marg, [X(k) for k in range(kf.size)], 0, 3, "smooth: sigma",
                                   params.sigma_keyframe_stride)
        bias_sig_kf = marginal_sigmas(marg, [B(i) for i in range(setup.n_nodes)], 0, 3)[setup.node]
    elif setup.relative_heading:
        cov[0] = marginal_blocks(marg, [X(0)], 0, 3, "smooth: sigma")[0]
    if widen and params.evidence_window_s > 0 and not setup.relative_heading:
        cov = cov * variance_factor(solved.graph, values, solved.final_error)
    corr = solved.corrections
    result = SmootherResult(
        t_s=s.t_s, q_nb_wxyz=dense_attitude(q_kf, solved.omega, s.dt_s, kf, s.t_s, bias_kf),
        sigma_rpy_rad=interp_columns(s.t_s, setup.t_kf, rpy_sigma(q_kf, cov)),
        gyro_bias_rad_s=bias_kf[keyframe_owner(kf, s.n, kf.size - 2)],
        gyro_bias_sigma_rad_s=interp_columns(s.t_s, setup.t_kf, bias_sig_kf),
        keyframe_t_s=setup.t_kf, iterations=solved.iterations, initial_error=solved.initial_error,
        final_error=solved.final_error, speed_source=s.speed.source if s.speed is not None else "none",
        hard_iron_ut=(hard_iron if (params.hard_iron_rounds and not setup.relative_heading) or setup.mag_states
                      else np.full(3, np.nan)),
        hard_iron_sigma_ut=hard_iron_sigma, field_n_ut=field_n, gyro_matrix=corr.gyro_matrix,
        lever_arm_m=corr.lever_arm_m, gyro_noise_rad_s_rthz=setup.gyro_noise_rad_s_rthz,
        gyro_noise_measured_rad_s_rthz=setup.gyro_noise_measured_rad_s_rthz, bias0_source=setup.bias0_source,
        mag_states=setup.mag_states,
        heading_reference=HEADING_RELATIVE if setup.relative_heading else HEADING_MAGNETIC)
    if not widen:
        return result
    mag_b = None if s.mag_b_ut is None else s.mag_b_ut - hard_iron
    return widen_sigma(result, s, specific_force(s, solved.omega, corr), mag_b, params, setup.soft_iron_known)


def part_setup(run: Run, params: SmootherParams, calibration: Calibration, bias_start: np.ndarray | None,
               heading_start: HeadingStart | None = None) -> PartSetup:
    """The prepared streams and the setup of one part of ``run``."""
    streams = prepare_streams(run, calibration, use_speed=params.use_speed)
    return prepare_part(streams, params, bias_start, run.meta.get("magnetometer_calibrated") is True, heading_start)


def solve_attitude_part(run: Run, params: SmootherParams, calibration: Calibration, bias_start: np.ndarray | None,
                        heading_start: HeadingStart | None = None) -> SmootherResult:
    """Smooth one gap-free part (or window) of a run: setup -> rounds -> result."""
    setup = part_setup(run, params, calibration, bias_start, heading_start)
    return attitude_result(setup, solve_rounds(setup, params), params)


def smooth_attitude(run: RunLike, params: SmootherParams | None = None,
                    calibration: Calibration | dict[str, Any] | None = None, workers: int = 1) -> SmootherResult:
    """Smooth ``run`` with the attitude model; never reads an attitude table.

    See `ahrsref.smoother.parts` for gaps and long runs.
    """
    return smooth_in_parts(run, params or SmootherParams(), as_calibration(calibration), solve_attitude_part,
                           workers)
