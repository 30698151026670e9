"""Checks applied to every table when a run is loaded or imported.

Each check either passes the table on (possibly cleaned, with an
`AhrsrefWarning`) or raises `InputError` with one line that names the file,
the column, the value and what is expected. The thresholds are module
constants so that callers and documentation share one source.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.timeseries import window_mean

#: Columns of each table kind (DESIGN.md).
IMU_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az")
MAG_COLUMNS = ("t", "mx", "my", "mz")
QUAT_COLUMNS = ("qw", "qx", "qy", "qz")
SIGMA_COLUMNS = ("sigma_roll", "sigma_pitch", "sigma_yaw")
ATTITUDE_COLUMNS = ("t", *QUAT_COLUMNS)
#: Columns that known aiding streams must have besides ``t``.
AIDING_COLUMNS = {"depth": ("depth_m",), "speed": ("speed_m_s",), "dvl": ("vx", "vy", "vz")}

#: A gap is an interval longer than this many median sample intervals.
GAP_FACTOR = 5.0
#: More than this fraction of rows with NaN in a sensor table is an error;
#: fewer are dropped with a warning.
MAX_NAN_FRACTION = 0.01
#: A gyro whose 99.9th-percentile rate exceeds this [rad/s] (2292 deg/s) is
#: taken to be in deg/s: it is above the +-2000 deg/s full scale of most MEMS
#: gyros. Real hand-held data come close: BROAD trial 07 (fast rotation)
#: reaches 22 rad/s at the 99.9th percentile, 25.4 rad/s at most.
GYRO_DEG_S_THRESHOLD_RAD_S = 40.0
#: Median specific-force norm [m/s^2] inside which an accelerometer reads
#: plausibly in m/s^2; a median within ``ACCEL_G_RANGE`` means the unit is g.
ACCEL_M_S2_RANGE = (5.0, 20.0)
ACCEL_G_RANGE = (0.5, 1.5)
#: Median magnetometer norm [uT] of a plausible field (Earth: 22-67 uT).
MAG_UT_RANGE = (5.0, 200.0)
#: Largest accepted deviation of a quaternion's norm from 1.
QUAT_NORM_TOLERANCE = 1e-3


def require_columns(df: pd.DataFrame, columns: Sequence[str], source: str) -> None:
    """Raise when a column is missing, the table is empty or a column is not numeric."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(
            f"{source}: missing column {missing[0]!r} (expected columns {', '.join(columns)})"
        )
    if len(df) == 0:
        raise InputError(f"{source}: table is empty (expected at least 2 rows)")
    for c in columns:
        if not (pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c])):
            raise InputError(f"{source}: column {c!r} is not numeric (dtype {df[c].dtype})")


def find_gaps(t_s: np.ndarray, factor: float = GAP_FACTOR) -> list[tuple[float, float]]:
    """Intervals ``(t_before, t_after)`` longer than ``factor`` x the median interval."""
    if len(t_s) < 3:
        return []
    dt = np.diff(t_s)
    med = float(np.median(dt))
    idx = np.flatnonzero(dt > factor * med)
    return [(float(t_s[i]), float(t_s[i + 1])) for i in idx]


#: The sample rates a sensor table may have [Hz]: a median interval outside them is time in
#: another unit (ms, us, ns read as s), not a sensor. 40 kHz is above the fastest MEMS output
#: rates (32 kHz gyro ODR of the ICM-42688), and below a 50 Hz log's ms read as us (50 kHz). An
#: IMU below 5 Hz integrates no turn (the simulator's sensors start at 10 Hz), and a 1 kHz IMU
#: stamped in ms reads as 1 Hz.
SENSOR_RATE_HZ = {"imu": (5.0, 40_000.0), "mag": (0.2, 40_000.0)}
_TIME_UNITS = (("is in ms", 1e-3), ("is in us", 1e-6), ("is in ns", 1e-9), ("was seconds read as ms", 1e3),
               ("was seconds read as us", 1e6), ("was seconds read as ns", 1e9))


def check_sensor_rate(t: np.ndarray, kind: str, source: str) -> None:
    """Refuse a sensor table whose median sample rate is implausible for ``kind`` (imu, mag),
    naming the time unit that would make it plausible (InputError)."""
    if t.size < 2:
        return
    dt = float(np.median(np.diff(t)))
    if not (math.isfinite(dt) and dt > 0):
        return  # check_time_values names it
    lo, hi = SENSOR_RATE_HZ[kind]
    rate = 1.0 / dt
    if lo <= rate <= hi:
        return
    likely = next((f"; if t {u}, {rate / f:.6g} Hz" for u, f in _TIME_UNITS if 10.0 <= rate / f <= 10_000.0),
                  "")
    raise InputError(f"{source}: column 't' has a median interval of {dt:.6g} s, a rate of {rate:.6g} Hz, "
                     f"outside [{lo:g}, {hi:g}] Hz (expected seconds{likely})")


#: A table spanning this many times the IMU's span at `SLOW_TABLE_HZ` or slower, when a time unit
#: rescales it onto most of the IMU's span at a sensor's rate, is in that unit (truth stamped in
#: ms: 0.1 Hz over 1000 times the run). Long logs on the IMU's clock (an hour of reference INS or
#: of slow depth beside a short IMU clip) are fine: rescaled they cover a sliver of it.
SPAN_RATIO_LIMIT = 20.0
SLOW_TABLE_HZ = 1.0


