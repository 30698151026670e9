"""Alignment of an estimate to a reference: time offset, mounting, heading offset.

Model and signs (DESIGN.md, all "estimate minus reference"):

    q_est(t) = Rz(heading_offset) * q_ref(t - time_offset) * R_mount * (error)

* ``time_offset_s`` > 0 when the estimate lags: it is what must be subtracted
  from the estimate's time stamps. Found by cross-correlating the angular-rate
  magnitudes of the two attitude series (|omega| is blind to mounting and to
  a heading offset), on a common uniform grid, refined below one sample by a
  parabola through the peak and its neighbours.
* ``R_mount`` = ref^-1 * est in the body frame (``mount_rpy_deg``: its ZYX
  angles). Body rates transform as omega_est = R_mount^T omega_ref, which a
  heading offset does not touch: the mounting is the orthogonal Procrustes
  (Kabsch) solution on the two body-rate series. That separates mount yaw
  from a heading offset on a near-level vehicle, where attitudes alone see
  only their sum. It needs rotation about two axes at least; with less, the
  mount comes from the mean body-frame attitude residual (its yaw then set to
  zero when a heading offset is also fitted) and a note says so.
* ``heading_offset_deg``: estimate heading minus reference heading, a
  nav-frame rotation about the vertical: the circular mean of the heading
  error after the mounting is removed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref.geometry import (
    matrix_to_quat,
    quat_conjugate,
    quat_from_euler_zyx,
    quat_interp,
    quat_multiply,
    quat_to_euler_zyx,
    quat_to_matrix,
    quat_to_rotvec,
)

#: Largest time offset searched [s].
MAX_OFFSET_S = 2.0
#: Body-rate scatter [rad/s] an axis needs (RMS) to take part in the mount fit.
MIN_RATE_RAD_S = math.radians(0.5)


@dataclass
class Alignment:
    """What was estimated and removed (zeros where not asked for)."""

    time_offset_s: float = 0.0
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_offset_deg: float = 0.0
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"time_offset_s": self.time_offset_s, "mount_rpy_deg": list(self.mount_rpy_deg),
                "heading_offset_deg": self.heading_offset_deg}

    @property
    def mount_quat(self) -> np.ndarray:
        r, p, y = (math.radians(a) for a in self.mount_rpy_deg)
        out: np.ndarray = quat_from_euler_zyx(y, p, r)
        return out


def in_threads(*calls: Callable[[], Any]) -> list[Any]:
    """The results of ``calls``, run side by side in threads. numpy lets go of the GIL
    inside its loops over large arrays, so array work on two cores takes about half
    the time; an exception of a call is raised here."""
    if len(calls) < 2:
        return [c() for c in calls]
    with ThreadPoolExecutor(max_workers=len(calls)) as pool:
        futures = [pool.submit(c) for c in calls]
        return [f.result() for f in futures]


def body_rates(t: np.ndarray, q: np.ndarray, baseline_s: float = 0.0) -> np.ndarray:
    """(N, 3) body rates [rad/s] from an attitude series: log(q_{k-L}^-1 q_{k+L}) over
    the time between them, with L samples each side making up ``baseline_s`` (at
    least 1): a longer baseline averages the differentiated noise down."""
    n = t.size
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    lag = max(1, round(0.5 * baseline_s / dt))
    lag = min(lag, max(1, (n - 1) // 2))
    i = np.arange(n)
    lo, hi = np.clip(i - lag, 0, n - 1), np.clip(i + lag, 0, n - 1)
    span = t[hi] - t[lo]
    span[span <= 0] = np.nan
    out: np.ndarray = quat_to_rotvec(quat_multiply(quat_conjugate(q[lo]), q[hi])) / span[:, None]
    return out


#: Baseline [s] of the rates used for alignment (0.2 s: a 0.05 deg sample noise
#: becomes about 0.35 deg/s, against 7 deg/s from one-sample differences at 100 Hz).
RATE_BASELINE_S = 0.2


def time_offset(t_est: np.ndarray, q_est: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray,
                max_offset_s: float = MAX_OFFSET_S, notes: list[str] | None = None) -> float:
    """Time offset [s] (> 0: the estimate lags) from the rate magnitudes; 0, with a
    note, when the data cannot show one (too short, or no rotation)."""
    notes = notes if notes is not None else []
    ok_e, ok_r = np.isfinite(q_est).all(axis=1), np.isfinite(q_ref).all(axis=1)
    te, qe, tr, qr = t_est[ok_e], q_est[ok_e], t_ref[ok_r], q_ref[ok_r]
    dt = float(min(np.median(np.diff(te)), np.median(np.diff(tr))))
    t0, t1 = max(te[0], tr[0]), min(te[-1], tr[-1])
    if t1 - t0 < 4 * max_offset_s:
        notes.append(f"time offset not estimated: {max(t1 - t0, 0.0):.1f} s in common, it needs "
                     f"{4 * max_offset_s:g} s")
        return 0.0
    grid = np.arange(t0, t1, dt)

    def rate_on_grid(t: np.ndarray, q: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.interp(grid, t, np.linalg.norm(body_rates(t, q, RATE_BASELINE_S), axis=1))
        return out

    we, wr = in_threads(lambda: rate_on_grid(te, qe), lambda: rate_on_grid(tr, qr))
    we, wr = we - we.mean(), wr - wr.mean()
    lags = round(max_offset_s / dt)
    n = grid.size
    core = slice(lags, n - lags)
    # |w_est|(t) = |w_ref|(t - tau): correlate est at k with ref at k - lag
    c = _lagged_dots(we[core], wr, 2 * lags)[::-1]
    scale = float(np.linalg.norm(we[core]) * np.linalg.norm(wr))
    if not np.isfinite(c).all() or scale <= 0 or c.max() <= 1e-3 * scale:
        notes.append("time offset not estimated: the rates of the two series do not correlate "
                     "(no rotation to line up)")
        return 0.0
    i = int(np.argmax(c))
    if i in (0, c.size - 1):
        notes.append(f"time offset not estimated: the best match lies at the search bound +-{max_offset_s:g} s")
        return 0.0
    # below one sample: the vertex of a least-squares parabola through the peak's
    # top (a parabola through only three samples of a broad peak was off by up to
    # half a sample)
    half = max(2, int(np.sum(c >= c[i] - 0.02 * (c[i] - c.min()))) // 2)
    lo, hi = max(0, i - half), min(c.size, i + half + 1)
    if hi - lo >= 3:
        x = np.arange(lo, hi) - i
        a2, a1, _ = np.polyfit(x, c[lo:hi], 2)
        frac = float(np.clip(-a1 / (2 * a2), -1.0, 1.0)) if a2 < 0 else 0.0
    else:
        frac = 0.0
    return (i - lags + frac) * dt


def _lagged_dots(a: np.ndarray, b: np.ndarray, k_max: int) -> np.ndarray:
    """``[dot(a, b[k:k + a.size]) for k in 0..k_max]`` (``b.size >= a.size + k_max``), by FFT:
    O(N log N) instead of O(N k_max)."""
    size = 1 << int(np.ceil(np.log2(a.size + b.size)))
    full = np.fft.irfft(np.conj(np.fft.rfft(a, size)) * np.fft.rfft(b, size), size)
    out: np.ndarray = full[:k_max + 1]
    return out


def mount_from_rates(w_est: np.ndarray, w_ref: np.ndarray) -> np.ndarray | None:
    """R_mount (3, 3) with w_est = R_mount^T w_ref (Kabsch), or None when the rates
    excite fewer than two axes."""
    ok = np.isfinite(w_est).all(axis=1) & np.isfinite(w_ref).all(axis=1)
    a, b = w_ref[ok], w_est[ok]
    if a.shape[0] < 10:
        return None
    s = np.linalg.eigvalsh(a.T @ a / a.shape[0])
    if np.sum(np.sqrt(np.maximum(s, 0.0)) > MIN_RATE_RAD_S) < 2:
        return None
    u, _, vt = np.linalg.svd(b.T @ a)  # M = R_mount^T minimises |b - M a|
    d = np.sign(np.linalg.det(u @ vt))
    m = u @ np.diag([1.0, 1.0, d]) @ vt
    out: np.ndarray = m.T
    return out


def _mean_rotation(r: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotation matrices (K, 3, 3)."""
    u, _, vt = np.linalg.svd(r.mean(axis=0))
    out: np.ndarray = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return out


