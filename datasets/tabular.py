"""Import a CSV or Parquet log through a column map (TOML).

A map says which column holds what, in which unit, scale, axes and frame; the
README ("CSV and Parquet import maps") documents every key with worked
examples, and `ahrsref.datasets.mapspec` holds the key schema, the typed
access and the frames. Its tables:

``[csv]``        ``delimiter``, ``decimal``, ``header_rows``, ``names_row``, ``comment``
``[time]``       ``column``, ``unit`` = s | ms | us | ns | ticks, ``scale``, ``period_s``
                 (ticks), ``week_column`` (GPS week; ``column`` then seconds of week)
``[frames]``     ``nav`` = NED | ENU | NWU, ``body`` = FRD | FLU | RFU | sensor
``[imu]``        ``gyro``, ``gyro_unit``, ``gyro_scale``, ``accel``, ``accel_unit``,
                 ``accel_scale``, ``axes`` | ``matrix`` (or ``gyro_axes``, ``accel_axes``,
                 ``gyro_matrix``, ``accel_matrix``), ``frames = { body = .. }``
``[mag]``        ``columns``, ``unit`` = uT | nT | mG | Gauss | T, ``scale``, ``axes`` |
                 ``matrix``, ``frames`` (optional table)
``[attitude.NAME]`` ``quaternion`` with ``order`` = wxyz | xyzw and ``conjugate``, or
                 ``euler`` with ``euler_unit`` and ``euler_order`` = ZYX | ZXY; ``frames``
``[aiding.NAME]`` ``column``, ``scale``; ``[scored]`` ``column``; ``[meta]`` (free)

Order of the conversions of a sensor vector: unit, then scale, then the axis
remap (into the table's body frame), then that frame to FRD. Everything leaves
in SI units, NED and FRD (or the sensor's axes). Rows where every column of a
table is empty (a slower stream in a shared file) are left out of that table;
rows with some values missing are left to validation.
"""

from __future__ import annotations

import io
import os
import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.mapspec import (
    Frames,
    MapReader,
    axes_matrix,
    check_keys,
    global_frames,
    quat_from_novatel_zxy,
    table_frames,
)
from ahrsref.datasets.run import Run, check_name
from ahrsref.datasets.validate import AIDING_COLUMNS, SENSOR_RATE_HZ
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.geometry import G0_M_S2, quat_conjugate, quat_from_euler_zyx

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": G0_M_S2}
MAG_UNITS = {"uT": 1.0, "nT": 1e-3, "mG": 0.1, "Gauss": 100.0, "G": 100.0, "T": 1e6}
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}
GPS_WEEK_S = 604800.0
#: Imported quaternions are normalised; one whose norm is off 1 by more than
#: this (a wrong column or order, not rounding in a text file) is refused.
IMPORT_QUAT_NORM_TOLERANCE = 1e-2
#: ... unless such rows are at most this share of the table: then they are glitches (an
#: interpolated sign flip, a dropped sample), left out with a warning.
IMPORT_QUAT_BAD_SHARE = 0.01


def load_map(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a column map TOML file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: map file not found")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid TOML ({exc})") from None


def check_map(spec: dict[str, Any], map_name: str) -> None:
    """InputError unless the map has [time] and [imu] tables and only known keys."""
    m = MapReader(spec, map_name, [], "")
    m.section("time")
    m.section("imu")
    check_keys(spec, map_name)


def _numeric(df: pd.DataFrame, cols: list[str], source: str) -> np.ndarray:
    out = np.empty((len(df), len(cols)))
    for i, c in enumerate(cols):
        try:
            out[:, i] = pd.to_numeric(df[c], errors="raise").to_numpy(dtype=np.float64)
        except (ValueError, TypeError):
            bad = df[c][pd.to_numeric(df[c], errors="coerce").isna() & df[c].notna()]
            raise InputError(
                f"{source}: column {c!r} has a non-numeric value {bad.iloc[0]!r} at row {bad.index[0]}"
            ) from None
    return out


def _is_clock_column(col: pd.Series) -> bool:
    return bool(pd.api.types.is_datetime64_any_dtype(col) or pd.api.types.is_timedelta64_dtype(col))