def _clock(x: float, t0: float) -> str:
    """A time as seconds from the IMU's first sample (epoch-sized stamps stay readable)."""
    return f"{x - t0:+.3f} s"


def check_overlap(t: np.ndarray, imu_t: tuple[float, float], source: str, rate_test: bool = True) -> None:
    """Refuse a timed table (``t``, 2 rows or more) not on the IMU's clock and unit: lying wholly
    outside the IMU's span [t0, t1] (by more than 5 % of it and 1 s: consumers interpolate a stream
    and hold its end values, so it would be applied over the whole run), or, with ``rate_test``, at
    `SLOW_TABLE_HZ` or slower over `SPAN_RATIO_LIMIT` times the span when a time unit rescales it
    onto most of the IMU's span at a sensor's rate. The message gives times from the IMU's first
    sample."""
    if t.size < 2:
        return
    t0, t1 = imu_t
    span = max(t1 - t0, 1e-9)
    a, b = float(t[0]), float(t[-1])
    tol = max(1.0, 0.05 * span)
    dt = float(np.median(np.diff(t)))
    if not (math.isfinite(dt) and dt > 0 and math.isfinite(a) and math.isfinite(b)):
        return  # check_time_values names it

    def fits(f: float) -> bool:  # rescaled by f: covers most of the IMU's span, lies mostly in it, a sensor's rate
        lo, hi = a * f, b * f
        inside = max(0.0, min(hi, t1) - max(lo, t0))
        return inside >= 0.5 * span and inside >= 0.5 * (hi - lo) and 1.0 <= 1.0 / (dt * f) <= 40_000.0

    unit = next((u for u, f in _TIME_UNITS if fits(f)), None)
    if b < t0 - tol or a > t1 + tol:
        what = "lies wholly outside"
    elif rate_test and b - a > SPAN_RATIO_LIMIT * span and 1.0 / dt <= SLOW_TABLE_HZ and unit is not None:
        what = f"at {1.0 / dt:.3g} Hz is {(b - a) / span:.3g} times as long as"
    else:
        return
    likely = f"; fits if t {unit}" if unit else ""
    raise InputError(f"{source}: column 't' runs {_clock(a, t0)} to {_clock(b, t0)} from the IMU's first sample, "
                     f"which {what} the IMU's {span:.3f} s (expected seconds on the IMU's clock{likely})")


def check_run_overlap(imu_t: np.ndarray, tables: dict[str, np.ndarray], masks: tuple[str, ...] = ()) -> None:
    """`check_overlap` of every table (source -> its ``t``) against the IMU's stamps; ``masks``
    (the scored table's source) have no rate to test."""
    if imu_t.size < 2:
        return
    span = (float(imu_t[0]), float(imu_t[-1]))
    for source, t in tables.items():
        check_overlap(np.asarray(t, dtype=np.float64), span, source, rate_test=source not in masks)


def check_time(df: pd.DataFrame, source: str, warn_gaps: bool = True, min_rows: int = 2) -> None:
    """``t`` finite, strictly increasing, no duplicates, ``min_rows`` or more; warn about gaps."""
    check_time_values(df["t"].to_numpy(dtype=np.float64), source, warn_gaps, min_rows)


def check_time_values(t: np.ndarray, source: str, warn_gaps: bool = True, min_rows: int = 2) -> None:
    """`check_time` on the time stamps themselves (a table read in chunks gives only those)."""
    if len(t) < min_rows:
        raise InputError(f"{source}: only {len(t)} row(s) (expected at least {min_rows})")
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{source}: column 't' has a non-finite value at row {i} (expected seconds)")
    dt = np.diff(t)
    if (dt == 0).any():
        i = int(np.argmax(dt == 0))
        n = int((dt == 0).sum())
        raise InputError(
            f"{source}: column 't' has {n} duplicate time stamp(s), first t={t[i]:.6f} s at row "
            f"{i + 1} (expected strictly increasing)"
        )
    if (dt < 0).any():
        i = int(np.argmax(dt < 0))
        raise InputError(
            f"{source}: column 't' goes backwards at row {i + 1} ({t[i]:.6f} -> {t[i + 1]:.6f} s; "
            "expected strictly increasing)"
        )
    if warn_gaps:
        gaps = find_gaps(t)
        if gaps:
            listed = ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in gaps[:5])
            more = f" and {len(gaps) - 5} more" if len(gaps) > 5 else ""
            warnings.warn(
                f"{source}: {len(gaps)} gap(s) longer than {GAP_FACTOR:g} x the median interval "
                f"({float(np.median(dt)):.4g} s): {listed}{more}",
                AhrsrefWarning,
                stacklevel=3,
            )


def sort_by_time(df: pd.DataFrame, source: str, what: str = "time stamp", stacklevel: int = 2) -> pd.DataFrame:
    """``df`` sorted by ``t`` (stable), repeated stamps dropped: the first of each kept, with a
    warning naming ``what`` the stamps are (the readers' one rule for a stream out of order)."""
    df = df.sort_values("t", kind="stable").reset_index(drop=True)
    dup = df["t"].duplicated(keep="first").to_numpy()
    if dup.any():
        first = float(df["t"].to_numpy()[np.argmax(dup)])
        warnings.warn(f"{source}: dropped {int(dup.sum())} row(s) with a repeated {what} (first "
                      f"t={first:.6f} s); the first of each kept", AhrsrefWarning, stacklevel=stacklevel + 1)
        df = df.loc[~dup].reset_index(drop=True)
    return df