def heading_error_rad(q_est: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Signed heading error: the rotation about the vertical of est * ref^-1 (nav frame)."""
    e = quat_multiply(q_est, quat_conjugate(q_ref))
    out: np.ndarray = 2.0 * np.arctan2(e[:, 3], e[:, 0])
    return np.mod(out + np.pi, 2 * np.pi) - np.pi


def align(t_est: np.ndarray, q_est: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray,
          what: set[str]) -> Alignment:
    """Estimate the alignments in ``what`` (subset of {time, mount, heading})."""
    out = Alignment()
    if "time" in what:
        out.time_offset_s = time_offset(t_est, q_est, t_ref, q_ref, notes=out.notes)
    # the reference at the estimate's times, shifted by the offset
    q_r = quat_interp(t_ref, q_ref, t_est - out.time_offset_s)
    ok = np.isfinite(q_r).all(axis=1) & np.isfinite(q_est).all(axis=1)
    if ok.sum() < 10:
        out.notes.append("too few common samples to align mounting or heading")
        return out
    qe, qr, te = q_est[ok], q_r[ok], t_est[ok]
    r_mount = np.eye(3)
    if "mount" in what:
        w_e, w_r = in_threads(lambda: body_rates(te, qe, RATE_BASELINE_S), lambda: body_rates(te, qr, RATE_BASELINE_S))
        fit = mount_from_rates(w_e, w_r)
        if fit is not None:
            r_mount = fit
        else:
            # weak excitation (a near-level vehicle): roll and pitch of the mount from the
            # attitudes, its yaw from how the horizontal body rates are turned
            r_mount = _mean_rotation(quat_to_matrix(quat_multiply(quat_conjugate(qr), qe)))
            y0, p0, r0 = quat_to_euler_zyx(matrix_to_quat(r_mount))
            yaw = _mount_yaw_from_rates(w_e, w_r, float(p0), float(r0))
            if yaw is None:
                yaw = 0.0 if "heading" in what else float(y0)
                out.notes.append("the body rates are too weak to give the mount yaw: "
                                 + ("it is put in the heading offset" if "heading" in what
                                    else "taken from the attitude residual"))
            else:
                out.notes.append("the body rates excite one axis only: mount roll and pitch from the attitudes, "
                                 "mount yaw from the horizontal body rates")
            r_mount = quat_to_matrix(quat_from_euler_zyx(yaw, float(p0), float(r0)))
            if "heading" in what:
                r_mount = _refine_tilt_and_heading(qe, qr, r_mount)
        y, p, r = np.degrees(quat_to_euler_zyx(matrix_to_quat(r_mount)))
        out.mount_rpy_deg = (float(r), float(p), float(y))
    if "heading" in what:
        q_mounted = quat_multiply(qr, matrix_to_quat(r_mount))
        h = heading_error_rad(qe, q_mounted)
        out.heading_offset_deg = float(np.degrees(math.atan2(np.mean(np.sin(h)), np.mean(np.cos(h)))))
    return out


def _mount_yaw_from_rates(w_e: np.ndarray, w_r: np.ndarray, pitch: float, roll: float) -> float | None:
    """Mount yaw [rad] from omega_ref = Rz(yaw) Ry(pitch) Rx(roll) omega_est: the angle
    that turns the horizontal part of Ry Rx omega_est onto omega_ref's (None when
    the horizontal rates are below 0.05 deg/s RMS)."""
    ok = np.isfinite(w_e).all(axis=1) & np.isfinite(w_r).all(axis=1)
    v = w_e[ok] @ quat_to_matrix(quat_from_euler_zyx(0.0, pitch, roll)).T
    w = w_r[ok]
    energy = math.sqrt(float(np.mean(np.sum(v[:, :2] ** 2, axis=1))))
    if energy < math.radians(0.05):
        return None
    cross = float(np.sum(v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0]))
    dot = float(np.sum(v[:, 0] * w[:, 0] + v[:, 1] * w[:, 1]))
    return math.atan2(cross, dot)


def _refine_tilt_and_heading(qe: np.ndarray, qr: np.ndarray, r_mount: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Mount roll and pitch re-fitted on the attitudes jointly with a heading offset
    (Gauss-Newton, numerical Jacobian), the mount yaw held."""
    y0, p0, r0 = (float(a) for a in quat_to_euler_zyx(matrix_to_quat(r_mount)))

    def resid(x: np.ndarray) -> np.ndarray:
        qm = quat_from_euler_zyx(y0, x[1], x[0])
        rz = quat_from_euler_zyx(x[2], 0.0, 0.0)
        pred = quat_multiply(rz, quat_multiply(qr, qm))
        out: np.ndarray = quat_to_rotvec(quat_multiply(quat_conjugate(pred), qe)).ravel()
        return out

    h0 = heading_error_rad(qe, quat_multiply(qr, matrix_to_quat(r_mount)))
    x = np.array([r0, p0, math.atan2(float(np.mean(np.sin(h0))), float(np.mean(np.cos(h0))))])
    sub = slice(None, None, max(1, qe.shape[0] // 20000))
    qe, qr = qe[sub], qr[sub]
    for _ in range(iterations):
        r = resid(x)
        jac = np.column_stack([(resid(x + d) - r) / 1e-6 for d in np.eye(3) * 1e-6])
        step = np.linalg.lstsq(jac, -r, rcond=None)[0]
        x = x + step
        if np.abs(step).max() < 1e-9:
            break
    out: np.ndarray = quat_to_matrix(quat_from_euler_zyx(y0, x[1], x[0]))
    return out


def apply(alignment: Alignment, t_est: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """The aligned reference at the estimate's times: Rz(h) q_ref(t - tau) R_mount (NaN outside it)."""
    q = quat_interp(t_ref, q_ref, t_est - alignment.time_offset_s)
    q = quat_multiply(q, alignment.mount_quat)
    rz = quat_from_euler_zyx(math.radians(alignment.heading_offset_deg), 0.0, 0.0)
    out: np.ndarray = quat_multiply(rz, q)
    return out
