"""The `Run` model and the run folder on disk (DESIGN.md, "Run folder").

```
RUN/
  meta.json              {"schema": 1, "name": ..., "nav_frame": "NED", "body_frame": "FRD", ...}
  imu.parquet            t, gx, gy, gz [rad/s], ax, ay, az [m/s^2]
  mag.parquet            t, mx, my, mz [uT]          (optional)
  attitude/NAME.parquet  t, qw, qx, qy, qz [, sigma_roll, sigma_pitch, sigma_yaw in rad]
  aiding/NAME.parquet    depth (t, depth_m), speed (t, speed_m_s), ...
  scored.parquet         t, scored (bool)            (optional)
```

`read_run` validates every table (`ahrsref.datasets.validate`); `write_run`
writes a whole folder into a temporary sibling and renames it into place, so a
failure leaves no partial run behind.
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ahrsref.atomic import atomic_file, atomic_folder
from ahrsref.datasets import validate as v
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.outputs import check_out
from ahrsref.timeseries import sample_intervals

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class ForwardSpeed:
    """Speed along the body x axis (no sideslip) at given times.

    Attributes:
        speed_m_s: (N,) [m/s]. rate_m_s2: (N,) its time derivative [m/s^2].
        source: ``aiding/speed`` or ``meta.nominal_speed_m_s``.
    """

    speed_m_s: np.ndarray
    rate_m_s2: np.ndarray
    source: str


@dataclass(frozen=True)
class MagneticInfo:
    """meta.json ``magnetic``: declination [deg] (magnetic north east of true
    positive; 0 when absent), dip [deg] and field strength [uT] (None when absent)."""

    declination_deg: float = 0.0
    dip_deg: float | None = None
    field_ut: float | None = None

    @property
    def declination_rad(self) -> float:
        return math.radians(self.declination_deg)

    @classmethod
    def from_meta(cls, meta: dict[str, Any], where: str) -> MagneticInfo:
        block = meta.get("magnetic") or {}
        if not isinstance(block, dict):
            raise InputError(f"{where}: meta.json magnetic = {block!r}, expected an object "
                             "(declination_deg, dip_deg, field_uT)")
        out: dict[str, float] = {}
        for key, name, lo, hi in (("declination_deg", "declination_deg", -180.0, 180.0),
                                  ("dip_deg", "dip_deg", -90.0, 90.0), ("field_uT", "field_ut", 0.0, 1000.0)):
            val = block.get(key)
            if val is None:
                continue
            if isinstance(val, bool) or not isinstance(val, int | float) or not (lo <= val <= hi):
                raise InputError(f"{where}: meta.json magnetic.{key} = {val!r}, expected a number in "
                                 f"[{lo:g}, {hi:g}]")
            out[name] = float(val)
        return cls(**out)


@dataclass
class Run:
    """One recorded (or simulated) run, in the contract's units and frames.

    Attributes:
        imu: columns t [s], gx, gy, gz [rad/s], ax, ay, az [m/s^2] (specific force), body frame.
        meta: the meta.json content (``schema``, ``name``, ``nav_frame``, ``body_frame``, ...).
        mag: columns t [s], mx, my, mz [uT], body frame; None when the run has no magnetometer.
        attitude: name -> table t, qw, qx, qy, qz (body->NED, scalar first) [, sigma_* rad].
        aiding: name -> table t and the stream's columns (``depth_m``, ``speed_m_s``, ...).
        scored: table t, scored (bool): the spans that count when scoring; None = all.
    """

    imu: pd.DataFrame
    meta: dict[str, Any]
    mag: pd.DataFrame | None = None
    attitude: dict[str, pd.DataFrame] = field(default_factory=dict)
    aiding: dict[str, pd.DataFrame] = field(default_factory=dict)
    scored: pd.DataFrame | None = None

    @property
    def name(self) -> str:
        return str(self.meta.get("name", "run"))

    @property
    def t_s(self) -> np.ndarray:
        """IMU time stamps (N,) [s]."""
        return self.imu["t"].to_numpy()

    @property
    def omega_b_rad_s(self) -> np.ndarray:
        """Gyro (N, 3) [rad/s], body frame."""
        return self.imu[["gx", "gy", "gz"]].to_numpy()

    @property
    def f_b_m_s2(self) -> np.ndarray:
        """Accelerometer specific force (N, 3) [m/s^2], body frame."""
        return self.imu[["ax", "ay", "az"]].to_numpy()

    @property
    def duration_s(self) -> float:
        t = self.t_s
        return float(t[-1] - t[0])

    @property
    def sample_rate_hz(self) -> float:
        """Median IMU sample rate [Hz]."""
        return float(1.0 / np.median(np.diff(self.t_s)))

    @property
    def gyro_sample_covers(self) -> str:
        """Which interval a gyro sample describes (meta ``gyro_sample_covers``).

        ``next_interval`` (the default; the simulator's): sample k is the rate over
        [t_k, t_k+1]. ``previous_interval`` (BROAD, and filters that integrate each
        sample as it arrives): over [t_k-1, t_k]. Getting it wrong lags the whole
        attitude by one sample: 1.3 deg of inclination on BROAD's fast trial 07.
        """
        value = str(self.meta.get("gyro_sample_covers", "next_interval"))
        if value not in ("next_interval", "previous_interval"):
            raise InputError(
                f"{self.name}: meta.json gyro_sample_covers = {value!r}, expected next_interval or previous_interval")
        return value

    def interval_gyro(self) -> np.ndarray:
        """(N, 3) gyro rate [rad/s] over each interval [t_k, t_k+1], per `gyro_sample_covers`."""
        omega = self.omega_b_rad_s.copy()
        if self.gyro_sample_covers == "previous_interval":
            # sample k is the rate over [t_k-1, t_k]: the one for [t_k, t_k+1] is sample k + 1
            omega = np.vstack([omega[1:], omega[-1:]])
        return omega

    def sample_intervals(self) -> np.ndarray:
        """(N,) dt_k = t_k+1 - t_k [s], the last one repeated."""
        return sample_intervals(self.t_s)

    @property
    def has_mag(self) -> bool:
        """Whether the run has a magnetometer table."""
        return self.mag is not None

    @property
    def magnetic(self) -> MagneticInfo:
        """meta.json ``magnetic``, checked (declination 0 when absent)."""
        return MagneticInfo.from_meta(self.meta, self.name)

    def forward_speed(self, t: np.ndarray) -> ForwardSpeed | None:
        """The vehicle's speed along body x at ``t`` (None without a source or a forward axis).

        Sources, first found: aiding/speed (two samples or more; its rate by
        finite differences), meta.json ``nominal_speed_m_s`` (> 0, rate 0).
        A ``sensor`` body frame has no known forward axis: None, with a warning
        when a source exists (the speed correction is then not applied).
        """
        if "speed" in self.aiding and len(self.aiding["speed"]) >= 2:
            sp = self.aiding["speed"]
            ts, us = sp["t"].to_numpy(), sp["speed_m_s"].to_numpy()
            found = ForwardSpeed(np.interp(t, ts, us), np.interp(t, ts, np.gradient(us, ts)), "aiding/speed")
        else:
            nominal = self.meta.get("nominal_speed_m_s")
            if not (isinstance(nominal, int | float) and not isinstance(nominal, bool) and nominal > 0):
                return None
            found = ForwardSpeed(np.full(t.shape, float(nominal)), np.zeros(t.shape), "meta.nominal_speed_m_s")
        if self.meta.get("body_frame", "FRD") not in ("FRD", "FLU"):
            warnings.warn(f"{self.name}: body frame {self.meta.get('body_frame')!r} has no known forward axis: "
                          "the speed correction is not applied", AhrsrefWarning, stacklevel=3)
            return None
        return found

    def slice(self, i0: int, i1: int) -> Run:
        """The part between IMU samples ``i0`` (included) and ``i1`` (excluded).

        The field and aiding streams keep a margin for interpolation
        (`margin_rows`). Attitude tables and the scored mask are not carried
        (estimators never read them).
        """
        t = self.t_s
        lo, hi = t[i0], t[i1 - 1]

        def part(df: pd.DataFrame) -> pd.DataFrame:
            a, b = margin_rows(df["t"].to_numpy(), lo, hi)
            return df.iloc[a:b].reset_index(drop=True)

        return Run(imu=self.imu.iloc[i0:i1].reset_index(drop=True), meta=self.meta,
                   mag=None if self.mag is None else part(self.mag),
                   aiding={k: part(v) for k, v in self.aiding.items()})

    def window(self, i0: int, i1: int) -> Run:
        """IMU rows [i0, i1) as a run to solve: the run itself when that is all of it, else `slice`."""
        return self if (i0, i1) == (0, len(self.imu)) else self.slice(i0, i1)

    def validated(self, source: str = "run") -> Run:
        """A copy with every table checked and cleaned (see `ahrsref.datasets.validate`)."""
        return Run(
            imu=v.validate_imu(self.imu, f"{source}/imu"),
            meta=v.validate_meta(self.meta, f"{source}/meta.json"),
            mag=None if self.mag is None else v.validate_mag(self.mag, f"{source}/mag"),
            attitude={
                check_name(k, "attitude"): v.validate_attitude(df, f"{source}/attitude/{k}")
                for k, df in self.attitude.items()
            },
            aiding={
                check_name(k, "aiding"): v.validate_aiding(df, k, f"{source}/aiding/{k}")
                for k, df in self.aiding.items()
            },
            scored=None if self.scored is None else v.validate_scored(self.scored, f"{source}/scored"),
        )


class RunLike(Protocol):
    """What an estimator solving a run window by window needs of it: a `Run`, or
    `ahrsref.datasets.stream.RunSource` (a run folder read window by window)."""

    @property
    def meta(self) -> dict[str, Any]: ...
    @property
    def aiding(self) -> dict[str, pd.DataFrame]: ...
    @property
    def name(self) -> str: ...
    @property
    def t_s(self) -> np.ndarray: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def sample_rate_hz(self) -> float: ...
    @property
    def has_mag(self) -> bool: ...
    def window(self, i0: int, i1: int) -> Run: ...


def margin_rows(t: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    """Rows [a, b) of a stream stamped ``t`` that cover [lo, hi] with a margin for
    interpolation: 1 s, and at least one sample beyond each end."""
    a = min(int(np.searchsorted(t, lo - 1.0)), max(int(np.searchsorted(t, lo, side="right")) - 1, 0))
    b = max(int(np.searchsorted(t, hi + 1.0)), int(np.searchsorted(t, hi)) + 1)
    return a, b


def check_name(name: str, kind: str) -> str:
    """A table name usable as a file name (letters, digits, ``_ . -``)."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or len(name) > 100:
        name = str(name)
        raise InputError(f"{kind} name {name[:40]!r}{'...' if len(name) > 40 else ''} is not usable as a file "
                         "name (letters, digits, _ . -; at most 100)")
    return name


def _named_tables(folder: Path, kind: str) -> list[Path]:
    """The ``*.parquet`` tables of ``folder`` whose names `check_name` accepts; the others are
    left out with a warning (a name no command writes, e.g. one with a newline)."""
    out = []
    for p in sorted(folder.glob("*.parquet")):
        try:
            check_name(p.stem, kind)
            out.append(p)
        except InputError:
            warnings.warn(f"{p!r}: {kind} table name is not usable (letters, digits, _ . -); left out",
                          AhrsrefWarning, stacklevel=3)
    return out


def _read_parquet(path: Path) -> pd.DataFrame:
    try:
        return pd.read_parquet(path, engine="pyarrow")
    except Exception as exc:  # pyarrow raises several types for damaged files
        raise parquet_error(path, exc) from None


def parquet_error(path: Path, exc: Exception) -> InputError:
    """The one line for a Parquet file that could not be read."""
    if isinstance(exc, FileNotFoundError):
        return InputError(f"{path}: file not found")
    first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return InputError(f"{path}: not a readable Parquet file ({first})")


def read_meta(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``RUN/meta.json``."""
    path = Path(run_dir) / "meta.json"
    if not Path(run_dir).is_dir():
        raise InputError(f"{run_dir}: no such run folder")
    if not path.is_file():
        raise InputError(f"{run_dir}: not a run folder (no meta.json)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise InputError(f"{path}: nested too deeply to be a run's metadata") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return v.validate_meta(meta, str(path))


def read_attitude(run_dir: str | os.PathLike[str], name: str) -> pd.DataFrame:
    """Read and check one attitude table ``RUN/attitude/NAME.parquet``."""
    path = Path(run_dir) / "attitude" / f"{check_name(name, 'attitude')}.parquet"
    if not path.is_file():
        have = sorted(p.stem for p in (Path(run_dir) / "attitude").glob("*.parquet"))
        raise InputError(
            f"{path}: no attitude table {name!r} (the run has: {', '.join(have) or 'none'})"
        )
    return v.validate_attitude(_read_parquet(path), str(path))


def imu_table(root: Path) -> Path:
    """``RUN/imu.parquet``, which every run has (else a one-line error)."""
    path = root / "imu.parquet"
    if not path.is_file():
        raise InputError(f"{path}: file not found (every run needs imu.parquet)")
    return path


def read_aiding(root: Path) -> dict[str, pd.DataFrame]:
    """Every ``RUN/aiding/NAME.parquet``, checked: name -> table."""
    return {p.stem: v.validate_aiding(_read_parquet(p), p.stem, str(p))
            for p in _named_tables(root / "aiding", "aiding")}


def read_run(run_dir: str | os.PathLike[str]) -> Run:
    """Read a run folder and validate every table in it."""
    root = Path(run_dir)
    meta = read_meta(root)
    imu_path = imu_table(root)
    imu = v.validate_imu(_read_parquet(imu_path), str(imu_path))
    mag_path = root / "mag.parquet"
    mag = v.validate_mag(_read_parquet(mag_path), str(mag_path)) if mag_path.is_file() else None
    v.check_tables_gyro(imu, str(imu_path))
    attitude = {}
    for p in _named_tables(root / "attitude", "attitude"):
        attitude[p.stem] = v.validate_attitude(_read_parquet(p), str(p))
    aiding = read_aiding(root)
    sc_path = root / "scored.parquet"
    scored = v.validate_scored(_read_parquet(sc_path), str(sc_path)) if sc_path.is_file() else None
    check_clocks(root, imu["t"].to_numpy(), mag, attitude, aiding, scored)
    return Run(imu=imu, meta=meta, mag=mag, attitude=attitude, aiding=aiding, scored=scored)


def check_clocks(root: Path, imu_t: np.ndarray, mag: pd.DataFrame | None = None,
                 attitude: dict[str, pd.DataFrame] | None = None, aiding: dict[str, pd.DataFrame] | None = None,
                 scored: pd.DataFrame | None = None) -> None:
    """`validate.check_run_overlap` of a run's timed tables (named as files under ``root``) against
    the IMU's stamps ``imu_t``; not aiding/position, whose fixes outside the run the smoother leaves
    out (nothing is held)."""
    tables: dict[str, pd.DataFrame] = {"mag": mag} if mag is not None else {}
    tables |= {f"attitude/{k}": df for k, df in (attitude or {}).items()}
    tables |= {f"aiding/{k}": df for k, df in (aiding or {}).items() if k != "position"}
    if scored is not None:
        tables["scored"] = scored
    times = {f"{root}/{k}.parquet": df["t"].to_numpy(dtype=np.float64) for k, df in tables.items()
             if "t" in df.columns and pd.api.types.is_numeric_dtype(df["t"])}
    v.check_run_overlap(np.asarray(imu_t, dtype=np.float64), times, masks=(f"{root}/scored.parquet",))


#: Rows per Parquet row group in the tables a run folder is written with: a
#: window of a long log (`ahrsref.datasets.stream`) then decodes little
#: beyond its own rows (131072 rows: 22 min at 100 Hz).
ROW_GROUP_ROWS = 131072


def dictionary_columns(columns: Any, dtypes: Any) -> list[str]:
    """The columns worth Parquet's dictionary encoding: all but the floating-point ones. A
    float column of measurements has few repeated values: pyarrow tried a dictionary on each
    and fell back, which took 3/4 of the write time (117 ms -> 32 ms on 180k attitude rows,
    the file 15 % smaller)."""
    return [str(c) for c, d in zip(columns, dtypes, strict=True) if not pd.api.types.is_float_dtype(d)]


def _write_table(df: pd.DataFrame, path: Path) -> None:
    df.reset_index(drop=True).to_parquet(path, engine="pyarrow", index=False, row_group_size=ROW_GROUP_ROWS,
                                         use_dictionary=dictionary_columns(df.columns, df.dtypes))


def write_run(run: Run, run_dir: str | os.PathLike[str]) -> Path:
    """Write ``run`` as a run folder at ``run_dir``, all or nothing.

    An existing empty folder, or an existing run folder (one with meta.json),
    is replaced; any other existing path is refused.
    """
    dest = check_out(run_dir, "folder", run_folder_ok=True)
    if set(v.IMU_COLUMNS) <= set(run.imu.columns) and len(run.imu) >= 2:  # an importer's unit error stops here
        v.check_tables_gyro(run.imu, f"{dest}/imu.parquet")
        check_clocks(dest, run.imu["t"].to_numpy(), run.mag, run.attitude, run.aiding, run.scored)
    if dest.exists():
        if not dest.is_dir():
            raise InputError(f"{dest}: exists and is not a folder (expected a run folder path)")
        if any(dest.iterdir()) and not (dest / "meta.json").is_file():
            raise InputError(f"{dest}: exists, is not empty and is not a run folder; choose another --out")
    with atomic_folder(dest) as tmp:
        meta = v.validate_meta({"schema": v.SCHEMA_VERSION, "nav_frame": "NED", "body_frame": "FRD"} | run.meta,
                               f"{dest}/meta.json")
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n", encoding="utf-8")
        _write_table(run.imu, tmp / "imu.parquet")
        if run.mag is not None:
            _write_table(run.mag, tmp / "mag.parquet")
        if run.attitude:
            (tmp / "attitude").mkdir()
            for name, df in run.attitude.items():
                _write_table(df, tmp / "attitude" / f"{check_name(name, 'attitude')}.parquet")
        if run.aiding:
            (tmp / "aiding").mkdir()
            for name, df in run.aiding.items():
                _write_table(df, tmp / "aiding" / f"{check_name(name, 'aiding')}.parquet")
        if run.scored is not None:
            _write_table(run.scored, tmp / "scored.parquet")
    return dest


def write_attitude(run_dir: str | os.PathLike[str], name: str, df: pd.DataFrame) -> Path:
    """Add or replace ``RUN/attitude/NAME.parquet`` atomically (checked first)."""
    df = v.validate_attitude(df, f"attitude table {name!r}")
    folder = Path(run_dir) / "attitude"
    folder.mkdir(exist_ok=True)
    path = folder / f"{check_name(name, 'attitude')}.parquet"
    with atomic_file(path) as tmp:  # 0644, as the run's other tables
        _write_table(df, tmp)
    return path
