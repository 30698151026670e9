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
* heading: the same factor on the *horizontal* part of the window-averaged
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
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.geometry import (
    G0_M_S2,
    matrix_to_quat,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler_zyx,
    quat_to_matrix,
    quat_to_rotvec,
)
from ahrsref.progress import progress
from ahrsref.smoother import factors
from ahrsref.smoother.params import SmootherParams

#: Most keyframes one window may hold (see `smooth_in_parts`): the navigation
#: model has two variables a keyframe, and GTSAM's COLAMD fails near 120k.
MAX_WINDOW_KEYFRAMES = 40_000


@dataclass
class SmootherResult:
    """What the smoother estimated.

    Attributes:
        t_s: (N,) IMU sample times [s].
        q_nb_wxyz: (N, 4) smoothed attitude body -> NED.
        sigma_rpy_rad: (N, 3) 1-sigma of roll, pitch, yaw [rad].
        gyro_bias_rad_s: (N, 3) estimated gyro bias (piecewise constant per keyframe);
            with no Earth-rate model it holds the true bias plus the Earth rate in the body.
        gyro_bias_sigma_rad_s: (N, 3) 1-sigma of that bias (marginals, interpolated).
        keyframe_t_s: (K,) keyframe times [s].
        iterations: optimiser iterations; initial_error, final_error: graph errors.
        speed_source: where the centripetal correction's speed came from, or "none".
        hard_iron_ut, field_n_ut: (3,) residual hard iron (on top of any
            calibration) and nav-frame field [uT], graph states with
            ``mag_states`` (and/or refitted by ``hard_iron_rounds``); NaN when
            not estimated. hard_iron_sigma_ut: (3,) 1-sigma of that hard iron
            (marginals; NaN without ``mag_states``).
        gyro_matrix: (3, 3) gyro correction (I + E) fitted by ``gyro_scale_rounds``.
        lever_arm_m: (3,) lever arm fitted by ``lever_arm_rounds`` (zero when not fitted).
        For a run solved in parts, these four come from the longest part.
        model: the model that produced it (attitude or nav).
        gyro_noise_rad_s_rthz: the gyro density the graph used; and the white
            noise measured over the starting rest (NaN without one).
    """

    t_s: np.ndarray
    q_nb_wxyz: np.ndarray
    sigma_rpy_rad: np.ndarray
    gyro_bias_rad_s: np.ndarray
    gyro_bias_sigma_rad_s: np.ndarray
    keyframe_t_s: np.ndarray
    iterations: int
    initial_error: float
    final_error: float
    speed_source: str
    hard_iron_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    field_n_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    hard_iron_sigma_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    model: str = "attitude"
    gyro_noise_rad_s_rthz: float = float("nan")
    gyro_noise_measured_rad_s_rthz: float = float("nan")

    def table(self) -> Any:
        """The ``attitude/smoothed`` table (with bias columns ``bias_gx..`` [rad/s])."""
        import pandas as pd

        q, s, b = self.q_nb_wxyz, self.sigma_rpy_rad, self.gyro_bias_rad_s
        return pd.DataFrame({
            "t": self.t_s, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
            "sigma_roll": s[:, 0], "sigma_pitch": s[:, 1], "sigma_yaw": s[:, 2],
            "bias_gx": b[:, 0], "bias_gy": b[:, 1], "bias_gz": b[:, 2],
        })


