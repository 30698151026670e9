"""Import a CSV or Parquet log through a column map (TOML), and the map format.

A map says which column holds what, in which unit and frame; see the README
("CSV and Parquet import maps") for a worked example. Its tables:

``[time]``       ``column``, ``unit`` = s | ms | us | ns
``[frames]``     ``nav`` = NED | ENU (the frame attitude columns refer to),
                 ``body`` = FRD | FLU | sensor (the axes of the sensor columns)
``[imu]``        ``gyro`` = [x, y, z columns], ``gyro_unit`` = rad/s | deg/s,
                 ``accel`` = [x, y, z], ``accel_unit`` = m/s^2 | g
``[mag]``        ``columns`` = [x, y, z], ``unit`` = uT | nT | mG | Gauss (optional)
``[attitude.NAME]`` ``quaternion`` = [4 columns] with ``order`` = wxyz | xyzw, or
                 ``euler`` = [yaw, pitch, roll columns] (ZYX) with ``euler_unit`` = deg | rad
``[aiding.NAME]`` ``column`` (and ``scale``, default 1): written as ``depth_m`` for
                 depth, ``speed_m_s`` for speed, ``value`` otherwise
``[scored]``     ``column``: a boolean or 0/1 column
``[meta]``       anything to merge into meta.json (``name``, ``location``, ...)

Everything is converted to SI, NED and (for FLU) FRD at this boundary. Rows
where every column of a table is empty (a slower stream in a shared file) are
left out of that table; rows with some values missing are left to validation.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run, check_name
from ahrsref.datasets.validate import AIDING_COLUMNS
from ahrsref.errors import InputError
from ahrsref.geometry import (
    G0_M_S2,
    Q_FRD_FLU_WXYZ,
    Q_NED_ENU_WXYZ,
    flu_to_frd,
    quat_from_euler_zyx,
    quat_multiply,
)

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": G0_M_S2}
MAG_UNITS = {"uT": 1.0, "nT": 1e-3, "mG": 0.1, "Gauss": 100.0, "G": 100.0}
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}
#: Imported quaternions are normalised; one whose norm is off 1 by more than
#: this (a wrong column or order, not rounding in a text file) is refused.
IMPORT_QUAT_NORM_TOLERANCE = 1e-2


def load_map(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a column map TOML file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: map file not found")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid TOML ({exc})") from None


class _Map:
    """Typed access to a map with messages that say where the problem is."""

    def __init__(self, spec: dict[str, Any], name: str, columns: list[str], data: str) -> None:
        self.spec = spec
        self.name = name
        self.columns = columns
        self.data = data

    def section(self, key: str, required: bool = True) -> dict[str, Any]:
        sec = self.spec.get(key)
        if sec is None:
            if required:
                raise InputError(f"{self.name}: no [{key}] table (see the README's map format)")
            return {}
        if not isinstance(sec, dict):
            raise InputError(f"{self.name}: [{key}] must be a table")
        return sec

    def unit(self, sec: dict[str, Any], key: str, where: str, units: dict[str, float],
             default: str | None = None) -> float:
        u = sec.get(key, default)
        if u not in units:
            raise InputError(
                f"{self.name}: [{where}] {key} = {u!r}, expected one of {', '.join(units)}"
            )
        return units[u]

    def cols(self, sec: dict[str, Any], key: str, where: str, n: int) -> list[str]:
        c = sec.get(key)
        if not (isinstance(c, list) and len(c) == n and all(isinstance(x, str) for x in c)):
            raise InputError(f"{self.name}: [{where}] {key} must list {n} column names")
        for name in c:
            self.column(name, f"[{where}] {key}")
        return c

    def column(self, name: Any, where: str) -> str:
        if not isinstance(name, str):
            raise InputError(f"{self.name}: {where} must be a column name")
        if name not in self.columns:
            shown = ", ".join(self.columns[:12]) + (" ..." if len(self.columns) > 12 else "")
            raise InputError(
                f"{self.data}: no column {name!r} (named in {self.name} {where}; the file has: {shown})"
            )
        return name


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


@dataclass(frozen=True)
class _Frames:
    """The map's [frames]: the nav frame (NED or ENU) and the body frame (FRD, FLU or sensor)."""

    nav: str
    body: str

    def body_vectors(self, v: np.ndarray) -> np.ndarray:
        return flu_to_frd(v) if self.body == "FLU" else v


