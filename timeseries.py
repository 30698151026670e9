"""Numpy-only signal helpers shared by every estimator: centred window means,
spans of a boolean mask, rest detection and white-noise density at rest.

Layer 0 (DESIGN.md): imports numpy, the standard library and `ahrsref.geometry` only.

Rest detector (`rest_mask`, `rest_spans`): a time is at rest when, over the
centred window of `RestThresholds.window_s`, every gyro axis has a standard
deviation below ``gyro_std_rad_s``, every accelerometer axis one below
``accel_std_m_s2``, the mean specific-force norm is within
``gravity_dev_m_s2`` of g, and (when given) the mean rate's norm, less a
bias, is below ``rate_rad_s``. Each caller names its thresholds
(`CALIBRATION_REST`, `NAV_REST`, ...) instead of keeping its own copy of the
detector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ahrsref.geometry import G0_M_S2


def window_mean(values: np.ndarray, t: np.ndarray, t_query: np.ndarray, half_s: float) -> np.ndarray:
    """Mean of ``values`` (N, D) over ``[t_q - half_s, t_q + half_s]`` for each query time (Q,) -> (Q, D).

    Cumulative sums, so O(N + Q) whatever the window. A window holding no
    sample (a query beyond the data) takes the nearest one.
    """
    return _window_mean(values, *_window_bounds(t, t_query, half_s))


def _window_bounds(t: np.ndarray, t_query: np.ndarray, half_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) sample indices of each query's window (at least one sample)."""
    lo = np.minimum(np.searchsorted(t, t_query - half_s, side="left"), t.size - 1)  # rounding can pass the end
    hi = np.searchsorted(t, t_query + half_s, side="right")
    return lo, np.maximum(hi, lo + 1)


def _window_mean(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    c = np.empty((values.shape[0] + 1, values.shape[1]))
    c[0] = 0.0
    np.cumsum(values, axis=0, out=c[1:])
    out: np.ndarray = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return out


def window_std(values: np.ndarray, t: np.ndarray, t_query: np.ndarray, half_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(mean (Q, D), population standard deviation (Q, D)) over the same centred windows."""
    d = values.shape[1]
    m = _window_mean(np.hstack([values, values**2]), *_window_bounds(t, t_query, half_s))
    m1 = m[:, :d]
    return m1, np.sqrt(np.maximum(m[:, d:] - m1**2, 0.0))


def spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in ``mask`` (N,) as (first, last + 1) index pairs."""
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(mask).astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def long_spans(t: np.ndarray, mask: np.ndarray, min_s: float) -> list[tuple[int, int]]:
    """Runs of True in ``mask`` lasting at least ``min_s`` (first to last sample) [s]."""
    return [(a, b) for a, b in spans(mask) if t[b - 1] - t[a] >= min_s]


@dataclass(frozen=True)
class RestThresholds:
    """Thresholds of the rest detector (see the module docs).

    Attributes:
        window_s: length of the centred window [s].
        gyro_std_rad_s: largest per-axis gyro standard deviation [rad/s].
        accel_std_m_s2: largest per-axis accelerometer standard deviation [m/s^2].
        gravity_dev_m_s2: largest | mean |f| - g | [m/s^2]; inf: not tested.
        rate_rad_s: largest norm of the window-mean rate less the bias [rad/s]; inf: not tested.
        min_span_s: shortest rest span kept by `rest_spans` [s].
    """

    window_s: float
    gyro_std_rad_s: float
    accel_std_m_s2: float
    gravity_dev_m_s2: float = math.inf
    rate_rad_s: float = math.inf
    min_span_s: float = 0.0


#: Calibration's rest (gyro bias, six-position accelerometer): 1 s windows,
#: 0.005 rad/s (0.29 deg/s) and 0.05 m/s^2 (5 mg), |f| within 0.3 m/s^2 of g,
#: 2 s or more. The simulated MEMS sensor's white noise is 0.0017 rad/s and
#: 0.01 m/s^2 per 100 Hz sample, well inside; a rate table's or a hand's move
#: (tens of deg/s) is far outside. A constant-rate turn about the vertical passes.
CALIBRATION_REST = RestThresholds(window_s=1.0, gyro_std_rad_s=0.005, accel_std_m_s2=0.05,
                                  gravity_dev_m_s2=0.3, min_span_s=2.0)


def rest_mask(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, thresholds: RestThresholds,
              t_query: np.ndarray | None = None, bias_rad_s: np.ndarray | None = None) -> np.ndarray:
    """(Q,) bool: at rest at each query time (default: every sample time)."""
    tq = t if t_query is None else t_query
    half = thresholds.window_s / 2
    m1, sd = window_std(np.hstack([gyro, accel]), t, tq, half)  # one pass for both sensors
    g1, a1, sd_g, sd_a = m1[:, :3], m1[:, 3:], sd[:, :3], sd[:, 3:]
    still: np.ndarray = (sd_g.max(axis=1) < thresholds.gyro_std_rad_s) & (
        sd_a.max(axis=1) < thresholds.accel_std_m_s2)
    if math.isfinite(thresholds.gravity_dev_m_s2):
        still &= np.abs(np.linalg.norm(a1, axis=1) - G0_M_S2) < thresholds.gravity_dev_m_s2
    if math.isfinite(thresholds.rate_rad_s):
        rate = g1 if bias_rad_s is None else g1 - bias_rad_s
        still &= np.linalg.norm(rate, axis=1) < thresholds.rate_rad_s
    return still


def rest_spans(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
               thresholds: RestThresholds = CALIBRATION_REST) -> list[tuple[int, int]]:
    """Rest spans as (first, last + 1) sample indices, each at least ``thresholds.min_span_s`` long."""
    return long_spans(t, rest_mask(t, gyro, accel, thresholds), thresholds.min_span_s)


def rest_noise_density(x: np.ndarray, fs_hz: float) -> float:
    """White-noise density [unit/sqrt(Hz)] of samples (N, D) at rest: from first
    differences (std(dx) / sqrt 2, largest axis) over sqrt(fs), which slow
    motion barely touches (a vehicle cruising straight passes the rest test).
    NaN for fewer than 10 samples."""
    if x.shape[0] < 10:
        return float("nan")
    return float(np.diff(x, axis=0).std(axis=0).max() / math.sqrt(2.0 * fs_hz))


def sample_intervals(t: np.ndarray) -> np.ndarray:
    """(N,) dt_k = t_k+1 - t_k [s], the last one repeated."""
    dt = np.empty(t.size)
    dt[:-1] = np.diff(t)
    dt[-1] = dt[-2]
    return dt


def leading_rest(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, thresholds: RestThresholds) -> int:
    """Number of samples of the rest span a record starts with (0 if none).

    The same per-axis standard-deviation tests as `rest_mask`, on consecutive
    (not centred) windows of ``thresholds.window_s`` from the first sample: a
    start is cut at the first window that moves, so the span never reaches
    into the motion. It counts when it lasts ``thresholds.min_span_s``.
    """
    fs = 1.0 / float(np.median(np.diff(t)))
    w = max(2, round(thresholds.window_s * fs))
    n_win = t.size // w
    if n_win == 0:
        return 0
    g = gyro[: n_win * w].reshape(n_win, w, 3).std(axis=1).max(axis=1)
    a = accel[: n_win * w].reshape(n_win, w, 3).std(axis=1).max(axis=1)
    still = (g < thresholds.gyro_std_rad_s) & (a < thresholds.accel_std_m_s2)
    first_moving = int(np.argmin(still)) if not still.all() else n_win
    n_rest = first_moving * w
    return n_rest if n_rest >= thresholds.min_span_s * fs else 0