def _clock_seconds(col: pd.Series) -> np.ndarray:
    """A datetime column as seconds since the Unix epoch (UTC), a duration column as seconds,
    each by its own resolution (ns, us, ms, s); NaT is NaN."""
    if pd.api.types.is_timedelta64_dtype(col):
        return col.dt.total_seconds().to_numpy(dtype=np.float64)
    if getattr(col.dt, "tz", None) is not None:
        col = col.dt.tz_convert("UTC").dt.tz_localize(None)
    return (col - pd.Timestamp(0)).dt.total_seconds().to_numpy(dtype=np.float64)


def _time(df: pd.DataFrame, m: MapReader, source: str) -> np.ndarray:
    """``t`` [s]: column x unit (or period_s for ticks) x scale, plus GPS weeks if given."""
    tsec = m.section("time")
    tcol = m.column(tsec.get("column"), "[time] column")
    unit = m.choice(tsec, "unit", "time", (*TIME_UNITS, "ticks"), "s")
    if _is_clock_column(df[tcol]):  # a datetime or duration carries its own unit
        given = [k for k in ("unit", "period_s", "scale", "week_column") if k in tsec and (k, tsec[k]) != ("unit", "s")]
        if given:
            warnings.warn(f"{source}: column {tcol!r} is a {df[tcol].dtype} column, which carries its own unit: "
                          f"{m.name} [time] {', '.join(f'{k} = {tsec[k]!r}' for k in given)} not applied",
                          AhrsrefWarning, stacklevel=3)
        return _clock_seconds(df[tcol])
    if unit == "ticks":
        t = _numeric(df, [tcol], source)[:, 0] * m.number(tsec, "period_s", "time", None, positive=True)
    elif "period_s" in tsec:
        raise InputError(f"{m.name}: [time] period_s is for unit = \"ticks\" (a sample counter), not {unit!r}")
    else:
        t = _numeric(df, [tcol], source)[:, 0] * TIME_UNITS[unit]
    scale = m.number(tsec, "scale", "time", 1.0, positive=True)
    if scale != 1.0:
        t = t * scale
    if "week_column" in tsec:
        wcol = m.column(tsec["week_column"], "[time] week_column")
        t = _numeric(df, [wcol], source)[:, 0] * GPS_WEEK_S + t
    return t


def _check_declared_unit(t: np.ndarray, df: pd.DataFrame, m: MapReader) -> None:
    """Refuse a declared [time] unit under which the IMU's rows (their ``t``) come at no plausible
    sensor rate when another unit gives one, naming the unit to declare (the run's rate check
    would name only a factor). Rows of other streams in the same table do not count."""
    tsec = m.section("time")
    unit = tsec.get("unit", "s")
    if unit not in TIME_UNITS or tsec.get("scale", 1.0) != 1.0 or _is_clock_column(df[tsec["column"]]):
        return
    column, map_name, source = tsec["column"], m.name, m.data
    steps = np.diff(np.sort(t[np.isfinite(t)]))
    steps = steps[steps > 0]
    if steps.size == 0:
        return
    dt = float(np.median(steps))
    lo, hi = SENSOR_RATE_HZ["imu"]
    if lo <= 1.0 / dt <= hi:
        return
    for other, factor in TIME_UNITS.items():
        rate = TIME_UNITS[unit] / (dt * factor)
        if other != unit and 10.0 <= rate <= 10_000.0:
            raise InputError(f"{source}: column {column!r} read in {unit} gives rows {dt:.6g} s apart ({1.0 / dt:.6g} "
                             f"Hz, outside [{lo:g}, {hi:g}] Hz); read in {other}, {rate:.6g} Hz (expected "
                             f"{map_name} [time] unit = \"{other}\")")


def _vectors(df: pd.DataFrame, m: MapReader, sec: dict[str, Any], cols: tuple[str, str, str],
             where: str, fr: Frames, source: str) -> np.ndarray:
    """(N, 3) FRD (or sensor) vectors from the columns ``sec[cols[0]]``: unit, scale, axes, frame.

    ``cols`` names the keys: the columns, the scale and the axes prefix ("" for axes / matrix).
    """
    key, scale_key, prefix = cols
    v = _numeric(df, m.cols(sec, key, where, 3), source)
    scale = m.number(sec, scale_key, where, 1.0)
    if scale != 1.0:
        v = v * scale
    remap = axes_matrix(m, sec, f"{prefix}axes", f"{prefix}matrix", where)
    if prefix and remap is None:
        remap = axes_matrix(m, sec, "axes", "matrix", where)
    elif prefix and ("axes" in sec or "matrix" in sec):
        raise InputError(f"{m.name}: [{where}] give axes / matrix or {prefix}axes / {prefix}matrix, not both")
    if remap is not None:
        v = v @ remap.T
    return fr.body_vectors(v)