def _frames(m: _Map, map_name: str) -> _Frames:
    frames = m.section("frames", required=False)
    nav = frames.get("nav", "NED")
    body = frames.get("body", "sensor")
    if nav not in ("NED", "ENU"):
        raise InputError(f"{map_name}: [frames] nav = {nav!r}, expected NED or ENU")
    if body not in ("FRD", "FLU", "sensor"):
        raise InputError(f"{map_name}: [frames] body = {body!r}, expected FRD, FLU or sensor")
    return _Frames(nav, body)


def _imu_table(df: pd.DataFrame, m: _Map, t: np.ndarray, fr: _Frames, source: str) -> pd.DataFrame:
    isec = m.section("imu")
    gyro = _numeric(df, m.cols(isec, "gyro", "imu", 3), source)
    gyro *= m.unit(isec, "gyro_unit", "imu", GYRO_UNITS, "rad/s")
    acc = _numeric(df, m.cols(isec, "accel", "imu", 3), source)
    acc *= m.unit(isec, "accel_unit", "imu", ACCEL_UNITS, "m/s^2")
    gyro, acc = fr.body_vectors(gyro), fr.body_vectors(acc)
    sampled = ~(np.isnan(gyro).all(axis=1) & np.isnan(acc).all(axis=1))
    return pd.DataFrame({"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                         "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})[sampled]


def _mag_table(df: pd.DataFrame, m: _Map, t: np.ndarray, fr: _Frames, source: str) -> pd.DataFrame | None:
    msec = m.section("mag", required=False)
    if not msec:
        return None
    mag = _numeric(df, m.cols(msec, "columns", "mag", 3), source)
    mag = fr.body_vectors(mag * m.unit(msec, "unit", "mag", MAG_UNITS, "uT"))
    keep = ~np.isnan(mag).all(axis=1)
    return pd.DataFrame({"t": t, "mx": mag[:, 0], "my": mag[:, 1], "mz": mag[:, 2]})[keep]


def _quaternions(df: pd.DataFrame, m: _Map, asec: dict[str, Any], where: str, fr: _Frames,
                 source: str, map_name: str) -> np.ndarray:
    """(N, 4) body -> NED, unit, scalar first and positive, from a quaternion or ZYX Euler map."""
    if "quaternion" in asec:
        q = _numeric(df, m.cols(asec, "quaternion", where, 4), source)
        order = asec.get("order", "wxyz")
        if order == "xyzw":
            q = q[:, [3, 0, 1, 2]]
        elif order != "wxyz":
            raise InputError(f"{map_name}: [{where}] order = {order!r}, expected wxyz or xyzw")
    elif "euler" in asec:
        e = _numeric(df, m.cols(asec, "euler", where, 3), source)
        e *= m.unit(asec, "euler_unit", where, ANGLE_UNITS, "deg")
        q = quat_from_euler_zyx(e[:, 0], e[:, 1], e[:, 2])
    else:
        raise InputError(f"{map_name}: [{where}] needs quaternion = [...] or euler = [...]")
    if fr.nav == "ENU":
        q = quat_multiply(Q_NED_ENU_WXYZ, q)
    if fr.body == "FLU":
        q = quat_multiply(q, Q_FRD_FLU_WXYZ)
    norm = np.linalg.norm(q, axis=1)
    off = np.abs(norm - 1.0) > IMPORT_QUAT_NORM_TOLERANCE  # NaN rows compare False
    if off.any():
        row = int(np.argmax(off))
        raise InputError(
            f"{source}: [{where}] quaternion at row {row} has norm {norm[row]:.6g}, expected unit "
            f"quaternions in the order {asec.get('order', 'wxyz')} (check the columns and order)"
        )
    q = q / norm[:, None]
    out: np.ndarray = np.where(q[:, :1] < 0, -q, q)
    return out


