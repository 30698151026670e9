"""Checks applied to every table when a run is loaded or imported.

Each check either passes the table on (possibly cleaned, with an
`AhrsrefWarning`) or raises `InputError` with one line that names the file,
the column, the value and what is expected. The thresholds are module
constants so that callers and documentation share one source.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.errors import AhrsrefWarning, InputError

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
    return df.reset_index(drop=True)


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


def validate_meta(meta: Any, source: str) -> dict[str, Any]:
    """The checked meta.json content."""
    if not isinstance(meta, dict):
        raise InputError(f"{source}: expected a JSON object, got {type(meta).__name__}")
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
    out = dict(meta)
    out.setdefault("name", "run")
    out["nav_frame"] = nav
    out["body_frame"] = body
    return out