def _imu_table(df: pd.DataFrame, m: MapReader, t: np.ndarray, fr: Frames, source: str) -> pd.DataFrame:
    isec = m.section("imu")
    gyro = _vectors(df, m, isec, ("gyro", "gyro_scale", "gyro_"), "imu", fr, source)
    gyro *= m.unit(isec, "gyro_unit", "imu", GYRO_UNITS, "rad/s")
    acc = _vectors(df, m, isec, ("accel", "accel_scale", "accel_"), "imu", fr, source)
    acc *= m.unit(isec, "accel_unit", "imu", ACCEL_UNITS, "m/s^2")
    sampled = ~(np.isnan(gyro).all(axis=1) & np.isnan(acc).all(axis=1))
    return pd.DataFrame({"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                         "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})[sampled]


def _mag_table(df: pd.DataFrame, m: MapReader, t: np.ndarray, fr: Frames, source: str) -> pd.DataFrame | None:
    msec = m.section("mag", required=False)
    if not msec:
        return None
    mag = _vectors(df, m, msec, ("columns", "scale", ""), "mag", fr, source)
    mag = mag * m.unit(msec, "unit", "mag", MAG_UNITS, "uT")
    keep = ~np.isnan(mag).all(axis=1)
    return pd.DataFrame({"t": t[keep], "mx": mag[keep, 0], "my": mag[keep, 1], "mz": mag[keep, 2]})


def _raw_quaternions(df: pd.DataFrame, m: MapReader, asec: dict[str, Any], where: str,
                     source: str) -> np.ndarray:
    """(N, 4) scalar-first quaternions of the table's frames from a quaternion or Euler map."""
    kind = "quaternion" if "quaternion" in asec else "euler"
    stray = [k for k in (("euler", "euler_unit", "euler_order") if kind == "quaternion" else ("order", "conjugate"))
             if k in asec]
    if stray:
        raise InputError(f"{m.name}: [{where}] {stray[0]} is a key of {'quaternion' if kind == 'euler' else 'euler'} "
                         f"tables, not of this {kind} table")
    if "quaternion" in asec:
        q = _numeric(df, m.cols(asec, "quaternion", where, 4), source)
        if m.choice(asec, "order", where, ("wxyz", "xyzw"), "wxyz") == "xyzw":
            q = q[:, [3, 0, 1, 2]]
        return quat_conjugate(q) if m.boolean(asec, "conjugate", where, False) else q
    if "euler" in asec:
        e = _numeric(df, m.cols(asec, "euler", where, 3), source)
        e *= m.unit(asec, "euler_unit", where, ANGLE_UNITS, "deg")
        if m.choice(asec, "euler_order", where, ("ZYX", "ZXY"), "ZYX") == "ZXY":
            return quat_from_novatel_zxy(e[:, 0], e[:, 1], e[:, 2])
        return quat_from_euler_zyx(e[:, 0], e[:, 1], e[:, 2])
    raise InputError(f"{m.name}: [{where}] needs quaternion = [...] or euler = [...]")


def _attitude_frames(m: MapReader, asec: dict[str, Any], where: str, base: Frames) -> Frames:
    if asec.get("euler_order") != "ZXY" or "euler" not in asec:
        return table_frames(m, asec, where, base)
    fr = table_frames(m, asec, where, Frames("ENU", "RFU"))
    if fr != Frames("ENU", "RFU"):
        raise InputError(f"{m.name}: [{where}] euler_order = \"ZXY\" is NovAtel's azimuth/pitch/roll of the "
                         f"RFU vehicle frame in ENU, not nav {fr.nav} / body {fr.body} (drop its frames)")
    return fr