def drop_nan_rows(df: pd.DataFrame, columns: Sequence[str], source: str) -> pd.DataFrame:
    """Drop rows with NaN in ``columns`` (warning) unless there are too many (error)."""
    values = df[list(columns)].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values).all(axis=1)
    n_bad = int(bad.sum())
    if n_bad == 0:
        return df
    nan_rows_verdict(n_bad, len(df), columns[int(np.argmax(~np.isfinite(values[bad]).any(axis=0)))], source)
    return df.loc[~bad].reset_index(drop=True)


def nan_rows_verdict(n_bad: int, n_rows: int, first_column: str, source: str) -> None:
    """`drop_nan_rows`'s rule on the counts: an error above `MAX_NAN_FRACTION`, else a warning.
    ``first_column``: the first column (in table order) with a NaN or inf among the bad rows."""
    frac = n_bad / n_rows
    if frac > MAX_NAN_FRACTION:
        raise InputError(
            f"{source}: {n_bad} of {n_rows} rows ({100 * frac:.1f} %) have NaN or inf values "
            f"(first in column {first_column!r}); at most {100 * MAX_NAN_FRACTION:g} % can be dropped"
        )
    warnings.warn(
        f"{source}: dropped {n_bad} row(s) with NaN or inf values (first in column {first_column!r})",
        AhrsrefWarning,
        stacklevel=3,
    )


def check_imu_units(df: pd.DataFrame, source: str) -> None:
    """Gyro in rad/s (not deg/s), accelerometer in m/s^2 (not g)."""
    check_imu_unit_values(np.linalg.norm(df[["gx", "gy", "gz"]].to_numpy(dtype=np.float64), axis=1),
                          np.linalg.norm(df[["ax", "ay", "az"]].to_numpy(dtype=np.float64), axis=1), source)


def check_imu_unit_values(rate: np.ndarray, acc_norm: np.ndarray, source: str) -> None:
    """`check_imu_units` on the per-sample norms |omega| and |a| (what a chunked read keeps)."""
    p999 = float(np.quantile(rate, 0.999))
    if p999 > GYRO_DEG_S_THRESHOLD_RAD_S:
        raise InputError(
            f"{source}: gyro columns gx, gy, gz look like deg/s (99.9th percentile of |omega| "
            f"{p999:.1f}), expected rad/s; convert, or give gyro_unit = \"deg/s\" in the import map"
        )
    med = float(np.median(acc_norm))
    if ACCEL_G_RANGE[0] <= med <= ACCEL_G_RANGE[1]:
        raise InputError(
            f"{source}: accelerometer columns ax, ay, az look like g (median |a| {med:.3f}), "
            "expected m/s^2; convert, or give accel_unit = \"g\" in the import map"
        )
    if not ACCEL_M_S2_RANGE[0] <= med <= ACCEL_M_S2_RANGE[1]:
        raise InputError(
            f"{source}: accelerometer columns ax, ay, az have median |a| {med:.4g}, expected "
            f"about 9.81 m/s^2 (between {ACCEL_M_S2_RANGE[0]:g} and {ACCEL_M_S2_RANGE[1]:g})"
        )


#: The gyro-unit consistency check (`check_gyro_consistency`): windows of this length [s], each
#: end's direction the mean over this many seconds, direction changes above this [deg] count.
GYRO_CHECK_WINDOW_S = 0.5
GYRO_CHECK_END_S = 0.05
GYRO_CHECK_MIN_DEG = 3.0
#: ... and windows in which it turned less than this [deg] give the gyro's bias across it.
GYRO_STEADY_DEG = 0.5
#: Scales tried on the gyro: as given, given in deg/s, given in rad/s but divided by 57.3.
GYRO_SCALES = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rad/s divided by 57.3": 180.0 / math.pi}


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(v / np.where(n > 0, n, 1.0), dtype=np.float64)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))


