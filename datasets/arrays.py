"""Import MATLAB .mat and HDF5 files through the column map of `ahrsref.datasets.tabular`.

The map is the CSV/Parquet map (README, "CSV and Parquet import maps") with
variables where the CSV map names columns. A reference is

* ``"name"``: a whole variable. Where the map wants one column (``[time]
  column``, ``[aiding.NAME] column``, ``[scored] column``) it must be a vector
  (N, 1xN or Nx1); where it wants 3 (``gyro``, ``accel``, ``[mag] columns``,
  ``euler``) or 4 (``quaternion``) it must be 3xN / Nx3 (4xN / Nx4), the
  sample axis being the one as long as the table's time variable;
* ``["gx", "gy", "gz"]``: one vector per axis;
* ``"name[i]"``: the i-th (0-based) row of a 3xN or column of an Nx3 variable,
  and ``"-name"`` / ``"-name[i]"`` the same negated (an axis swap or a
  conjugated quaternion that ``[frames]`` cannot say);
* nested names: ``"struct.field"`` for MATLAB structs, ``"group/dataset"``
  for HDF5 groups (either separator is accepted for both).

Every table may carry its own ``time = "variable"`` (and ``time_unit``, default
``[time] unit``): streams with different time vectors (a 100 Hz IMU and a
14 Hz reference) are merged onto the union of their time stamps, each table
keeping only its own samples. A table without ``time`` uses ``[time] column``,
and every variable it names must have that time variable's length.

Loading: `scipy.io.loadmat` for MATLAB v5 files, h5py for v7.3 .mat files
(HDF5 underneath; MATLAB's column-major layout is transposed back) and for
HDF5 (a v7.3 file imported as ``hdf5`` is not transposed). The variables
become the columns of a DataFrame (``imu_gyr[0]``, ``imu_gyr[1]``, ...) and
the rewritten map goes to `table_to_run`, so units, frames and validation are
the tabular importer's.
"""

from __future__ import annotations

import copy
import difflib
import os
import re
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run
from ahrsref.datasets.tabular import TIME_UNITS, load_map, table_to_run
from ahrsref.errors import InputError

FORMATS = ("mat", "hdf5")
#: the map keys that name variables, per table kind, and how many columns each names
_TABLE_KEYS: dict[str, tuple[tuple[str, int], ...]] = {
    "imu": (("gyro", 3), ("accel", 3)),
    "mag": (("columns", 3),),
    "attitude": (("quaternion", 4), ("euler", 3)),
    "aiding": (("column", 1),),
    "scored": (("column", 1),),
}
_INDEXED = re.compile(r"^(.+)\[(\d+)\]$")
#: v7.3 .mat bookkeeping groups (cell contents, class data): not variables
_MAT73_HIDDEN = ("#refs#", "#subsystem#")


@dataclass
class _Store:
    """The numeric variables of one file by name, and how to read them."""

    path: str
    shapes: dict[str, tuple[int, ...]]
    read: Callable[[str], np.ndarray]

    def key(self, name: str) -> str | None:
        for cand in (name, name.replace(".", "/"), name.replace("/", "."), name.strip("/")):
            if cand in self.shapes:
                return cand
        return None

    def missing(self, name: str, where: str) -> InputError:
        names = list(self.shapes)
        near = difflib.get_close_matches(name, names, n=6, cutoff=0.5)
        if near:
            hint = "nearest: " + ", ".join(near)
        else:
            hint = "the file has: " + ", ".join(names[:12]) + (" ..." if len(names) > 12 else "")
        return InputError(f"{self.path}: no variable {name!r} (named in {where}; {hint})")

    def array(self, key: str) -> np.ndarray:
        a = np.asarray(self.read(key))
        if a.dtype.kind not in "biuf":
            raise InputError(f"{self.path}: variable {key!r} is not numeric (dtype {a.dtype})")
        return a.astype(np.float64)


def _flatten_mat(d: dict[str, Any], prefix: str, out: dict[str, np.ndarray]) -> None:
    """Numeric arrays of a `loadmat(simplify_cells=True)` dict, structs as ``a.b``."""
    for k, val in d.items():
        if k.startswith("__"):
            continue
        if isinstance(val, dict):
            _flatten_mat(val, f"{prefix}{k}.", out)
        elif isinstance(val, np.ndarray) and val.dtype.kind in "biuf":
            out[prefix + k] = val
        elif isinstance(val, int | float) and not isinstance(val, bool):
            out[prefix + k] = np.asarray(val)