def _quaternions(df: pd.DataFrame, m: MapReader, asec: dict[str, Any], where: str, fr: Frames,
                 source: str) -> np.ndarray:
    """(N, 4) body -> NED, unit, scalar first and positive (NaN rows stay NaN)."""
    q = fr.attitude(_raw_quaternions(df, m, asec, where, source))
    norm = np.linalg.norm(q, axis=1)
    off = np.abs(norm - 1.0) > IMPORT_QUAT_NORM_TOLERANCE  # NaN rows compare False
    if off.any():
        row = int(np.argmax(off))
        if off.sum() > IMPORT_QUAT_BAD_SHARE * max(int(np.isfinite(norm).sum()), 1):
            raise InputError(
                f"{source}: [{where}] quaternion at row {row} has norm {norm[row]:.6g}, expected unit "
                f"quaternions in the order {asec.get('order', 'wxyz')} (check the columns and order)"
            )
        warnings.warn(f"{source}: [{where}] {int(off.sum())} quaternion(s) of norm far from 1 left out (first at "
                      f"row {row}, norm {norm[row]:.6g}): glitches, not a wrong column", AhrsrefWarning, stacklevel=2)
        q[off] = np.nan
        norm[off] = np.nan
    q = q / norm[:, None]
    out: np.ndarray = np.where(q[:, :1] < 0, -q, q)
    return out


def _attitude_tables(df: pd.DataFrame, m: MapReader, t: np.ndarray, base: Frames, source: str,
                     bodies: dict[str, str]) -> dict[str, pd.DataFrame]:
    attitude: dict[str, pd.DataFrame] = {}
    for name, asec in m.section("attitude", required=False).items():
        where = f"attitude.{name}"
        check_name(name, "attitude")
        fr = _attitude_frames(m, asec, where, base)
        bodies[where] = fr.body
        q = _quaternions(df, m, asec, where, fr, source)
        keep = ~np.isnan(q).all(axis=1)  # a slower stream's empty rows
        attitude[name] = pd.DataFrame({"t": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
                                       "qz": q[:, 3]})[keep].reset_index(drop=True)
    return attitude


def _aiding_tables(df: pd.DataFrame, m: MapReader, t: np.ndarray, source: str) -> dict[str, pd.DataFrame]:
    aiding: dict[str, pd.DataFrame] = {}
    for name, asec in m.section("aiding", required=False).items():
        where = f"aiding.{name}"
        check_name(name, "aiding")
        col = m.column(asec.get("column"), f"[{where}] column")
        val = _numeric(df, [col], source)[:, 0] * m.number(asec, "scale", where, 1.0)
        out_col = AIDING_COLUMNS.get(name, ("value",))[0]
        keep = np.isfinite(val)
        aiding[name] = pd.DataFrame({"t": t[keep], out_col: val[keep]})
    return aiding


def _scored_table(df: pd.DataFrame, m: MapReader, t: np.ndarray, source: str) -> pd.DataFrame | None:
    ssec = m.section("scored", required=False)
    if not ssec:
        return None
    col = m.column(ssec.get("column"), "[scored] column")
    s = _numeric(df, [col], source)[:, 0]
    bad = ~np.isin(s, (0.0, 1.0)) & ~np.isnan(s)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{source}: [scored] column {col!r} = {float(s[i])!r} at row {i} (expected 0/1 or "
                         "true/false)")
    keep = ~np.isnan(s)  # an empty cell is no verdict (it counted as scored): the row leaves the mask, as a
    return pd.DataFrame({"t": t[keep], "scored": s[keep] != 0})  # slower stream's empty cells leave it


def _check_bodies(m: MapReader, bodies: dict[str, str]) -> None:
    """Every table in the sensor's axes, or every one in a named body frame (all become FRD)."""
    sensor = {k for k, b in bodies.items() if b == "sensor"}
    if sensor and len(sensor) < len(bodies):
        named = next(k for k in bodies if k not in sensor)
        first = next(k for k in bodies if k in sensor)
        raise InputError(
            f"{m.name}: [{named}] is in the body frame {bodies[named]} but [{first}] in the "
            "sensor's axes: name the sensor tables' frame too (frames = { body = \"FRD\" }, with axes = [...] "
            "if the sensor is mounted otherwise)"
        )


