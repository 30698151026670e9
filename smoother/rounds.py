"""Refit rounds: corrections fitted to a solution between solves, and the specific force they change.

A typed `Corrections` (gyro matrix, lever arm, residual hard iron and field,
the attitude frame the windows are averaged in) is updated by one function
per round kind (`REFITS`), in the order of `schedule`:

* ``scale`` (``gyro_scale_rounds``): ``omega_true = (I + E) omega_raw - bias``,
  E by regressing the solution's keyframe-to-keyframe rotation, less the
  bias-corrected gyro's, on the rate integral (`update_gyro_matrix`);
* ``lever`` (``lever_arm_rounds``): a lever arm r, the accelerometer's offset
  from the rotation centre: ``omega x (omega x r) + alpha x r`` fitted to the
  specific force less gravity in the solved attitude (`fit_lever_arm`);
* ``hard_iron`` (``hard_iron_rounds``): ``m_b = R_nb^T m_n + h`` by
  Cauchy-reweighted least squares (`fit_hard_iron`);
* ``window`` (``window_rounds``): the next windows averaged in the solved
  attitude instead of the gyro's dead reckoning.

`specific_force`: the accelerometer less what is not gravity and is known: the
vehicle's own acceleration from its forward speed u (``omega x (u, 0, 0)``
and ``du/dt`` along x: no sideslip) and the lever-arm term.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ahrsref.calibration.streams import SensorStreams
from ahrsref.geometry import (
    G0_M_S2,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_running_product,
    quat_to_rotvec,
    skew,
)
from ahrsref.smoother.integration import dense_attitude, keyframe_owner, segment_rotations
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.setup import PartSetup


@dataclass(frozen=True)
class Corrections:
    """What the rounds have fitted so far.

    Attributes:
        gyro_matrix: (3, 3) I + E. lever_arm_m: (3,) r [m]; lever_a: (N, 3, 3) or None (no lever rounds).
        hard_iron_ut: (3,) residual hard iron [uT]; field_n_ut: (3,) nav-frame field (NaN: not fitted).
        frame: (per-sample (N, 4), per-keyframe (K, 4)) attitudes to average the windows in, or None.
    """

    gyro_matrix: np.ndarray
    lever_arm_m: np.ndarray
    lever_a: np.ndarray | None
    hard_iron_ut: np.ndarray
    field_n_ut: np.ndarray
    frame: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def start(cls, streams: SensorStreams, params: SmootherParams) -> Corrections:
        lever_a = lever_arm_matrix(streams.omega_b_rad_s, streams.t_s) if params.lever_arm_rounds else None
        return cls(gyro_matrix=np.eye(3), lever_arm_m=np.zeros(3), lever_a=lever_a, hard_iron_ut=np.zeros(3),
                   field_n_ut=np.full(3, np.nan))


@dataclass(frozen=True)
class Solution:
    """A solve's keyframe attitudes and biases, and the inputs it was solved with.

    Attributes:
        r_nb: (K, 3, 3); q_nb_wxyz: (K, 4); bias_kf: (K, 3) [rad/s].
        omega: (N, 3) the corrected gyro; mag_b_ut: (K, 3) averaged field (hard iron removed) [uT].
    """

    r_nb: np.ndarray
    q_nb_wxyz: np.ndarray
    bias_kf: np.ndarray
    omega: np.ndarray
    mag_b_ut: np.ndarray


def specific_force(streams: SensorStreams, omega: np.ndarray, corr: Corrections) -> np.ndarray:
    """(N, 3) the accelerometer less the known non-gravity terms (see the module docs)."""
    f_b = streams.f_b_m_s2.copy()
    if streams.speed is not None:
        v_b = np.zeros((streams.n, 3))
        v_b[:, 0] = streams.speed.speed_m_s
        f_b = f_b - np.cross(omega, v_b)  # centripetal
        f_b[:, 0] -= streams.speed.rate_m_s2  # along-track acceleration (no sideslip)
    if corr.lever_a is not None and corr.lever_arm_m.any():
        f_b = f_b - np.einsum("nij,j->ni", corr.lever_a, corr.lever_arm_m)
    return f_b


def schedule(params: SmootherParams) -> list[str]:
    """The round kinds in order: scale, lever, hard_iron, window (each as often as its parameter says)."""
    return (["scale"] * params.gyro_scale_rounds + ["lever"] * params.lever_arm_rounds
            + ["hard_iron"] * params.hard_iron_rounds + ["window"] * params.window_rounds)


def _refit_scale(corr: Corrections, setup: PartSetup, sol: Solution, params: SmootherParams) -> Corrections:
    baseline_kf = round(params.gyro_scale_baseline_s * params.keyframe_rate_hz)
    return replace(corr, gyro_matrix=update_gyro_matrix(corr.gyro_matrix, sol.omega, setup.streams.dt_s, setup.kf,
                                                        sol.bias_kf, sol.q_nb_wxyz, baseline_kf))


def _refit_lever(corr: Corrections, setup: PartSetup, sol: Solution, params: SmootherParams) -> Corrections:
    s = setup.streams
    q_dense = dense_attitude(sol.q_nb_wxyz, sol.omega, s.dt_s, setup.kf, s.t_s, sol.bias_kf)
    gravity_f_b = quat_rotate(quat_conjugate(q_dense), [0.0, 0.0, -G0_M_S2])
    resid = specific_force(s, sol.omega, replace(corr, lever_arm_m=np.zeros(3))) - gravity_f_b
    assert corr.lever_a is not None  # built when lever_arm_rounds > 0
    return replace(corr, lever_arm_m=fit_lever_arm(corr.lever_a, resid, params.lever_arm_prior_m))


def _refit_hard_iron(corr: Corrections, setup: PartSetup, sol: Solution, params: SmootherParams) -> Corrections:
    h, m_n, _ = fit_hard_iron(sol.r_nb, sol.mag_b_ut + corr.hard_iron_ut, params.hard_iron_prior_ut)
    return replace(corr, hard_iron_ut=h, field_n_ut=m_n)


def _refit_window(corr: Corrections, setup: PartSetup, sol: Solution, params: SmootherParams) -> Corrections:
    s = setup.streams
    return replace(corr, frame=(dense_attitude(sol.q_nb_wxyz, sol.omega, s.dt_s, setup.kf, s.t_s, sol.bias_kf),
                                sol.q_nb_wxyz))


#: One refit per round kind.
REFITS: dict[str, Callable[[Corrections, PartSetup, Solution, SmootherParams], Corrections]] = {
    "scale": _refit_scale, "lever": _refit_lever, "hard_iron": _refit_hard_iron, "window": _refit_window}


def lever_arm_matrix(omega: np.ndarray, t: np.ndarray, smooth_s: float = 0.05) -> np.ndarray:
    """(N, 3, 3) A with ``f_lever = A @ r``: ``omega x (omega x r) + alpha x r``.

    ``alpha`` is the derivative of the gyro after a ``smooth_s`` moving mean.
    """
    fs = 1.0 / float(np.median(np.diff(t)))
    width = max(1, round(smooth_s * fs))
    kernel = np.ones(width) / width
    om = np.column_stack([np.convolve(omega[:, i], kernel, mode="same") for i in range(3)])
    alpha = np.gradient(om, t, axis=0)
    s = skew(om)
    return s @ s + skew(alpha)


def fit_lever_arm(a: np.ndarray, resid: np.ndarray, prior_m: float, noise_m_s2: float = 1.0) -> np.ndarray:
    """Lever arm r [m] (3,) with ``resid ~ A @ r``: least squares, zero-mean prior ``prior_m``."""
    ata = np.einsum("nji,njk->ik", a, a) + np.eye(3) * (noise_m_s2 / prior_m) ** 2
    atb = np.einsum("nji,nj->i", a, resid)
    out: np.ndarray = np.linalg.solve(ata, atb)
    return out


def fit_hard_iron(r_nb: np.ndarray, m_b: np.ndarray, prior_ut: float, noise_ut: float = 1.0,
                  iterations: int = 8) -> tuple[np.ndarray, np.ndarray, float]:
    """Residual hard iron h and nav-frame field m_n from attitudes and fields.

    Model ``m_b = R_nb^T m_n + h`` (linear in both), solved by iteratively
    reweighted least squares with a Cauchy weight of scale ``noise_ut`` (so a
    disturbed window barely counts) and a zero-mean prior of sigma
    ``prior_ut`` on h (so little rotation cannot send h astray).
    Returns (h (3,), m_n (3,), weighted residual RMS [uT]).
    """
    k = r_nb.shape[0]
    a = np.zeros((k, 3, 6))
    a[:, :, :3] = np.transpose(r_nb, (0, 2, 1))
    a[:, :, 3:] = np.eye(3)
    w = np.ones(k)
    prior = np.zeros((6, 6))
    prior[3:, 3:] = np.eye(3) * (noise_ut / prior_ut) ** 2
    x = np.zeros(6)
    for _ in range(iterations):
        ata = np.einsum("k,kij,kil->jl", w, a, a) + prior * w.sum() / k
        atb = np.einsum("k,kij,ki->j", w, a, m_b)
        x = np.linalg.solve(ata, atb)
        r = np.linalg.norm(m_b - np.einsum("kij,j->ki", a, x), axis=1)
        w = 1.0 / (1.0 + (r / noise_ut) ** 2)
    rms = float(np.sqrt(np.sum(w * r**2) / np.sum(w)))
    return x[3:], x[:3], rms


def update_gyro_matrix(gyro_matrix: np.ndarray, omega: np.ndarray, dt: np.ndarray, kf: np.ndarray,
                        bias_kf: np.ndarray, q_kf: np.ndarray, baseline_kf: int) -> np.ndarray:
    """Least-squares update of the gyro correction matrix from a solution.

    Over baselines of ``baseline_kf`` keyframes (long enough that the solution
    there is anchored by gravity and field, not by the gyro alone):
    y = log(R_k^T R_k+L) - log(gyro rotation k -> k+L, bias removed), x = the
    rate integral; y = dE x is fitted over all baselines and the correction
    becomes (I + dE) @ gyro_matrix. First order in the rotation over a
    baseline: best for turns about one axis at a time.
    """
    owner = keyframe_owner(kf, omega.shape[0], kf.size - 2)
    _, whole = segment_rotations(omega - bias_kf[owner], dt, kf)
    gyro_q = quat_running_product(whole)  # gyro attitude at each keyframe, relative to the first
    lag = max(1, min(baseline_kf, kf.size - 1))
    gyro_rel = quat_multiply(quat_conjugate(gyro_q[:-lag]), gyro_q[lag:])
    solved = quat_multiply(quat_conjugate(q_kf[:-lag]), q_kf[lag:])
    y = quat_to_rotvec(solved) - quat_to_rotvec(gyro_rel)
    c = np.vstack([np.zeros((1, 3)), np.cumsum((omega - bias_kf[owner]) * dt[:, None], axis=0)])
    x = c[kf[lag:]] - c[kf[:-lag]]
    # keep baselines whose rotation is small enough for the first-order model
    ok = np.linalg.norm(quat_to_rotvec(gyro_rel), axis=1) < 2.5
    xx = x[ok].T @ x[ok]
    if not ok.any() or np.linalg.cond(xx) > 1e8:  # motion about too few axes: E not observable
        return gyro_matrix
    d_e = (y[ok].T @ x[ok]) @ np.linalg.inv(xx)
    return (np.eye(3) + d_e) @ gyro_matrix