@contextmanager
def _hdf5_store(src: Path, matlab: bool) -> Iterator[_Store]:
    import h5py

    try:
        f = h5py.File(src, "r")
    except OSError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{src}: not a readable HDF5 file ({first})") from None
    with f:
        shapes: dict[str, tuple[int, ...]] = {}

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset) and not (matlab and name.startswith(_MAT73_HIDDEN)):
                key = name.replace("/", ".") if matlab else name
                shapes[key] = tuple(reversed(obj.shape)) if matlab else tuple(obj.shape)

        f.visititems(visit)

        def read(key: str) -> np.ndarray:
            a = np.asarray(f[key.replace(".", "/") if matlab else key][()])
            return a.T if matlab else a  # MATLAB writes column-major: a 3xN is stored Nx3

        yield _Store(str(src), shapes, read)


def _load_mat(src: Path) -> dict[str, np.ndarray] | None:
    """The numeric variables of a v5 .mat file, or None for a v7.3 one (HDF5: read with h5py)."""
    import scipy.io as sio
    from scipy.io.matlab import MatReadWarning, matfile_version

    try:
        major, _ = matfile_version(str(src))
        if major == 2:
            return None
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Duplicate variable name", category=MatReadWarning)
            d = sio.loadmat(str(src), simplify_cells=True)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{src}: not a readable MATLAB .mat file ({first})") from None
    flat: dict[str, np.ndarray] = {}
    _flatten_mat(d, "", flat)
    return flat


@contextmanager
def _open_store(src: Path, fmt: str) -> Iterator[_Store]:
    flat = _load_mat(src) if fmt == "mat" else None
    if flat is None:
        with _hdf5_store(src, matlab=fmt == "mat") as store:
            yield store
    else:
        yield _Store(str(src), {k: tuple(np.shape(a)) for k, a in flat.items()}, flat.__getitem__)


def _shape(shape: tuple[int, ...]) -> str:
    return "x".join(str(s) for s in shape) or "a scalar"


def _samples(a: np.ndarray, n: int, k: int | None) -> np.ndarray | None:
    """(n, m) with the samples along axis 0, or None when no axis (of a k-wide matrix) is n long."""
    a = np.squeeze(a)
    if a.ndim == 1:
        return a[:, None] if a.shape[0] == n else None
    if a.ndim != 2:
        return None
    if a.shape[0] == n and (k is None or a.shape[1] == k):
        return a
    if a.shape[1] == n and (k is None or a.shape[0] == k):
        return a.T
    return None


@dataclass
class _Group:
    """The tables sharing one time variable: its times [s] and their columns."""

    time_ref: str
    t: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    rows: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.intp))  # in the merged frame