def table_to_run(df: pd.DataFrame, spec: dict[str, Any], source: str, map_name: str,
                 check_unit: bool = True) -> Run:
    """Convert a loaded table with its map into a validated `Run`. ``check_unit``: the map's
    [time] unit is the user's (a rewritten map of the array readers has its own ``time_unit``)."""
    check_map(spec, map_name)
    m = MapReader(spec, map_name, [str(c) for c in df.columns], source)
    t = _time(df, m, source)
    base = global_frames(m)
    bodies = {"imu": table_frames(m, m.section("imu"), "imu", base).body}
    imu = _imu_table(df, m, t, Frames(base.nav, bodies["imu"]), source)
    if check_unit:
        _check_declared_unit(imu["t"].to_numpy(dtype=np.float64), df, m)
    mag_df = None
    if m.section("mag", required=False):
        bodies["mag"] = table_frames(m, m.section("mag"), "mag", base).body
        mag_df = _mag_table(df, m, t, Frames(base.nav, bodies["mag"]), source)
    attitude = _attitude_tables(df, m, t, base, source, bodies)
    _check_bodies(m, bodies)
    aiding = _aiding_tables(df, m, t, source)
    scored = _scored_table(df, m, t, source)
    meta: dict[str, Any] = {"schema": 1, "name": Path(source).stem, "nav_frame": "NED",
                            "body_frame": "sensor" if bodies["imu"] == "sensor" else "FRD"}
    extra = m.section("meta", required=False)
    meta |= {k: val for k, val in extra.items() if k not in ("schema", "nav_frame", "body_frame")}
    meta["source"] = {"format": Path(source).suffix.lstrip(".") or "table", "file": Path(source).name,
                      "map": Path(map_name).name, "nav_frame": base.nav, "body_frame": base.body}
    run = Run(imu=imu.reset_index(drop=True), meta=meta,
              mag=None if mag_df is None else mag_df.reset_index(drop=True),
              attitude=attitude, aiding=aiding, scored=scored)
    return run.validated(source)


def _read_csv(src: Path, spec: dict[str, Any], map_name: str) -> pd.DataFrame:
    """The CSV as read with the map's [csv] options (see the README)."""
    m = MapReader(spec, map_name, [], str(src))
    sec = m.section("csv", required=False)
    delimiter = m.string(sec, "delimiter", "csv", ",")
    decimal = m.choice(sec, "decimal", "csv", (".", ","), ".")
    if len(delimiter) != 1 or delimiter in ('"', "\n", "\r") or delimiter == decimal:
        raise InputError(f"{map_name}: [csv] delimiter = {delimiter!r}, expected one character other than "
                         f"the decimal mark {decimal!r}, e.g. \";\" or \"\\t\"")
    header_rows = m.integer(sec, "header_rows", "csv", 1, 1, 100)
    names_row = m.integer(sec, "names_row", "csv", 1, 1, header_rows)
    comment = m.string(sec, "comment", "csv", "#")
    text = src.read_text(encoding="utf-8-sig")
    lines = [ln.rstrip("\n") for ln in io.StringIO(text, newline=None)  # \n, \r\n or \r line ends
             if ln.strip() and not (comment and ln.lstrip().startswith(comment))]
    skip = [i for i in range(header_rows) if i != names_row - 1]
    return pd.read_csv(io.StringIO("\n".join(lines)), sep=delimiter, decimal=decimal, header=0, skiprows=skip,
                       comment="#" if "comment" not in sec else None)


def import_table(path: str | os.PathLike[str], map_path: str | os.PathLike[str], fmt: str) -> Run:
    """Import a ``csv`` or ``parquet`` file with a column map."""
    src = Path(path)
    spec = load_map(map_path)
    check_map(spec, str(map_path))
    if not src.is_file():
        raise InputError(f"{src}: file not found")
    try:
        if fmt == "csv":
            df = _read_csv(src, spec, str(map_path))
        elif fmt == "parquet":
            df = pd.read_parquet(src, engine="pyarrow")
        else:
            raise InputError(f"unknown table format {fmt!r} (expected csv or parquet)")
    except InputError:
        raise
    except UnicodeDecodeError:
        raise InputError(f"{src}: not a text CSV file") from None
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{src}: not a readable {fmt} file ({first})") from None
    return table_to_run(df, spec, str(src), str(map_path))