def _rotate_back(u: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Exp(-r) u row by row (Rodrigues): where a nav-fixed direction u is seen after the body turns by r."""
    theta = np.linalg.norm(r, axis=1, keepdims=True)
    k = r / np.where(theta > 0, theta, 1.0)
    c, s_ = np.cos(-theta), np.sin(-theta)
    return np.asarray(u * c + np.cross(k, u) * s_ + k * np.einsum("ij,ij->i", k, u)[:, None] * (1.0 - c),
                      dtype=np.float64)


def _bias_across(rate: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The constant b minimising sum |P_u (rate - b)|^2, P_u = I - u u^T (the part of b along
    every u is not seen, and left 0)."""
    proj = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
    a, y = proj.sum(axis=0), np.einsum("nij,nj->i", proj, rate)
    b, *_ = np.linalg.lstsq(a, y, rcond=1e-6)
    return np.asarray(b, dtype=np.float64)


def gyro_scale_misfits(t: np.ndarray, omega: np.ndarray, directions: Sequence[tuple[np.ndarray, np.ndarray]],
                       max_windows: int = 4000) -> tuple[dict[str, float], int]:
    """({scale name: median misfit [deg]}, windows used): how well the gyro, scaled by each of
    `GYRO_SCALES`, carries nav-fixed directions (gravity from the accelerometer, the field) from
    one end of a `GYRO_CHECK_WINDOW_S` window to the other. ``directions``: (N, 3) vectors and an
    (N,) mask of the samples where each is trusted (|a| near g, |m| near its median)."""
    n = t.size
    if n < 4:
        return {}, 0
    dt = np.diff(t)
    med = float(np.median(dt))
    if not (math.isfinite(med) and med > 0) or omega.shape != (n, 3):  # check_time_values names it
        return {}, 0
    fs = 1.0 / med
    w, e = max(2, round(GYRO_CHECK_WINDOW_S * fs)), max(1, round(GYRO_CHECK_END_S * fs))
    if n <= w + 2 * e + 1:
        return {}, 0
    s0 = np.arange(e, n - w - e, max(1, (n - w - 2 * e) // max_windows))
    rot = np.vstack([np.zeros((1, 3)), np.cumsum(omega[:-1] * dt[:, None], axis=0)])  # omega_k covers [t_k, t_k+1]
    r = rot[s0 + w] - rot[s0]
    span = (t[s0 + w] - t[s0])[:, None]
    miss: dict[str, list[np.ndarray]] = {k: [] for k in GYRO_SCALES}
    used = 0
    for vec, ok in directions:
        c = np.vstack([np.zeros((1, 3)), np.cumsum(vec, axis=0)])
        cok = np.concatenate([[0], np.cumsum(~ok)])
        u0, u1 = (_unit(c[i + e] - c[i - e]) for i in (s0, s0 + w))  # each end's mean direction
        ok0, ok1 = ((cok[i + e] - cok[i - e]) == 0 for i in (s0, s0 + w))
        observed = _angle_deg(u0, u1)
        # a constant gyro bias turns nothing: where the direction stayed put, the rate across it is
        # bias (a turn about the direction itself does not move it); fitted over those windows and
        # removed, else an uncalibrated MEMS offset of a few deg/s would read as deg/s
        steady = ok0 & ok1 & (observed < GYRO_STEADY_DEG)
        bias = _bias_across(r[steady] / span[steady], u0[steady]) if steady.sum() >= 10 else np.zeros(3)
        r = r - bias * span
        pred = {k: _rotate_back(u0, f * r) for k, f in GYRO_SCALES.items()}
        # the direction turned, or the gyro as given says it did: each hypothesis must then agree
        sel = ok0 & ok1 & ((observed > GYRO_CHECK_MIN_DEG) | (_angle_deg(u0, pred["rad/s"]) > GYRO_CHECK_MIN_DEG))
        used += int(sel.sum())
        for k, p in pred.items():
            miss[k].append(_angle_deg(p[sel], u1[sel]))
    return {k: float(np.median(np.concatenate(v))) for k, v in miss.items() if sum(x.size for x in v)}, used


def check_gyro_consistency(t: np.ndarray, omega: np.ndarray, f: np.ndarray, source: str) -> None:
    """Refuse a gyro whose unit disagrees with the physics (InputError): a gyro in deg/s read as
    rad/s turns 57 times further than the accelerometer's gravity direction does over the same
    half-second windows. In windows where that direction turned by more than `GYRO_CHECK_MIN_DEG`
    (and |a| stays within 10 % of g at both ends), the gyro as given misses it by about as much as
    it turned, or by tens of degrees; in the right unit by a fraction of a degree. The field is not
    used: a raw magnetometer's hard iron (90 uT on some of Rasteiro's units) turns with the body.
    Undecidable runs (fewer than 20 such windows: at rest, or turning about the vertical only) pass."""
    a = np.linalg.norm(f, axis=1)
    miss, used = gyro_scale_misfits(t, omega, [(f, np.abs(a - 9.80665) < 0.1 * 9.80665)])
    if used < 20 or not miss:
        return
    best = min(miss, key=lambda k: miss[k])
    if best != "rad/s" and miss[best] < 0.3 * miss["rad/s"]:
        raise InputError(
            f"{source}: gyro columns gx, gy, gz look like {best}, not rad/s: over {used} half-second windows "
            f"the gyro as given misses the accelerometer's turn of the gravity direction by {miss['rad/s']:.2g} "
            f"deg (median), as {best} by {miss[best]:.2g} deg; convert, or give gyro_unit in the import map")


#: The field's time-stamp check (`check_mag_time`): its samples on grids of these rates [Hz] (the
#: finer for fast turns, the coarser for slow ones: the better of the two counts), the time offsets
#: tried [s] (either sign), the misfit below which time 0 passes at once, and the field's turn rate
#: [deg/s] above which a grid point is used.
MAG_TIME_GRIDS_HZ = (10.0, 4.0)
MAG_TIME_OFFSETS_S = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0, 120.0, 180.0, 300.0)
MAG_TIME_MISFIT_OK = 0.3
MAG_TIME_MIN_DEG_S = 0.5
#: An offset must fit this much better than time 0 (misfit ratio) to refuse the field. Measured on
#: the recorded runs (benchmarks/mag_time.py): no offset fits better than 0 on any BROAD trial or
#: Rasteiro run (the nearest ratio 1.10, BROAD 07); a slow fms run's field 90 s late reaches 0.46-0.62
#: (0.5 caught 5 of 10 seeds, 0.7 catches 10).
MAG_TIME_BETTER = 0.7
#: A best offset this long or longer [s] is another clock (refused); a shorter one a sensor's latency
#: (warned): BROAD trials with their field 0.3 s late fit best at 0.5 s on 4 of 14.
MAG_TIME_REFUSE_S = 1.0


def mag_time_misfit(t: np.ndarray, omega: np.ndarray, t_mag: np.ndarray, mag: np.ndarray,
                    offset_s: float, grid_hz: float = MAG_TIME_GRIDS_HZ[0]) -> tuple[float, int]:
    """(normalised misfit, points used) of the field read ``offset_s`` late against the gyro.

    A field fixed in the nav frame, seen through a hard iron h, obeys dm/dt = -omega x (m - h):
    linear in h, which is fitted, so an uncalibrated magnetometer is judged as well. On a
    ``grid_hz`` grid, m and omega are means over one grid step and dm/dt the difference
    of the neighbours' means (noise averaged down); the misfit is the RMS of what the fit leaves
    over the RMS of dm/dt, on the points where the field turns by more than 2 deg/s (NaN with
    fewer than 30 of them)."""
    step = 1.0 / grid_hz
    tg = np.arange(max(t[0], t_mag[0] + offset_s) + step, min(t[-1], t_mag[-1] + offset_s) - step, step)
    if tg.size < 40:
        return float("nan"), 0
    half = 0.5 * step
    m = window_mean(mag, t_mag, tg - offset_s, half)
    w = window_mean(omega, t, tg, half)
    dm = np.full_like(m, np.nan)
    dm[1:-1] = (m[2:] - m[:-2]) / (2.0 * step)
    wx = np.zeros((tg.size, 3, 3))  # [omega]x
    wx[:, 0, 1], wx[:, 0, 2], wx[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    wx[:, 1, 0], wx[:, 2, 0], wx[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    y = dm + np.einsum("nij,nj->ni", wx, m)  # = [omega]x h
    norm = np.linalg.norm(m, axis=1)
    ok = np.isfinite(y).all(axis=1) & np.isfinite(wx).all(axis=(1, 2))
    turning = np.zeros(tg.size, dtype=bool)
    if ok.any():
        turning[ok] = np.linalg.norm(dm[ok], axis=1) > math.radians(MAG_TIME_MIN_DEG_S) * float(np.median(norm[ok]))
    if turning.sum() < 30:
        return float("nan"), int(turning.sum())
    a, b = wx[turning].reshape(-1, 3), y[turning].reshape(-1)
    h, *_ = np.linalg.lstsq(a, b, rcond=None)
    resid = y[turning] - np.einsum("nij,j->ni", wx[turning], h)
    return float(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(dm[turning] ** 2))), int(turning.sum())


def _best_misfit(t: np.ndarray, omega: np.ndarray, t_mag: np.ndarray, mag: np.ndarray, offset_s: float) -> float:
    got = [mag_time_misfit(t, omega, t_mag, mag, offset_s, hz)[0] for hz in MAG_TIME_GRIDS_HZ]
    got = [x for x in got if math.isfinite(x)]
    return min(got) if got else float("nan")


def mag_time_offsets(t: np.ndarray, omega: np.ndarray, t_mag: np.ndarray,
                     mag: np.ndarray) -> tuple[float, float, float]:
    """(misfit as stamped, best misfit at another offset of `MAG_TIME_OFFSETS_S`, that offset [s]);
    NaN where too little turning or overlap decides (see `mag_time_misfit`)."""
    return (_best_misfit(t, omega, t_mag, mag, 0.0), *_best_offset(t, omega, t_mag, mag))


def _best_offset(t: np.ndarray, omega: np.ndarray, t_mag: np.ndarray, mag: np.ndarray) -> tuple[float, float]:
    """(best misfit, its offset [s]) over `MAG_TIME_OFFSETS_S` of either sign (NaN, 0 where none decides)."""
    tried = [(_best_misfit(t, omega, t_mag, mag, sgn * off), sgn * off)
             for off in MAG_TIME_OFFSETS_S for sgn in (1.0, -1.0)]
    tried = [(x, off) for x, off in tried if math.isfinite(x)]
    return min(tried) if tried else (float("nan"), 0.0)


def check_mag_time(t: np.ndarray, omega: np.ndarray, t_mag: np.ndarray, mag: np.ndarray, source: str) -> None:
    """Refuse a field whose time stamps disagree with the gyro's (InputError): its turning, as the
    gyro predicts it (`mag_time_misfit`), fits at a time offset of `MAG_TIME_REFUSE_S` or more
    clearly better than at 0 (`MAG_TIME_BETTER`); at a shorter offset (a latency) it warns. A mag
    table shifted by 90 s gave 23 deg of heading error under a 0.3 deg sigma. On BROAD and Rasteiro
    as recorded, time 0 fits best on every run."""
    if t_mag.size < 60 or t.size < 60:
        return
    at0 = _best_misfit(t, omega, t_mag, mag, 0.0)
    if not math.isfinite(at0) or at0 < MAG_TIME_MISFIT_OK:  # fits as stamped: no search
        return
    best, off = _best_offset(t, omega, t_mag, mag)
    if not (best < MAG_TIME_BETTER * at0 and best < 2.0 * MAG_TIME_MISFIT_OK):  # no other offset clearly fits
        return
    said = (f"its turning fits the gyro with the field {-off:+g} s earlier than stamped (misfit {best:.2f}) and "
            f"not as stamped (misfit {at0:.2f})")
    if abs(off) < MAG_TIME_REFUSE_S:  # a latency, not another clock: the field is used as stamped
        warnings.warn(f"{source}: {said}: a magnetometer latency? Heading errs during fast turns; shift the "
                      "mag table's t by it", AhrsrefWarning, stacklevel=3)
        return
    raise InputError(f"{source}: the field's time stamps disagree with the gyro's: {said}; expected the mag and "
                     "imu tables on one clock, in seconds")


def check_tables_gyro(imu: pd.DataFrame, source: str) -> None:
    """`check_gyro_consistency` on a run's checked imu table."""
    check_gyro_consistency(imu["t"].to_numpy(dtype=np.float64), imu[["gx", "gy", "gz"]].to_numpy(dtype=np.float64),
                           imu[["ax", "ay", "az"]].to_numpy(dtype=np.float64), source)


def likely_mag_unit(median_norm: float) -> str:
    """Name the unit a field of this median norm is probably in (Earth field ~25-65 uT)."""
    if median_norm > 2000.0:
        return "nT"
    if median_norm > MAG_UT_RANGE[1]:
        return "mG"
    if median_norm >= 1e-3:
        return "Gauss"
    return "T"


def check_mag_units(df: pd.DataFrame, source: str) -> None:
    """Magnetometer median norm within `MAG_UT_RANGE` uT."""
    check_mag_unit_values(np.linalg.norm(df[["mx", "my", "mz"]].to_numpy(dtype=np.float64), axis=1), source)


def check_mag_unit_values(norm: np.ndarray, source: str) -> None:
    """`check_mag_units` on the per-sample norms |m|."""
    med = float(np.median(norm))
    if not MAG_UT_RANGE[0] <= med <= MAG_UT_RANGE[1]:
        raise InputError(
            f"{source}: magnetometer columns mx, my, mz have median norm {med:.4g}, expected "
            f"{MAG_UT_RANGE[0]:g}-{MAG_UT_RANGE[1]:g} uT; it looks like {likely_mag_unit(med)}: "
            "convert, or give the unit in the import map"
        )


def _validate_sensor(df: pd.DataFrame, columns: Sequence[str], source: str,
                     check_units: Callable[[pd.DataFrame, str], None]) -> pd.DataFrame:
    require_columns(df, columns, source)
    df = drop_nan_rows(df, columns, source)
    df = df.loc[:, list(columns)].astype(np.float64)
    check_sensor_rate(df["t"].to_numpy(), "imu" if "gx" in columns else "mag", source)
    check_time(df, source)
    check_units(df, source)
    return df


def validate_imu(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """The checked imu table (columns in contract order, float64)."""
    return _validate_sensor(df, IMU_COLUMNS, source, check_imu_units)


def validate_mag(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """The checked mag table."""
    return _validate_sensor(df, MAG_COLUMNS, source, check_mag_units)


def validate_attitude(df: pd.DataFrame, source: str, chunk: bool = False) -> pd.DataFrame:
    """The checked attitude table; NaN quaternion rows (no reference) are kept.

    ``chunk``: ``df`` is one piece of a table written piece by piece: one row
    is enough and it may hold no finite quaternion (the writer checks the whole).
    """
    require_columns(df, ATTITUDE_COLUMNS, source)
    sig = [c for c in SIGMA_COLUMNS if c in df.columns]
    if sig and len(sig) != 3:
        missing = next(c for c in SIGMA_COLUMNS if c not in df.columns)
        raise InputError(f"{source}: has {', '.join(sig)} but not {missing!r} (give all three or none)")
    cols = list(ATTITUDE_COLUMNS) + sig
    extra = [c for c in df.columns if c not in cols]
    df = df.loc[:, cols + extra].copy()
    for c in cols:
        df[c] = df[c].astype(np.float64)
    check_time(df, source, warn_gaps=False, min_rows=1 if chunk else 2)
    q = df[list(QUAT_COLUMNS)].to_numpy()
    finite = np.isfinite(q).all(axis=1)
    if not finite.any() and not chunk:
        raise InputError(f"{source}: no finite quaternion (columns qw, qx, qy, qz are all NaN)")
    if finite.any():
        norm = np.linalg.norm(q[finite], axis=1)
        worst = int(np.argmax(np.abs(norm - 1.0)))
        if abs(norm[worst] - 1.0) > QUAT_NORM_TOLERANCE:
            row = int(np.flatnonzero(finite)[worst])
            raise InputError(
                f"{source}: quaternion at row {row} has norm {norm[worst]:.6g}, expected unit "
                "quaternions (qw, qx, qy, qz), scalar first"
            )
    if sig:
        s = df[sig].to_numpy()
        if (s[np.isfinite(s)] < 0).any():
            raise InputError(f"{source}: negative sigma values (expected standard deviations in rad)")
    return df


#: aiding/position: geodetic or local fixes (DESIGN.md's run folder), each with a sigma.
POSITION_FORMS = (("lat_deg", "lon_deg"), ("north_m", "east_m"))


def _position_columns(df: pd.DataFrame, source: str) -> tuple[str, ...]:
    for form in POSITION_FORMS:
        if set(form) <= set(df.columns):
            require_columns(df, ("sigma_m",), source)
            lat = df.get("lat_deg")
            if lat is not None and (np.abs(lat.to_numpy(dtype=np.float64)) > 90.0).any():
                raise InputError(f"{source}: column 'lat_deg' outside [-90, 90] (expected degrees)")
            return (*form, "sigma_m")
    raise InputError(f"{source}: a position stream needs lat_deg, lon_deg or north_m, east_m (and sigma_m)")


def validate_aiding(df: pd.DataFrame, name: str, source: str) -> pd.DataFrame:
    """The checked aiding table; known streams must carry their column."""
    known = _position_columns(df, source) if name == "position" else AIDING_COLUMNS.get(name, ())
    cols = ("t", *known)
    require_columns(df, cols, source)
    if len(df.columns) < 2:
        raise InputError(f"{source}: aiding stream has only a 't' column (expected t and a value)")
    df = drop_nan_rows(df, cols, source)
    check_time(df, source, warn_gaps=False, min_rows=1 if name == "position" else 2)  # one fix is a fix
    if name in ("speed", "dvl"):
        check_speeds(df, ("speed_m_s",) if name == "speed" else ("vx", "vy", "vz"), source, signed=name == "speed")
    return df.reset_index(drop=True)


#: The fastest vehicle speed an aiding stream may carry [m/s] (as meta ``nominal_speed_m_s``).
MAX_SPEED_M_S = 300.0


def check_speeds(df: pd.DataFrame, columns: Sequence[str], source: str, signed: bool) -> None:
    """Refuse speeds beyond `MAX_SPEED_M_S` and, for a forward ``speed``, a stream that runs
    backwards most of the time it moves (a sign-flipped log: the speed correction would then
    push the attitude the wrong way); InputError."""
    v = df.loc[:, list(columns)].to_numpy(dtype=np.float64)
    worst = float(np.abs(v).max()) if v.size else 0.0
    if worst > MAX_SPEED_M_S:
        raise InputError(f"{source}: {', '.join(columns)} reach {worst:.6g} m/s, expected at most "
                         f"{MAX_SPEED_M_S:g} m/s (check the unit or the scale)")
    if signed:
        moving = v[np.abs(v[:, 0]) > 0.1, 0]
        if moving.size >= 10 and float(np.mean(moving < 0)) > 0.9:
            raise InputError(f"{source}: speed_m_s is negative in {100 * np.mean(moving < 0):.0f} % of the moving "
                             "samples (expected the forward speed along body x; a sign-flipped log needs scale = -1 "
                             "in the import map)")


def validate_scored(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """The checked scored mask: ``t`` and a boolean ``scored``."""
    require_columns(df, ("t", "scored"), source)
    if not pd.api.types.is_bool_dtype(df["scored"]):
        vals = set(np.unique(df["scored"].to_numpy()).tolist())
        if not vals <= {0, 1}:
            raise InputError(f"{source}: column 'scored' has values other than true/false")
        df = df.assign(scored=df["scored"].astype(bool))
    check_time(df, source, warn_gaps=False)
    return df.loc[:, ["t", "scored"]]


SCHEMA_VERSION = 1
NAV_FRAMES = ("NED",)
BODY_FRAMES = ("FRD", "FLU", "sensor")
#: meta.json ``gyro_sample_covers``: the interval a gyro sample describes,
#: [t_k, t_k+1] (the default) or [t_k-1, t_k].
GYRO_SAMPLE_COVERS = ("next_interval", "previous_interval")
#: meta.json ``smoothed_heading`` (written by ``ahrsref smooth``): what attitude/smoothed's
#: heading is referred to: the magnetic field's north, or relative (no magnetometer: the gyro's).
SMOOTHED_HEADINGS = ("magnetic", "relative")


@dataclass(frozen=True)
class MetaNumber:
    """A numeric meta.json key: finite, in [lo, hi] ``unit`` (``zero_ok``: 0 as well, meaning none)."""

    lo: float
    hi: float
    unit: str
    zero_ok: bool = False
    size: int = 0  # 0: one number; n: a list of n numbers, each in [lo, hi]


#: The numeric keys of meta.json (DESIGN.md: "every numeric key is validated by type and range
#: when a run is read"), dotted for those inside an object. Absent or null: not given.
META_NUMBERS: dict[str, MetaNumber] = {
    # a forward speed above 300 m/s is no vehicle this smoother's speed correction models; 0 = none
    "nominal_speed_m_s": MetaNumber(1e-3, 300.0, "m/s", zero_ok=True),
    "sample_rate_hz": MetaNumber(1.0, 100_000.0, "Hz"),
    "magnetic.declination_deg": MetaNumber(-180.0, 180.0, "deg"),
    "magnetic.dip_deg": MetaNumber(-90.0, 90.0, "deg"),
    "magnetic.field_uT": MetaNumber(0.0, 1000.0, "uT"),
    "location.lat_deg": MetaNumber(-90.0, 90.0, "deg"),
    "location.lon_deg": MetaNumber(-180.0, 180.0, "deg"),
    "location.alt_m": MetaNumber(-12_000.0, 100_000.0, "m"),
    "dvl.rotation_wxyz": MetaNumber(-1.0 - 1e-6, 1.0 + 1e-6, "", size=4),
    "dvl.lever_arm_m": MetaNumber(-100.0, 100.0, "m", size=3),
}
#: Keys whose value must be a JSON object when given.
META_OBJECTS = ("magnetic", "location", "dvl", "source", "simulation")
#: Keys whose value must be a string when given (no control characters).
META_STRINGS = ("name", "date", "position_source")
#: How deep meta.json may nest (objects and lists): deeper is not a run's metadata.
META_MAX_DEPTH = 32


def _is_real(val: Any) -> bool:
    return isinstance(val, int | float) and not isinstance(val, bool)


def _depth(obj: Any, limit: int) -> int:
    """Nesting depth of ``obj``, counted up to ``limit + 1`` (no recursion)."""
    stack, deepest = [(obj, 1)], 0
    while stack:
        x, d = stack.pop()
        if isinstance(x, dict | list):
            deepest = max(deepest, d)
            if deepest > limit:
                return deepest
            stack.extend((v, d + 1) for v in (x.values() if isinstance(x, dict) else x))
    return deepest


def _meta_value(meta: dict[str, Any], dotted: str) -> Any:
    head, _, tail = dotted.partition(".")
    val = meta.get(head)
    return val.get(tail) if tail and isinstance(val, dict) else (None if tail else val)


def _check_meta_number(key: str, val: Any, spec: MetaNumber, source: str) -> None:
    unit = f" {spec.unit}" if spec.unit else ""
    rng = f"{'0 or ' if spec.zero_ok else ''}[{spec.lo:g}, {spec.hi:g}]{unit}"
    vals = val if spec.size else [val]
    if spec.size and (not isinstance(val, list) or len(val) != spec.size):
        raise InputError(f"{source}: {key} = {val!r}, expected a list of {spec.size} numbers, each in {rng}")
    for x in vals:
        try:
            ok = _is_real(x) and math.isfinite(x) and (spec.lo <= x <= spec.hi or (spec.zero_ok and x == 0))
        except OverflowError:  # an integer of 400 digits
            ok = False
        if not ok:
            what = f"a number in {rng}" if not spec.size else f"a list of {spec.size} numbers, each in {rng}"
            raise InputError(f"{source}: {key} = {val!r}, expected {what}")


def validate_meta(meta: Any, source: str) -> dict[str, Any]:
    """The checked meta.json content: the frames and words this version reads, every key of
    `META_OBJECTS`, `META_STRINGS` and `META_NUMBERS` by type and range, at most
    `META_MAX_DEPTH` levels deep."""
    if not isinstance(meta, dict):
        raise InputError(f"{source}: expected a JSON object, got {type(meta).__name__}")
    if _depth(meta, META_MAX_DEPTH) > META_MAX_DEPTH:
        raise InputError(f"{source}: nested more than {META_MAX_DEPTH} levels deep (expected a run's metadata)")
    schema = meta.get("schema")
    if schema != SCHEMA_VERSION:
        raise InputError(
            f"{source}: schema {schema!r} is not one this version reads (expected {SCHEMA_VERSION})"
        )
    nav = meta.get("nav_frame", "NED")
    if nav not in NAV_FRAMES:
        raise InputError(f"{source}: nav_frame {nav!r}, expected 'NED' (importers convert ENU)")
    body = meta.get("body_frame", "FRD")
    if body not in BODY_FRAMES:
        raise InputError(f"{source}: body_frame {body!r}, expected one of {', '.join(BODY_FRAMES)}")
    covers = meta.get("gyro_sample_covers", "next_interval")
    if covers not in GYRO_SAMPLE_COVERS:
        raise InputError(
            f"{source}: gyro_sample_covers {covers!r}, expected one of {', '.join(GYRO_SAMPLE_COVERS)}")
    mag_cal = meta.get("magnetometer_calibrated", False)
    if not isinstance(mag_cal, bool):
        raise InputError(f"{source}: magnetometer_calibrated {mag_cal!r}, expected true or false")
    heading = meta.get("smoothed_heading", "magnetic")
    if heading not in SMOOTHED_HEADINGS:
        raise InputError(f"{source}: smoothed_heading {heading!r}, expected one of {', '.join(SMOOTHED_HEADINGS)}")
    for key in META_OBJECTS:
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            raise InputError(f"{source}: {key} = {meta[key]!r}, expected a JSON object")
    for key in META_STRINGS:
        val = meta.get(key)
        if val is not None and (not isinstance(val, str) or not val.isprintable()):
            raise InputError(f"{source}: {key} = {val!r}, expected a string (printable, one line)")
    for key, spec in META_NUMBERS.items():
        val = _meta_value(meta, key)
        if val is not None:
            _check_meta_number(key, val, spec, source)
    out = dict(meta)
    out.setdefault("name", "run")
    out["nav_frame"] = nav
    out["body_frame"] = body
    return out