class _Frame:
    """Resolves a map's variable references into the columns of one DataFrame."""

    def __init__(self, store: _Store, map_name: str) -> None:
        self.store = store
        self.map_name = map_name
        self.groups: dict[tuple[str, float], _Group] = {}
        self.table_group: dict[str, _Group] = {}
        self.used: dict[str, _Group] = {}

    def where(self, table: str, key: str) -> str:
        return f"{self.map_name} [{table}] {key}"

    def group(self, ref: Any, factor: float, table: str, key: str) -> _Group:
        """The time group of variable ``ref`` read as ``factor`` seconds per unit (see `time_factor`)."""
        if not isinstance(ref, str):
            raise InputError(f"{self.where(table, key)} must name a time variable")
        name = self.store.key(ref)
        if name is None:
            raise self.store.missing(ref, self.where(table, key))
        g = self.groups.get((name, factor))
        if g is None:
            a = self.store.array(name)
            t = _samples(a, a.size, None)
            if t is None or t.shape[1] != 1:
                raise InputError(f"{self.store.path}: time variable {name!r} ({self.where(table, key)}) "
                                 f"is {_shape(a.shape)}, expected a vector")
            g = self.groups[(name, factor)] = _Group(name, t[:, 0] * factor)
        return g

    def column(self, ref: str, g: _Group, k: int | None, table: str, key: str) -> list[str]:
        """Register the column(s) of one reference; k = 3 or 4 for a whole matrix, None for a vector."""
        neg = ref.startswith("-")
        name = ref[1:] if neg else ref
        index: int | None = None
        var = self.store.key(name)
        m = _INDEXED.match(name)
        if var is None and m and k is None:
            var, index = self.store.key(m.group(1)), int(m.group(2))
        if var is None:
            raise self.store.missing(ref, self.where(table, key))
        a = self.store.array(var)
        n = g.t.size
        s = _samples(a, n, k)
        if s is None or (k is None and index is None and s.shape[1] != 1):
            raise self._shape_error(var, a.shape, n, g, k, index is not None, table, key)
        if index is not None and index >= s.shape[1]:
            raise InputError(f"{self.store.path}: {ref!r} ({self.where(table, key)}): {var!r} is "
                             f"{_shape(a.shape)}, which has no component {index} (0-based)")
        picks = range(s.shape[1]) if k is not None else [index or 0]
        names = []
        for i in picks:
            col = ("-" if neg else "") + var + ("" if k is None and index is None else f"[{i}]")
            owner = self.used.setdefault(col, g)
            if owner is not g:
                col = f"{col} @ {g.time_ref}"
            g.columns[col] = -s[:, i] if neg else s[:, i]
            names.append(col)
        return names

    def _shape_error(self, var: str, shape: tuple[int, ...], n: int, g: _Group, k: int | None,
                     indexed: bool, table: str, key: str) -> InputError:
        where = f"{self.store.path}: variable {var!r} ({self.where(table, key)})"
        dims = [d for d in shape if d != 1]
        if (k is None and not indexed and len(dims) == 1) or (k is not None and len(dims) == 2 and k in dims):
            m = dims[0] if k is None else (dims[1] if dims[0] == k else dims[0])
            return InputError(f"{where} has {m} samples but time variable {g.time_ref!r} has {n} "
                              f"(give [{table}] its own time = \"...\" if it is sampled separately)")
        if k:
            want = f"{k}xN or Nx{k}, N = {n} (the length of time variable {g.time_ref!r})"
        elif indexed:
            want = f"a 2-D variable with an axis of N = {n} samples (the length of time variable {g.time_ref!r})"
        else:
            want = (f"a vector of N = {n} samples (the length of time variable {g.time_ref!r}; "
                    f"name one row or column as '{var}[i]')")
        return InputError(f"{where} is {_shape(shape)}, expected {want}")

    def refs(self, value: Any, n: int, g: _Group, table: str, key: str) -> str | list[str]:
        if n == 1:
            if not isinstance(value, str):
                raise InputError(f"{self.where(table, key)} must name a variable")
            return self.column(value, g, None, table, key)[0]
        if isinstance(value, str):
            return self.column(value, g, n, table, key)
        if isinstance(value, list) and len(value) == n and all(isinstance(x, str) for x in value):
            return [self.column(x, g, None, table, key)[0] for x in value]
        raise InputError(f"{self.where(table, key)} must name one {n}xN (or Nx{n}) variable "
                         f"or list {n} vector variables")