def _segment_rotations(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gyro-integrated rotations inside keyframe intervals.

    Returns (N, 4): per sample j, keyframe k(j)'s body -> sample j's body; and
    (K - 1, 4): each whole interval, keyframe k -> keyframe k + 1.

    Vectorised over keyframe intervals: the loop runs over the position inside
    an interval (a few tens of steps), not over samples.
    """
    n = omega.shape[0]
    out = np.empty((n, 4))
    out[:] = (1.0, 0.0, 0.0, 0.0)
    starts = kf[:-1]
    lengths = np.diff(kf)
    dq = quat_from_rotvec(omega * dt[:, None])  # sample j -> j+1 step
    cur = np.tile([1.0, 0.0, 0.0, 0.0], (starts.size, 1))
    for m in range(1, int(lengths.max())):
        live = lengths > m
        idx = starts[live] + m
        cur[live] = quat_multiply(cur[live], dq[idx - 1])
        out[idx] = cur[live]
    last = kf[1:] - 1
    return out, quat_multiply(out[last], dq[last])


def _chain(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray, bias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dead-reckoned attitude (N, 4) relative to the first sample, and per keyframe (K, 4)."""
    seg, whole = _segment_rotations(omega - bias, dt, kf)
    q_kf = _running_product(whole)
    owner = np.searchsorted(kf, np.arange(omega.shape[0]), side="right") - 1
    owner = np.minimum(owner, kf.size - 1)
    q_all = quat_multiply(q_kf[owner], seg)
    return quat_normalize(q_all), q_kf


def _running_product(steps: np.ndarray) -> np.ndarray:
    """(K + 1, 4): identity, steps[0], steps[0] * steps[1], ... (Hamilton, normalised).

    Sequential by nature; plain float arithmetic is about 20x faster here than
    numpy on single quaternions.
    """
    out = np.empty((steps.shape[0] + 1, 4))
    w, x, y, z = 1.0, 0.0, 0.0, 0.0
    out[0] = (w, x, y, z)
    for i, (bw, bx, by, bz) in enumerate(steps.tolist(), start=1):
        w, x, y, z = (w * bw - x * bx - y * by - z * bz, w * bx + x * bw + y * bz - z * by,
                      w * by - x * bz + y * bw + z * bx, w * bz + x * by - y * bx + z * bw)
        inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
        out[i] = (w, x, y, z)
    return out


def _complementary(q_meas: np.ndarray, steps: np.ndarray, gain: float, gate_rad: float) -> np.ndarray:
    """A keyframe-rate complementary filter: the initial values of the graph.

    ``q_k+1 = q_k * steps[k]``, then pulled toward ``q_meas[k+1]`` by ``gain`` of
    the difference (by a tenth of that where the difference exceeds
    ``gate_rad``, so a magnet near the sensor cannot drag it far).
    """
    out = np.empty_like(q_meas)
    w, x, y, z = (float(v) for v in q_meas[0])
    out[0] = (w, x, y, z)
    meas = q_meas.tolist()
    for i, (bw, bx, by, bz) in enumerate(steps.tolist(), start=1):
        w, x, y, z = (w * bw - x * bx - y * by - z * bz, w * bx + x * bw + y * bz - z * by,
                      w * by - x * bz + y * bw + z * bx, w * bz + x * by - y * bx + z * bw)
        mw, mx, my, mz = meas[i]
        # e = q^-1 * q_meas
        ew = w * mw + x * mx + y * my + z * mz
        ex = w * mx - x * mw - y * mz + z * my
        ey = w * my + x * mz - y * mw - z * mx
        ez = w * mz - x * my + y * mx - z * mw
        if ew < 0.0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        s = math.sqrt(ex * ex + ey * ey + ez * ez)
        angle = 2.0 * math.atan2(s, ew)
        if s > 1e-12:
            g = gain if angle < gate_rad else 0.1 * gain
            half = 0.5 * g * angle
            k = math.sin(half) / s
            cw, cx, cy, cz = math.cos(half), ex * k, ey * k, ez * k
            w, x, y, z = (w * cw - x * cx - y * cy - z * cz, w * cx + x * cw + y * cz - z * cy,
                          w * cy - x * cz + y * cw + z * cx, w * cz + x * cy - y * cx + z * cw)
        inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
        out[i] = (w, x, y, z)
    return out


def _window_mean(values_n: np.ndarray, t: np.ndarray, t_kf: np.ndarray, half_s: float) -> np.ndarray:
    """Mean of ``values_n`` over ``[t_k - half, t_k + half]`` for each keyframe time."""
    c = np.vstack([np.zeros((1, values_n.shape[1])), np.cumsum(values_n, axis=0)])
    lo = np.minimum(np.searchsorted(t, t_kf - half_s, side="left"), t.size - 1)  # rounding can pass the end
    hi = np.searchsorted(t, t_kf + half_s, side="right")
    hi = np.maximum(hi, lo + 1)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def _triad_batch(down_b: np.ndarray, mag_b: np.ndarray, declination_rad: float) -> np.ndarray:
    """R_nb (K, 3, 3) from body-frame down directions and fields (K, 3)."""
    d = down_b / np.linalg.norm(down_b, axis=-1, keepdims=True)
    e = np.cross(d, mag_b)
    # a field along down gives no heading: fall back to any horizontal axis
    bad = np.linalg.norm(e, axis=-1) < 1e-9
    if bad.any():
        alt = np.where(np.abs(d[bad, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e[bad] = np.cross(d[bad], alt)
    e = e / np.linalg.norm(e, axis=-1, keepdims=True)
    n = np.cross(e, d)
    # rows: the magnetic nav axes in body coordinates, so this maps v_b to v_n
    r_nb_magnetic = np.stack([n, e, d], axis=-2)
    c, s = math.cos(declination_rad), math.sin(declination_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.einsum("ij,...jk->...ik", rz, r_nb_magnetic)


def _triad(down_b: np.ndarray, mag_b: np.ndarray, declination_rad: float) -> np.ndarray:
    """R_nb (3, 3) from one body-frame down direction and field."""
    return _triad_batch(np.asarray(down_b, dtype=np.float64)[None], np.asarray(mag_b, dtype=np.float64)[None],
                        declination_rad)[0]


def _speed(run: Run, t: np.ndarray,
           params: SmootherParams) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Forward speed [m/s] and its rate [m/s^2] at ``t``, and where they came from."""
    if not params.use_speed:
        return None, None, "none"
    if "speed" in run.aiding and len(run.aiding["speed"]) >= 2:
        sp = run.aiding["speed"]
        ts, us = sp["t"].to_numpy(), sp["speed_m_s"].to_numpy()
        return np.interp(t, ts, us), np.interp(t, ts, np.gradient(us, ts)), "aiding/speed"
    nominal = run.meta.get("nominal_speed_m_s")
    if isinstance(nominal, int | float) and nominal > 0:
        return np.full(t.shape, float(nominal)), np.zeros(t.shape), "meta.nominal_speed_m_s"
    return None, None, "none"


def _euler_jacobian(q: np.ndarray) -> np.ndarray:
    """d(roll, pitch, yaw)/d(body-frame perturbation) (K, 3, 3), numerically."""
    eps = 1e-6
    base = quat_to_euler_zyx(q)[:, ::-1]
    jac = np.empty((q.shape[0], 3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        e = quat_to_euler_zyx(quat_multiply(q, quat_from_rotvec(d)))[:, ::-1]
        diff = e - base
        diff = (diff + np.pi) % (2 * np.pi) - np.pi
        jac[:, :, i] = diff / eps
    return jac


def _dense(q_kf: np.ndarray, omega: np.ndarray, dt: np.ndarray, kf: np.ndarray, t: np.ndarray,
           bias_kf: np.ndarray) -> np.ndarray:
    """Attitude (N, 4) at every sample: the bias-corrected gyro integrated forward
    from each keyframe, its mismatch at the next keyframe spread linearly."""
    owner = np.minimum(np.searchsorted(kf, np.arange(omega.shape[0]), side="right") - 1, kf.size - 2)
    seg, whole = _segment_rotations(omega - bias_kf[owner], dt, kf)
    q_fwd = quat_multiply(q_kf[owner], seg)
    q_end = quat_multiply(q_kf[:-1], whole)
    mismatch = quat_to_rotvec(quat_multiply(quat_conjugate(q_end), q_kf[1:]))
    t_kf = t[kf]
    frac = (t - t_kf[owner]) / (t_kf[owner + 1] - t_kf[owner])
    q_out = quat_normalize(quat_multiply(q_fwd, quat_from_rotvec(mismatch[owner] * frac[:, None])))
    q_out[kf] = q_kf
    return q_out


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def lever_arm_matrix(omega: np.ndarray, t: np.ndarray, smooth_s: float = 0.05) -> np.ndarray:
    """(N, 3, 3) A with ``f_lever = A @ r``: ``omega x (omega x r) + alpha x r``.

    ``alpha`` is the derivative of the gyro after a ``smooth_s`` moving mean.
    """
    fs = 1.0 / float(np.median(np.diff(t)))
    width = max(1, round(smooth_s * fs))
    kernel = np.ones(width) / width
    om = np.column_stack([np.convolve(omega[:, i], kernel, mode="same") for i in range(3)])
    alpha = np.gradient(om, t, axis=0)
    s = _skew(om)
    return s @ s + _skew(alpha)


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


def initial_rest(t: np.ndarray, omega: np.ndarray, f_b: np.ndarray, params: SmootherParams) -> int:
    """Number of samples of the rest span the run starts with (0 if none).

    Rest: in every ``rest_window_s`` window the gyro's per-axis standard
    deviation stays below ``rest_gyro_std_rad_s`` and the accelerometer's
    below ``rest_accel_std_m_s2``; the span must last ``rest_min_s``.
    """
    fs = 1.0 / float(np.median(np.diff(t)))
    w = max(2, round(params.rest_window_s * fs))
    n_win = t.size // w
    if n_win == 0:
        return 0
    g = omega[: n_win * w].reshape(n_win, w, 3).std(axis=1).max(axis=1)
    a = f_b[: n_win * w].reshape(n_win, w, 3).std(axis=1).max(axis=1)
    still = (g < params.rest_gyro_std_rad_s) & (a < params.rest_accel_std_m_s2)
    first_moving = int(np.argmin(still)) if not still.all() else n_win
    n_rest = first_moving * w
    return n_rest if n_rest >= params.rest_min_s * fs else 0


def check_accelerometer_sign(run: Run, f_b: np.ndarray, mag_b: np.ndarray) -> float:
    """The measured dip [deg]; refuses a run whose accelerometer sign looks flipped.

    The gravity factor cannot tell f from -f and neither can the gyro (both
    obey the same kinematics); the field can: with down = -f / |f| the dip is
    asin(m . down / |m|), and a flipped accelerometer flips its sign. Checked
    against meta.json ``magnetic.dip_deg`` when the run has it.
    """
    down = -f_b / np.linalg.norm(f_b, axis=1, keepdims=True)
    m = mag_b / np.linalg.norm(mag_b, axis=1, keepdims=True)
    dip = float(np.degrees(np.arcsin(np.clip(np.median(np.sum(m * down, axis=1)), -1.0, 1.0))))
    expected = (run.meta.get("magnetic") or {}).get("dip_deg")
    if isinstance(expected, int | float) and abs(expected) > 10.0 and abs(dip) > 10.0 and dip * expected < 0:
        raise InputError(
            f"{run.name}: the accelerometer looks sign-flipped: the field dips {dip:+.0f} deg below the "
            f"accelerometer's horizontal, meta.json magnetic.dip_deg says {expected:+.0f} deg; the "
            "accelerometer must read the specific force (+9.81 m/s^2 along up at rest)")
    return dip


def interval_gyro(run: Run) -> np.ndarray:
    """(N, 3) gyro rate for each interval [t_k, t_k+1], per ``gyro_sample_covers``."""
    omega = run.omega_b_rad_s.copy()
    if gyro_covers(run) == "previous_interval":
        # sample k is the rate over [t_k-1, t_k]: the one for [t_k, t_k+1] is sample k + 1
        omega = np.vstack([omega[1:], omega[-1:]])
    return omega


def calibrated_mag(run: Run, calibration: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) field at the IMU times [uT], calibrated = soft_iron @ (raw - hard_iron),
    and (N,) whether a field sample lies within ``max(1 s, 2 x its interval)``
    (elsewhere the interpolation is only an extrapolation: no heading from it)."""
    assert run.mag is not None
    t = run.t_s
    t_mag = run.mag["t"].to_numpy()
    if t_mag.size == 0 or t_mag[-1] < t[0] - 1.0 or t_mag[0] > t[-1] + 1.0:
        raise InputError(f"{run.name}: the magnetometer has no sample in {t[0]:.2f}-{t[-1]:.2f} s "
                         "(expected a field for the heading)")
    mag = np.column_stack([np.interp(t, t_mag, run.mag[c].to_numpy()) for c in ("mx", "my", "mz")])
    reach = max(1.0, 2.0 * float(np.median(np.diff(t_mag)))) if t_mag.size > 1 else 1.0
    i = np.clip(np.searchsorted(t_mag, t), 1, max(t_mag.size - 1, 1))
    nearest = np.minimum(np.abs(t - t_mag[i - 1]), np.abs(t_mag[np.minimum(i, t_mag.size - 1)] - t))
    covered = nearest <= reach
    cal_mag = (calibration or {}).get("mag") or {}
    if "hard_iron_uT" in cal_mag:
        mag = mag - np.asarray(cal_mag["hard_iron_uT"], dtype=np.float64)
    if "soft_iron" in cal_mag:
        mag = mag @ np.asarray(cal_mag["soft_iron"], dtype=np.float64).T
    if not covered.all():
        warnings.warn(f"{run.name}: the magnetometer covers {100 * covered.mean():.0f} % of "
                      f"{t[0]:.2f}-{t[-1]:.2f} s; no heading factor where it has no sample within {reach:g} s",
                      AhrsrefWarning, stacklevel=3)
    return mag, covered


def sample_intervals(t: np.ndarray) -> np.ndarray:
    """(N,) dt_k = t_k+1 - t_k, the last one repeated."""
    dt = np.empty(t.size)
    dt[:-1] = np.diff(t)
    dt[-1] = dt[-2]
    return dt


def bias_nodes(t_kf: np.ndarray, interval_s: float) -> tuple[np.ndarray, int, np.ndarray]:
    """(node of each keyframe (K,), number of bias states, time of each state's first keyframe)."""
    node = np.floor((t_kf - t_kf[0]) / interval_s).astype(np.int64)
    node = np.concatenate([[0], np.cumsum(np.diff(node) > 0)])
    n_nodes = int(node[-1]) + 1
    return node, n_nodes, t_kf[np.searchsorted(node, np.arange(n_nodes))]


def rest_noise_density(x: np.ndarray, fs: float) -> float:
    """White-noise density [unit/sqrt(Hz)] of samples at rest: from first
    differences (std(dx) / sqrt 2, largest axis) over sqrt(fs), which slow
    motion barely touches (a vehicle cruising straight passes the rest test)."""
    if x.shape[0] < 10:
        return float("nan")
    return float(np.diff(x, axis=0).std(axis=0).max() / math.sqrt(2.0 * fs))


def gyro_covers(run: Run) -> str:
    """Which interval a gyro sample describes (meta ``gyro_sample_covers``).

    ``next_interval`` (the default; the simulator's): sample k is the rate over
    [t_k, t_k+1]. ``previous_interval`` (BROAD, and filters that integrate each
    sample as it arrives): over [t_k-1, t_k]. Getting it wrong lags the whole
    attitude by one sample: 1.3 deg of inclination on BROAD's fast trial 07.
    """
    value = str(run.meta.get("gyro_sample_covers", "next_interval"))
    if value not in ("next_interval", "previous_interval"):
        raise InputError(
            f"{run.name}: meta.json gyro_sample_covers = {value!r}, expected next_interval or previous_interval")
    return value


def marginals(graph: Any, values: Any, weak_priors: Any) -> Any:
    """``gtsam.Marginals``, falling back to a graph with very weak priors.

    LM's damping solves graphs whose Hessian is nearly singular (a direction
    only robust-down-weighted factors touch); ``Marginals`` then raises an
    indeterminate-system error. ``weak_priors(graph)`` adds priors far weaker
    than any data, so such a direction gets a large, honest sigma instead.
    """
    import gtsam

    try:
        return gtsam.Marginals(graph, values)
    except RuntimeError:
        regularised = gtsam.NonlinearFactorGraph(graph)
        weak_priors(regularised)
        return gtsam.Marginals(regularised, values)


def gauss_newton(graph: Any, values: Any, max_iterations: int, relative_error_tol: float) -> tuple[Any, int]:
    """Minimise ``graph`` from ``values`` by Gauss-Newton (METIS ordering), halving
    a step that raises the error; stop when an iteration lowers it by less than
    ``relative_error_tol`` of itself. Returns (values, iterations)."""
    import gtsam

    ordering = gtsam.Ordering.MetisNonlinearFactorGraph(graph)
    err = float(graph.error(values))
    its = 0
    while its < max_iterations:
        its += 1
        lin = graph.linearize(values)
        try:
            delta = lin.optimize(ordering)
        except RuntimeError:  # indeterminate (a direction only robust-down-weighted factors touch): damp it
            for key in values.keys():
                n = 3 if gtsam.Symbol(key).chr() in (ord("x"), ord("b"), ord("h")) else 2  # Rot3, biases, hard iron
                lin.add(gtsam.JacobianFactor(key, np.eye(n), np.zeros(n), gtsam.noiseModel.Isotropic.Sigma(n, 1.0)))
            try:
                delta = lin.optimize(ordering)
            except RuntimeError:
                break
        for _ in range(8):
            trial = values.retract(delta)
            new = float(graph.error(trial))
            if new <= err:
                break
            delta.scaleInPlace(0.5)
        else:
            break  # no step lowers the error: at the minimum to rounding
        values, old, err = trial, err, new
        if old - err <= relative_error_tol * old:
            break
    return values, its


def _update_gyro_matrix(gyro_matrix: np.ndarray, omega: np.ndarray, dt: np.ndarray, kf: np.ndarray,
                        bias_kf: np.ndarray, q_kf: np.ndarray, baseline_kf: int) -> np.ndarray:
    """Least-squares update of the gyro correction matrix from a solution.

    Over baselines of ``baseline_kf`` keyframes (long enough that the solution
    there is anchored by gravity and field, not by the gyro alone):
    y = log(R_k^T R_k+L) - log(gyro rotation k -> k+L, bias removed), x = the
    rate integral; y = dE x is fitted over all baselines and the correction
    becomes (I + dE) @ gyro_matrix. First order in the rotation over a
    baseline: best for turns about one axis at a time.
    """
    owner = np.minimum(np.searchsorted(kf, np.arange(omega.shape[0]), side="right") - 1, kf.size - 2)
    _, whole = _segment_rotations(omega - bias_kf[owner], dt, kf)
    gyro_q = _running_product(whole)  # gyro attitude at each keyframe, relative to the first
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


def _nan_result(t: np.ndarray) -> SmootherResult:
    nan3 = np.full((t.size, 3), np.nan)
    return SmootherResult(t_s=t, q_nb_wxyz=np.full((t.size, 4), np.nan), sigma_rpy_rad=nan3,
                          gyro_bias_rad_s=nan3, gyro_bias_sigma_rad_s=nan3, keyframe_t_s=np.zeros(0),
                          iterations=0, initial_error=0.0, final_error=0.0, speed_source="none")


def _concat(parts: list[tuple[SmootherResult, int, int]], t: np.ndarray) -> SmootherResult:
    """Join (result, first, last) pieces: rows first..last-1 of each result, in order."""
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name)[a:b] for r, a, b in parts])

    out = SmootherResult(
        t_s=t, q_nb_wxyz=cat("q_nb_wxyz"), sigma_rpy_rad=cat("sigma_rpy_rad"),
        gyro_bias_rad_s=cat("gyro_bias_rad_s"), gyro_bias_sigma_rad_s=cat("gyro_bias_sigma_rad_s"),
        keyframe_t_s=np.concatenate([r.keyframe_t_s[(r.keyframe_t_s >= r.t_s[a]) & (r.keyframe_t_s <= r.t_s[b - 1])]
                                     for r, a, b in parts]),
        iterations=sum(r.iterations for r, _, _ in parts),
        initial_error=sum(r.initial_error for r, _, _ in parts),
        final_error=sum(r.final_error for r, _, _ in parts),
        speed_source=next((r.speed_source for r, _, _ in parts if r.speed_source != "none"), "none"))
    longest = max(parts, key=lambda p: p[2] - p[1])[0]
    out.hard_iron_ut, out.field_n_ut = longest.hard_iron_ut, longest.field_n_ut
    out.hard_iron_sigma_ut = longest.hard_iron_sigma_ut
    out.gyro_matrix, out.lever_arm_m = longest.gyro_matrix, longest.lever_arm_m
    out.model = longest.model
    out.gyro_noise_rad_s_rthz = longest.gyro_noise_rad_s_rthz
    out.gyro_noise_measured_rad_s_rthz = parts[0][0].gyro_noise_measured_rad_s_rthz
    if out.q_nb_wxyz.shape[0] != t.size:  # pragma: no cover - a bug, not a user error
        raise AssertionError("stitched result does not cover the run")
    return out


def smooth_attitude(run: Run, params: SmootherParams | None = None,
                    calibration: dict[str, Any] | None = None) -> SmootherResult:
    """Smooth ``run`` with the attitude model; never reads an attitude table.

    See `smooth_in_parts` for gaps and long runs.
    """
    return smooth_in_parts(run, params or SmootherParams(), calibration, _smooth_part)


def smooth_in_parts(run: Run, params: SmootherParams, calibration: dict[str, Any] | None,
                    solve_part: Any) -> SmootherResult:
    """Solve ``run`` part by part with ``solve_part(run, params, calibration, bias_start)``.

    The run is split at gaps longer than ``gap_split_s`` (each part solved on
    its own: no factor bridges missing data), and parts longer than
    ``window_s`` are solved in windows overlapping by ``window_overlap_s``,
    stitched at the middle of each overlap (memory stays bounded, cost linear).
    Parts too short to smooth are left NaN, with a warning.
    """
    if run.mag is None:
        raise InputError(f"{run.name}: no magnetometer (mag.parquet): the attitude model needs it for heading")
    t = run.t_s
    if run.duration_s < 2.0 / params.keyframe_rate_hz:
        raise InputError(f"{run.name}: {run.duration_s:.3f} s of data is too short to smooth")
    cuts = np.flatnonzero(np.diff(t) > params.gap_split_s) + 1
    bounds = np.concatenate([[0], cuts, [t.size]])
    if cuts.size:
        listed = ", ".join(f"{t[c - 1]:.2f}-{t[c]:.2f} s" for c in cuts[:5])
        warnings.warn(f"{run.name}: {cuts.size} gap(s) longer than {params.gap_split_s:g} s ({listed}); "
                      "smoothed as separate parts", AhrsrefWarning, stacklevel=2)
    parts: list[tuple[SmootherResult, int, int]] = []
    # GTSAM's default (COLAMD) ordering, which Marginals uses, overflows the
    # stack near 120k variables (a segfault, GTSAM_NOTES pitfall 6): cap a
    # window's keyframes, at the keyframe rate the sample rate really gives
    step = max(1, round(run.sample_rate_hz / params.keyframe_rate_hz))
    window_s = min(params.window_s, MAX_WINDOW_KEYFRAMES * step / run.sample_rate_hz)
    overlap_s = min(params.window_overlap_s, 0.25 * window_s)
    # (keep_from, keep_to, solve_from, solve_to, part): rows kept, rows solved; solve None = too short
    windows: list[tuple[int, int, int | None, int | None, int]] = []
    for part, (a, b) in enumerate(itertools.pairwise(bounds)):
        a, b = int(a), int(b)
        span = t[b - 1] - t[a]
        if span < 2.0 / params.keyframe_rate_hz or b - a < 4:
            windows.append((a, b, None, None, part))
            continue
        for keep_from, keep_to, solve_from, solve_to in _window_spans(t, a, b, window_s, overlap_s):
            windows.append((keep_from, keep_to, solve_from, solve_to, part))
    bias_prev: np.ndarray | None = None
    for w, (a, b, s0, e0, part) in enumerate(progress(windows, "smooth: windows", total=len(windows),
                                                      unit="window")):
        if s0 is None or e0 is None:
            warnings.warn(f"{run.name}: {t[b - 1] - t[a]:.2f} s between gaps is too short to smooth; "
                          "left NaN", AhrsrefWarning, stacklevel=2)
            parts.append((_nan_result(t[a:b]), 0, b - a))
            bias_prev = None
            continue
        sub_run = run if (s0, e0) == (0, t.size) else run.slice(s0, e0)
        res = solve_part(sub_run, params, calibration, bias_prev)
        parts.append((res, a - s0, b - s0))
        nxt = windows[w + 1] if w + 1 < len(windows) else None
        # the next window of the same part starts inside this one: hand over the bias there
        bias_prev = (res.gyro_bias_rad_s[min(nxt[2] - s0, e0 - s0 - 1)] if nxt is not None and nxt[4] == part
                     and nxt[2] is not None else None)
    return _concat(parts, t)


def _window_spans(t: np.ndarray, a: int, b: int, window_s: float,
                  overlap_s: float) -> list[tuple[int, int, int, int]]:
    """Windows over rows [a, b): (keep_from, keep_to, solve_from, solve_to) each.

    Windows are ``window_s`` long, start ``window_s - overlap_s`` apart, and
    the last one ends at the part's end (so none is a sliver); each keeps the
    rows between the middles of its overlaps, so the kept rows tile [a, b).
    """
    t_end = float(t[b - 1])
    starts = [float(t[a])]
    while starts[-1] + window_s < t_end:
        nxt = starts[-1] + window_s - overlap_s
        if nxt + window_s >= t_end:
            nxt = t_end - window_s  # the last window: anchored to the end
        starts.append(nxt)
    solve_from = [min(max(int(np.searchsorted(t, s0, side="left")), a), b - 1) for s0 in starts]
    solve_to = [min(int(np.searchsorted(t, s0 + window_s, side="right")), b) for s0 in starts]
    solve_to[-1] = b
    mids = [int(np.searchsorted(t, 0.5 * (starts[w + 1] + starts[w] + window_s))) for w in range(len(starts) - 1)]
    keep = [a, *mids, b]
    return [(keep[w], keep[w + 1], solve_from[w], solve_to[w]) for w in range(len(starts))
            if keep[w] < keep[w + 1]]


def _smooth_part(run: Run, params: SmootherParams, calibration: dict[str, Any] | None,
                 bias_start: np.ndarray | None) -> SmootherResult:
    """Smooth one gap-free part (or window) of a run."""
    import gtsam
    from gtsam.symbol_shorthand import B, X
    from gtsam.symbol_shorthand import F as FLD
    from gtsam.symbol_shorthand import H as HI

    assert run.mag is not None
    t = run.t_s
    n = t.size
    fs = run.sample_rate_hz
    omega_raw = interval_gyro(run)
    mag, mag_covered = calibrated_mag(run, calibration)
    cal_mag = (calibration or {}).get("mag") or {}
    # a fit from poor coverage (calibrate's plane fallback) leaves the hard iron open
    calibrated = "hard_iron_uT" in cal_mag and cal_mag.get("coverage") != "poor"
    mag_states = params.mag_states == "on" or (
        params.mag_states == "auto" and not calibrated and run.meta.get("magnetometer_calibrated") is not True)
    hi_prior = params.hard_iron_prior_ut if calibrated else params.hard_iron_prior_uncalibrated_ut
    field_init = np.zeros(2)
    joint_graph: list[Any] = []  # build(..., mag_states=True) leaves the joint graph here
    bias0 = np.zeros(3)
    if calibration and "gyro_bias_rad_s" in calibration:
        bias0 = np.asarray(calibration["gyro_bias_rad_s"], dtype=np.float64)
    check_accelerometer_sign(run, run.f_b_m_s2, mag)
    n_rest = initial_rest(t, omega_raw, run.f_b_m_s2, params)
    if n_rest and not (calibration and "gyro_bias_rad_s" in calibration):
        bias0 = omega_raw[:n_rest].mean(axis=0)  # the bias the gyro shows at rest
    elif bias_start is not None:
        bias0 = bias_start  # where the previous window left it
    # the white noise the gyro shows at rest raises the density if it exceeds the
    # parameter (which also carries the gyro's other errors: BROAD wanted 6x its
    # white noise); it never lowers it
    gyro_noise_measured = rest_noise_density(omega_raw[:n_rest], fs) if n_rest else float("nan")
    gyro_noise = max(params.gyro_noise_rad_s_rthz, gyro_noise_measured) if n_rest else params.gyro_noise_rad_s_rthz
    decl = math.radians(float((run.meta.get("magnetic") or {}).get("declination_deg", 0.0)))

    dt = sample_intervals(t)
    step = max(1, round(fs / params.keyframe_rate_hz))
    kf = np.arange(0, n, step)
    if kf[-1] != n - 1:
        # the last sample is a keyframe; a trailing interval shorter than half a
        # step joins the one before (a few-sample ImuFactor is so stiff against
        # the rest that Cholesky fails on it: BROAD trial 30, 4 samples)
        if n - 1 - kf[-1] < step / 2 and kf.size > 1:
            kf[-1] = n - 1
        else:
            kf = np.append(kf, n - 1)
    t_kf = t[kf]
    speed, speed_rate, speed_source = _speed(run, t, params)

    north = gtsam.Unit3(np.array([math.cos(decl), math.sin(decl), 0.0]))
    up_ref = gtsam.Unit3(np.array([0.0, 0.0, -1.0]))
    zero3 = np.zeros(3)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k)
    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(params.mag_cauchy_k)
    pim_params = gtsam.PreintegratedRotationParams()
    pim_params.setGyroscopeCovariance(np.eye(3) * gyro_noise**2)
    # bias states: node[k] is the one keyframe k's interval uses; t_node its first keyframe's time
    node, n_nodes, t_node = bias_nodes(t_kf, params.bias_interval_s)
    lm = gtsam.LevenbergMarquardtParams()
    lm.setOrderingType("METIS")
    lm.setMaxIterations(params.max_iterations)
    lm.setRelativeErrorTol(params.relative_error_tol)

    def specific_force(omega: np.ndarray, lever_m: np.ndarray) -> np.ndarray:
        """The accelerometer less what is not gravity and is known: the vehicle's
        own acceleration from its speed, and the lever-arm term."""
        f_b = run.f_b_m_s2.copy()
        if speed is not None and speed_rate is not None:
            v_b = np.zeros((n, 3))
            v_b[:, 0] = speed
            f_b = f_b - np.cross(omega, v_b)  # centripetal
            f_b[:, 0] -= speed_rate  # along-track acceleration (no sideslip)
        if lever_a is not None and lever_m.any():
            f_b = f_b - np.einsum("nij,j->ni", lever_a, lever_m)
        return f_b

    def build(omega: np.ndarray, mag: np.ndarray, f_b: np.ndarray,
              frame: tuple[np.ndarray, np.ndarray] | None = None,
              mag_states: bool = False) -> tuple[Any, np.ndarray, np.ndarray]:
        """The graph for gyro rates ``omega``; also the gravity and field averages.

        ``frame`` = (per-sample, per-keyframe) attitudes in which the windows
        are averaged; None: the gyro dead-reckoned from the first sample.
        """
        q_dr, q_dr_kf = _chain(omega, dt, kf, bias0) if frame is None else frame
        if frame is None:
            half_g, half_m = params.gravity_window_s / 2, params.mag_window_s / 2
        else:
            half_g, half_m = params.refined_gravity_window_s / 2, params.refined_mag_window_s / 2
        f_n = quat_rotate(q_dr, f_b)
        f_avg_n = _window_mean(f_n, t, t_kf, half_g)
        spread = np.sqrt(np.maximum(
            _window_mean(np.sum(f_n**2, axis=1)[:, None], t, t_kf, half_g)[:, 0] - np.sum(f_avg_n**2, axis=1), 0.0))
        f_avg_b = quat_rotate(quat_conjugate(q_dr_kf), f_avg_n)
        m_avg_b = quat_rotate(quat_conjugate(q_dr_kf), _window_mean(quat_rotate(q_dr, mag), t, t_kf, half_m))
        dev = _window_mean(np.abs(np.linalg.norm(f_b, axis=1) - G0_M_S2)[:, None], t, t_kf, half_g)[:, 0]
        rate = _window_mean(np.linalg.norm(omega, axis=1)[:, None], t, t_kf, half_g)[:, 0]
        sig_g = (params.gravity_sigma_rad + params.gravity_sigma_per_m_s2 * dev + params.gravity_sigma_per_rad_s * rate
                 + params.gravity_sigma_per_spread * spread)

        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorVector(B(0), bias0, gtsam.noiseModel.Isotropic.Sigma(3, params.bias_prior_rad_s)))
        # gyro scale-factor / misalignment error as extra noise: over an interval dt
        # it gives k |omega| dt of angle, white-noise density^2 = k^2 |omega|^2 dt
        half_kf = 0.5 / params.keyframe_rate_hz
        rate_kf = _window_mean(np.linalg.norm(omega, axis=1)[:, None] ** 2, t, t_kf + half_kf, half_kf)[:, 0]
        for k in progress(range(kf.size - 1), "smooth: build", total=kf.size - 1, unit="kf"):
            extra = params.gyro_scale_error**2 * rate_kf[k] * float(t_kf[k + 1] - t_kf[k])
            if extra > 1e-3 * gyro_noise**2:
                p_k = gtsam.PreintegratedRotationParams()
                p_k.setGyroscopeCovariance(np.eye(3) * (gyro_noise**2 + extra))
                pim = gtsam.PreintegratedAhrsMeasurements(p_k, bias0)
            else:
                pim = gtsam.PreintegratedAhrsMeasurements(pim_params, bias0)
            for j in range(kf[k], kf[k + 1]):
                pim.integrateMeasurement(omega[j], float(dt[j]))
            graph.add(gtsam.AHRSFactor(X(k), X(k + 1), B(int(node[k])), pim))
        for i in range(n_nodes - 1):
            dti = float(t_node[i + 1] - t_node[i])
            graph.add(gtsam.BetweenFactorVector(
                B(i), B(i + 1), zero3,
                gtsam.noiseModel.Isotropic.Sigma(3, max(params.bias_rw_rad_s_rts * math.sqrt(dti), 1e-12))))
        # MagFactor1 predicts R_nb^T (scale * direction): a 3-D residual that, unlike
        # AttitudeFactorRot3's, punishes an upside-down (or 180 deg heading) solution
        f_norm = np.linalg.norm(f_avg_b, axis=1)
        for k in range(kf.size):
            graph.add(gtsam.MagFactor1(
                X(k), f_avg_b[k], float(f_norm[k]), up_ref, zero3,
                gtsam.noiseModel.Robust.Create(
                    huber, gtsam.noiseModel.Isotropic.Sigma(3, float(sig_g[k] * f_norm[k])))))
        # down for the projection: the accelerometer averaged over the field's own
        # window (a tilt error d becomes about tan(dip) * d of heading)
        f_mwin_b = f_avg_b if half_m == half_g else quat_rotate(
            quat_conjugate(q_dr_kf), _window_mean(f_n, t, t_kf, half_m))
        d = -f_mwin_b / np.linalg.norm(f_mwin_b, axis=1, keepdims=True)
        m_h = m_avg_b - np.sum(m_avg_b * d, axis=1, keepdims=True) * d
        m_h_norm = np.linalg.norm(m_h, axis=1)
        use = (m_h_norm > 1e-6) & mag_covered[kf]
        joint = gtsam.NonlinearFactorGraph()
        if mag_states:
            joint.push_back(graph)  # the same gyro and gravity factors, shared
        for k in np.flatnonzero(use).tolist():
            graph.add(gtsam.MagFactor1(X(k), m_h[k], float(m_h_norm[k]), north, zero3,
                                       gtsam.noiseModel.Robust.Create(cauchy, gtsam.noiseModel.Isotropic.Sigma(
                                           3, params.mag_sigma_rad * float(m_h_norm[k])))))
        if not mag_states:
            return graph, f_avg_b, m_avg_b
        joint_graph[:] = [joint]
        graph_j = joint
        # hard iron H(0) and field F(0) = (Bh, Bd) as variables (smoother/factors.py), at
        # mag_state_rate_hz with the sigma scaled to carry the 10 Hz factors' information
        r_dr = quat_to_matrix(q_dr).reshape(n, 9)
        a_win = np.einsum("kji,kjl->kil", quat_to_matrix(q_dr_kf),
                          _window_mean(r_dr, t, t_kf, half_m).reshape(-1, 3, 3))
        every = max(1, round(params.keyframe_rate_hz / params.mag_state_rate_hz))
        scale = math.sqrt(every)
        north_v = np.array([math.cos(decl), math.sin(decl), 0.0])
        huber_v = gtsam.noiseModel.mEstimator.Huber.Create(params.gravity_huber_k)
        vert_model = gtsam.noiseModel.Robust.Create(
            huber_v, gtsam.noiseModel.Isotropic.Sigma(1, params.mag_vertical_sigma_ut * scale))
        for k in np.flatnonzero(use)[::every].tolist():
            graph_j.add(factors.heading_factor(X(k), HI(0), FLD(0), m_avg_b[k], a_win[k], d[k], north_v,
                                             gtsam.noiseModel.Robust.Create(cauchy, gtsam.noiseModel.Isotropic.Sigma(
                                                 3, params.mag_sigma_rad * float(m_h_norm[k]) * scale))))
            graph_j.add(factors.vertical_factor(HI(0), FLD(0), m_avg_b[k], a_win[k], d[k], vert_model))
        graph_j.add(gtsam.PriorFactorVector(HI(0), zero3, gtsam.noiseModel.Isotropic.Sigma(3, hi_prior)))
        field0 = np.array([np.median(m_h_norm[use]) if use.any() else 1.0,
                           np.median(np.sum(m_avg_b * d, axis=1)[use]) if use.any() else 0.0])
        graph_j.add(gtsam.PriorFactorVector(FLD(0), field0, gtsam.noiseModel.Isotropic.Sigma(2, 1e3)))
        field_init[:] = field0
        return graph, f_avg_b, m_avg_b

    # gyro correction: omega_true = (I + E) omega_raw - bias, E re-estimated between solves
    gyro_matrix = np.eye(3)
    values: Any = None
    iterations = 0
    initial_error = final_error = float("nan")
    frame = None
    actions = ["scale"] * params.gyro_scale_rounds + ["lever"] * params.lever_arm_rounds + \
        ["hard_iron"] * params.hard_iron_rounds + ["window"] * params.window_rounds
    hard_iron = np.zeros(3)
    field_n = np.full(3, np.nan)
    lever_m = np.zeros(3)
    lever_a = lever_arm_matrix(omega_raw, t) if params.lever_arm_rounds else None
    for rnd in range(len(actions) + 1):
        omega = omega_raw @ gyro_matrix.T
        last = rnd == len(actions)
        graph, f_avg_b, m_avg_b = build(omega, mag - hard_iron, specific_force(omega, lever_m), frame,
                                        mag_states=mag_states and last)
        if values is None:
            # initial values: the gyro pulled gently toward TRIAD(gravity, field) at
            # each keyframe (TRIAD alone starts the robust heading factors on
            # disturbed fields: BROAD trial 32 then settled 90 deg off; the gyro
            # alone drifts over a long log and LM then needs ~80 iterations)
            _, q_dr_kf = _chain(omega, dt, kf, bias0)
            steps = quat_multiply(quat_conjugate(q_dr_kf[:-1]), q_dr_kf[1:])
            q_triad = matrix_to_quat(_triad_batch(-f_avg_b, m_avg_b, decl))
            r_init = quat_to_matrix(_complementary(q_triad, steps, params.init_gain,
                                                   math.radians(params.init_gate_deg)))
            values = gtsam.Values()
            for k in range(kf.size):
                values.insert(X(k), gtsam.Rot3(r_init[k]))
            for i in range(n_nodes):
                values.insert(B(i), bias0)
            initial_error = float(graph.error(values))
        # with magnetometer states the last solve is the Gauss-Newton below: from the
        # same start it reached the LM-then-GN solution in half the time (BROAD mean
        # total 2.04 vs 2.03 deg with states forced on; simulated runs identical)
        if not (mag_states and last):
            opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
            values = opt.optimize()
            iterations += int(opt.iterations())
        final_error = float(graph.error(values))
        if rnd == len(actions):
            break
        r_sol = np.stack([values.atRot3(X(k)).matrix() for k in range(kf.size)])
        q_sol = matrix_to_quat(r_sol)
        bias_kf = np.stack([values.atVector(B(i)) for i in range(n_nodes)])[node]
        if actions[rnd] == "scale":
            gyro_matrix = _update_gyro_matrix(gyro_matrix, omega, dt, kf, bias_kf, q_sol,
                                              round(params.gyro_scale_baseline_s * params.keyframe_rate_hz))
        elif actions[rnd] == "lever":
            q_dense = _dense(q_sol, omega, dt, kf, t, bias_kf)
            gravity_f_b = quat_rotate(quat_conjugate(q_dense), [0.0, 0.0, -G0_M_S2])
            resid = specific_force(omega, np.zeros(3)) - gravity_f_b
            assert lever_a is not None  # built when lever_arm_rounds > 0
            lever_m = fit_lever_arm(lever_a, resid, params.lever_arm_prior_m)
        elif actions[rnd] == "hard_iron":
            hard_iron, field_n, _ = fit_hard_iron(r_sol, m_avg_b + hard_iron, params.hard_iron_prior_ut)
        else:  # average the next windows in the solved attitude instead of the raw gyro's
            frame = (_dense(q_sol, omega, dt, kf, t, bias_kf), q_sol)
    graph_final = graph
    if mag_states:
        # the hard iron and the field join the graph; GTSAM's optimisers would call
        # the Python factors with copied Values (GTSAM_NOTES pitfall 5), so a
        # Gauss-Newton loop driven from here solves it
        graph_final = joint_graph[0]
        values.insert(HI(0), zero3)
        values.insert(FLD(0), field_init.copy())
        values, its = gauss_newton(graph_final, values, params.max_iterations, params.relative_error_tol)
        iterations += its
        final_error = float(graph_final.error(values))
    r_est = np.stack([values.atRot3(X(k)).matrix() for k in range(kf.size)])

    q_kf = matrix_to_quat(r_est)
    bias_node = np.stack([values.atVector(B(i)) for i in range(n_nodes)])
    bias_kf = bias_node[node]
    def weak(g: Any) -> None:
        for k in range(kf.size):
            g.add(gtsam.PriorFactorRot3(X(k), values.atRot3(X(k)), gtsam.noiseModel.Isotropic.Sigma(3, 10.0)))
        for i in range(n_nodes):
            g.add(gtsam.PriorFactorVector(B(i), values.atVector(B(i)), gtsam.noiseModel.Isotropic.Sigma(3, 10.0)))
        if mag_states:
            g.add(gtsam.PriorFactorVector(HI(0), values.atVector(HI(0)), gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
            g.add(gtsam.PriorFactorVector(FLD(0), values.atVector(FLD(0)), gtsam.noiseModel.Isotropic.Sigma(2, 1e3)))

    marg = marginals(graph_final, values, weak)
    hard_iron_sigma = np.full(3, np.nan)
    if mag_states:
        hard_iron = hard_iron + values.atVector(HI(0))
        hard_iron_sigma = np.sqrt(np.maximum(np.diag(marg.marginalCovariance(HI(0))), 0.0))
        bh, bd = values.atVector(FLD(0))
        field_n = np.array([bh * math.cos(decl), bh * math.sin(decl), bd])
    cov = np.empty((kf.size, 3, 3))
    for k in progress(range(kf.size), "smooth: sigma", total=kf.size, unit="kf"):
        cov[k] = marg.marginalCovariance(X(k))
    bias_sig_node = np.stack([np.sqrt(np.maximum(np.diag(marg.marginalCovariance(B(i))), 0.0))
                              for i in range(n_nodes)])
    bias_sig_kf = bias_sig_node[node]
    jac = _euler_jacobian(q_kf)
    cov_rpy = np.einsum("kij,kjl,kml->kim", jac, cov, jac)
    sig_kf = np.sqrt(np.maximum(np.diagonal(cov_rpy, axis1=1, axis2=2), 0.0))

    owner = np.minimum(np.searchsorted(kf, np.arange(n), side="right") - 1, kf.size - 2)
    q_out = _dense(q_kf, omega, dt, kf, t, bias_kf)
    sigma = np.column_stack([np.interp(t, t_kf, sig_kf[:, i]) for i in range(3)])
    bias_sig = np.column_stack([np.interp(t, t_kf, bias_sig_kf[:, i]) for i in range(3)])
    return SmootherResult(t_s=t, q_nb_wxyz=q_out, sigma_rpy_rad=sigma, gyro_bias_rad_s=bias_kf[owner],
                          gyro_bias_sigma_rad_s=bias_sig,
                          keyframe_t_s=t_kf, iterations=iterations, initial_error=initial_error,
                          final_error=final_error, speed_source=speed_source,
                          hard_iron_ut=hard_iron if params.hard_iron_rounds or mag_states else np.full(3, np.nan),
                          hard_iron_sigma_ut=hard_iron_sigma, field_n_ut=field_n, gyro_matrix=gyro_matrix,
                          lever_arm_m=lever_m,
                          gyro_noise_rad_s_rthz=gyro_noise, gyro_noise_measured_rad_s_rthz=gyro_noise_measured)