def _attitude_tables(df: pd.DataFrame, m: _Map, t: np.ndarray, fr: _Frames, source: str,
                     map_name: str) -> dict[str, pd.DataFrame]:
    attitude: dict[str, pd.DataFrame] = {}
    for name, asec in m.section("attitude", required=False).items():
        where = f"attitude.{name}"
        check_name(name, "attitude")
        if not isinstance(asec, dict):
            raise InputError(f"{map_name}: [{where}] must be a table")
        q = _quaternions(df, m, asec, where, fr, source, map_name)
        attitude[name] = pd.DataFrame({"t": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]})
    return attitude


def _aiding_tables(df: pd.DataFrame, m: _Map, t: np.ndarray, source: str, map_name: str) -> dict[str, pd.DataFrame]:
    aiding: dict[str, pd.DataFrame] = {}
    for name, asec in m.section("aiding", required=False).items():
        check_name(name, "aiding")
        if not isinstance(asec, dict):
            raise InputError(f"{map_name}: [aiding.{name}] must be a table")
        col = m.column(asec.get("column"), f"[aiding.{name}] column")
        val = _numeric(df, [col], source)[:, 0] * float(asec.get("scale", 1.0))
        out_col = AIDING_COLUMNS.get(name, ("value",))[0]
        keep = np.isfinite(val)
        aiding[name] = pd.DataFrame({"t": t[keep], out_col: val[keep]})
    return aiding


def _scored_table(df: pd.DataFrame, m: _Map, t: np.ndarray, source: str) -> pd.DataFrame | None:
    ssec = m.section("scored", required=False)
    if not ssec:
        return None
    col = m.column(ssec.get("column"), "[scored] column")
    s = _numeric(df, [col], source)[:, 0]
    return pd.DataFrame({"t": t, "scored": s != 0})


def table_to_run(df: pd.DataFrame, spec: dict[str, Any], source: str, map_name: str) -> Run:
    """Convert a loaded table with its map into a validated `Run`."""
    m = _Map(spec, map_name, [str(c) for c in df.columns], source)
    tsec = m.section("time")
    tcol = m.column(tsec.get("column"), "[time] column")
    t = _numeric(df, [tcol], source)[:, 0] * m.unit(tsec, "unit", "time", TIME_UNITS, "s")
    fr = _frames(m, map_name)
    imu = _imu_table(df, m, t, fr, source)
    mag_df = _mag_table(df, m, t, fr, source)
    attitude = _attitude_tables(df, m, t, fr, source, map_name)
    aiding = _aiding_tables(df, m, t, source, map_name)
    scored = _scored_table(df, m, t, source)
    meta: dict[str, Any] = {"schema": 1, "name": Path(source).stem, "nav_frame": "NED",
                            "body_frame": "FRD" if fr.body in ("FRD", "FLU") else "sensor"}
    extra = m.section("meta", required=False)
    meta |= {k: val for k, val in extra.items() if k not in ("schema", "nav_frame", "body_frame")}
    meta["source"] = {"format": Path(source).suffix.lstrip(".") or "table", "file": Path(source).name,
                      "map": Path(map_name).name, "nav_frame": fr.nav, "body_frame": fr.body}
    run = Run(imu=imu.reset_index(drop=True), meta=meta,
              mag=None if mag_df is None else mag_df.reset_index(drop=True),
              attitude=attitude, aiding=aiding, scored=scored)
    return run.validated(source)


def import_table(path: str | os.PathLike[str], map_path: str | os.PathLike[str], fmt: str) -> Run:
    """Import a ``csv`` or ``parquet`` file with a column map."""
    src = Path(path)
    spec = load_map(map_path)
    if not src.is_file():
        raise InputError(f"{src}: file not found")
    try:
        if fmt == "csv":
            df = pd.read_csv(src, comment="#")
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