def _tables(spec: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(table name as in the map, kind, its section) for every table that names variables."""
    for kind in _TABLE_KEYS:
        sec = spec.get(kind)
        if not isinstance(sec, dict):
            continue
        if kind in ("attitude", "aiding"):
            for name, sub in sec.items():
                if isinstance(sub, dict):
                    yield f"{kind}.{name}", kind, sub
        else:
            yield kind, kind, sec


def time_factor(sec: dict[str, Any], unit_key: str, default: Any, table: str, map_name: str) -> float:
    """Seconds per unit of a time variable: ``unit_key`` (s | ms | us | ns | ticks with
    ``period_s``) times ``scale`` (the [time] table's keys; a table's own ``time_unit``)."""
    unit = sec.get(unit_key, default)
    if not isinstance(unit, str) or unit not in (*TIME_UNITS, "ticks"):
        raise InputError(f"{map_name}: [{table}] {unit_key} = {unit!r}, expected one of "
                         f"{', '.join((*TIME_UNITS, 'ticks'))}")
    if unit == "ticks":
        period = sec.get("period_s")
        if isinstance(period, bool) or not isinstance(period, int | float) or not 0 < period < float("inf"):
            raise InputError(f"{map_name}: [{table}] unit = \"ticks\" needs period_s = a positive number "
                             f"of seconds per tick (got {period!r})")
        factor = float(period)
    else:
        factor = TIME_UNITS[unit]
    scale = sec.get("scale", 1.0) if table == "time" else 1.0
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0 < scale < float("inf"):
        raise InputError(f"{map_name}: [time] scale = {scale!r}, expected a positive number")
    return factor * float(scale)


def _rewrite(frame: _Frame, spec: dict[str, Any]) -> dict[str, Any]:
    """A copy of the map naming the frame's columns; [time] becomes the imu table's, in s."""
    out = copy.deepcopy(spec)
    tsec: dict[str, Any] = out.get("time", {})
    if not isinstance(tsec, dict):
        raise InputError(f"{frame.map_name}: [time] must be a table")
    if "week_column" in tsec:
        raise InputError(f"{frame.map_name}: [time] week_column is not supported in mat/hdf5 maps (store t as "
                         "seconds of a continuous time, or import the table as CSV)")
    default_ref, default_unit = tsec.get("column"), tsec.get("unit", "s")
    default_factor = time_factor(tsec, "unit", "s", "time", frame.map_name)
    for table, kind, sec in _tables(out):
        ref = sec.pop("time", None)
        unit = sec.pop("time_unit", default_unit)
        if ref is None:
            if default_ref is None:
                raise InputError(f"{frame.map_name}: [{table}] has no time variable (give [time] "
                                 f"column = \"...\" or time = \"...\" in [{table}])")
            g = frame.group(default_ref, default_factor, "time", "column")
        else:
            g = frame.group(ref, time_factor({"time_unit": unit}, "time_unit", "s", table, frame.map_name),
                            table, "time")
        frame.table_group[table] = g
        for key, n in _TABLE_KEYS[kind]:
            if key in sec:
                sec[key] = frame.refs(sec[key], n, g, table, key)
    imu = frame.table_group.get("imu")
    if imu is None:
        raise InputError(f"{frame.map_name}: no [imu] table (see the README's map format)")
    out["time"] = {"column": imu.time_ref, "unit": "s"}
    return out


def _merge(frame: _Frame, tcol: str) -> pd.DataFrame:
    """One frame of every group's columns: its own rows for one time base, the union of time
    stamps (NaN where a group has no sample) for several."""
    groups = list(frame.groups.values())
    if len(groups) == 1:
        return pd.DataFrame({tcol: groups[0].t, **groups[0].columns})
    for g in groups:
        bad = ~np.isfinite(g.t)
        step = np.diff(g.t) <= 0
        if bad.any() or step.any():
            i = int(np.argmax(bad)) if bad.any() else int(np.argmax(step)) + 1
            raise InputError(f"{frame.store.path}: time variable {g.time_ref!r} is not finite and strictly "
                             f"increasing at index {i} ({float(g.t[i]):.9g} s; needed to merge several time variables)")
    t_all = np.unique(np.concatenate([g.t for g in groups]))
    data: dict[str, np.ndarray] = {tcol: t_all}
    for g in groups:
        g.rows = np.searchsorted(t_all, g.t)
        for c, val in g.columns.items():
            col = np.full(t_all.size, np.nan)
            col[g.rows] = val
            data[c] = col
    return pd.DataFrame(data)


def _trim(run: Run, frame: _Frame, n_merged: int) -> Run:
    """Keep each attitude table and the scored mask at their own time stamps (after a merge)."""
    if len(frame.groups) == 1:
        return run
    attitude = {}
    for name, df in run.attitude.items():
        rows = frame.table_group[f"attitude.{name}"].rows
        # the tabular map drops a slower attitude stream's empty rows itself; trim only a full-length table
        attitude[name] = df.iloc[rows].reset_index(drop=True) if len(df) == n_merged else df
    scored = run.scored
    if scored is not None and len(scored) == n_merged:
        scored = scored.iloc[frame.table_group["scored"].rows].reset_index(drop=True)
    return replace(run, attitude=attitude, scored=scored)


def import_arrays(path: str | os.PathLike[str], map_path: str | os.PathLike[str], fmt: str) -> Run:
    """Import a MATLAB ``mat`` (v5 or v7.3) or ``hdf5`` file with a variable map (see the module docs)."""
    if fmt not in FORMATS:
        raise InputError(f"unknown array format {fmt!r} (expected {' or '.join(FORMATS)})")
    src = Path(path)
    spec = load_map(map_path)
    if not src.is_file():
        raise InputError(f"{src}: file not found")
    with _open_store(src, fmt) as store:
        frame = _Frame(store, str(map_path))
        new_spec = _rewrite(frame, spec)
    merged = _merge(frame, new_spec["time"]["column"])
    run = _trim(table_to_run(merged, new_spec, str(src), str(map_path), check_unit=False), frame, len(merged))
    source = dict(run.meta.get("source", {}), format=fmt)
    return replace(run, meta={**run.meta, "source": source})
