"""A run folder read and written window by window: memory bounded by a window, not by the log.

`open_run(run_dir)` checks meta.json and every table the estimators read
exactly as `ahrsref.datasets.run.read_run` does (the same checks, messages
and warnings: `ahrsref.datasets.validate`), but imu.parquet and mag.parquet
are scanned in record batches and only their time stamps are kept (8 bytes a
sample, plus, while scanning, the norms the unit checks take). Their
samples are read again when a window asks for them: `RunSource.slice(i0,
i1)` returns the same `Run` as ``read_run(...).slice(i0, i1)``, and
`RunSource.window` the same as `Run.window`. The aiding streams (at most a
few Hz, or a few columns) are read whole; attitude tables and the scored
mask are not read (estimators never read them).

`attitude_writer(run_dir, name)` writes ``RUN/attitude/NAME.parquet`` piece
by piece (one Parquet row group a piece), all or nothing: each piece is
checked as `validate_attitude` checks a table, the time stamps must increase
across pieces, and the file is moved into place only when the block ends
without an error.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.atomic import atomic_file
from ahrsref.datasets import validate as v
from ahrsref.datasets.run import (
    Run,
    check_clocks,
    check_name,
    dictionary_columns,
    imu_table,
    margin_rows,
    parquet_error,
    read_aiding,
    read_meta,
)
from ahrsref.errors import InputError

#: Rows decoded at a time while scanning or reading a window.
BATCH_ROWS = 65536


@dataclass(frozen=True)
class SensorFile:
    """A checked imu or mag table on disk, read by rows.

    Attributes:
        path: the Parquet file. columns: its contract columns, in order.
        t_s: (N,) time stamps of the rows kept (those without NaN or inf) [s].
        rows: (N,) the file row of each kept row, or None when every row is kept.
        group_starts: (G + 1,) first file row of each row group, then the row count.
    """

    path: Path
    columns: tuple[str, ...]
    t_s: np.ndarray
    rows: np.ndarray | None
    group_starts: np.ndarray

    def read(self, i0: int, i1: int) -> pd.DataFrame:
        """Kept rows [i0, i1) as the validated table would hold them (float64, contract order);
        bounds past the end are clipped, as ``DataFrame.iloc`` clips them."""
        i1 = min(i1, self.t_s.size)
        i0 = min(i0, i1)
        if i1 - i0 <= 0:
            return pd.DataFrame({c: np.zeros(0) for c in self.columns})
        r0 = i0 if self.rows is None else int(self.rows[i0])
        r1 = i1 if self.rows is None else int(self.rows[i1 - 1]) + 1
        g0 = int(np.searchsorted(self.group_starts, r0, side="right")) - 1
        g1 = int(np.searchsorted(self.group_starts, r1, side="left"))
        pieces, pos = [], int(self.group_starts[g0])
        for batch in _parquet(self.path).iter_batches(batch_size=BATCH_ROWS, row_groups=list(range(g0, g1)),
                                                      columns=list(self.columns)):
            b0, b1 = pos, pos + batch.num_rows
            pos = b1
            if b1 <= r0:
                continue
            lo, hi = max(r0, b0), min(r1, b1)
            pieces.append(_values(batch.slice(lo - b0, hi - lo), self.columns))
            if b1 >= r1:
                break
        values = np.concatenate(pieces)
        if self.rows is not None:
            values = values[self.rows[i0:i1] - r0]
        return pd.DataFrame(values, columns=list(self.columns))


def _values(batch: Any, columns: tuple[str, ...]) -> np.ndarray:
    """(rows, columns) float64 of a record batch: straight from Arrow when every column is a
    float64 without nulls (the tables a run folder is written with), else through pandas as
    ``read_run`` converts them (integers, nulls as NaN)."""
    import pyarrow as pa

    arrays = [batch.column(c) for c in columns]
    if all(a.type == pa.float64() and a.null_count == 0 for a in arrays):
        return np.column_stack([a.to_numpy() for a in arrays]) if len(arrays[0]) else np.zeros((0, len(columns)))
    out: np.ndarray = batch.to_pandas()[list(columns)].to_numpy(dtype=np.float64)
    return out


def _parquet(path: Path) -> Any:
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(path)
    except Exception as exc:  # pyarrow raises several types for damaged files
        raise parquet_error(path, exc) from None


def _norms(values: np.ndarray, kind: str) -> list[np.ndarray]:
    if kind == "imu":
        return [np.linalg.norm(values[:, 1:4], axis=1), np.linalg.norm(values[:, 4:7], axis=1)]
    return [np.linalg.norm(values[:, 1:4], axis=1)]


def scan_sensor(path: Path, kind: str) -> SensorFile:
    """Check ``path`` (an ``imu`` or ``mag`` table) batch by batch as `validate_imu` / `validate_mag` do."""
    columns = v.IMU_COLUMNS if kind == "imu" else v.MAG_COLUMNS
    source = str(path)
    pf = _parquet(path)
    try:
        head = next(pf.iter_batches(batch_size=16), None) if pf.metadata.num_rows else None
        v.require_columns((head if head is not None else pf.schema_arrow.empty_table()).to_pandas(), columns, source)
        t_parts, bad_parts, norm_parts = [], [], []
        col_bad = np.zeros(len(columns), dtype=bool)
        for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=list(columns)):
            values = _values(batch, columns)
            finite = np.isfinite(values)
            bad = ~finite.all(axis=1)
            col_bad |= (~finite[bad]).any(axis=0)
            good = values[~bad]
            t_parts.append(good[:, 0])
            bad_parts.append(bad)
            norm_parts.append(_norms(good, kind))
    except InputError:
        raise
    except Exception as exc:  # a damaged page shows only when it is decoded
        raise parquet_error(path, exc) from None
    bad_all = np.concatenate(bad_parts) if bad_parts else np.zeros(0, dtype=bool)
    n_bad = int(bad_all.sum())
    if n_bad:
        v.nan_rows_verdict(n_bad, bad_all.size, columns[int(np.argmax(col_bad))], source)
    t = np.concatenate(t_parts) if t_parts else np.zeros(0)
    v.check_sensor_rate(t, kind, source)
    v.check_time_values(t, source)
    norms = [np.concatenate([p[i] for p in norm_parts]) for i in range(len(norm_parts[0]))]
    if kind == "imu":
        v.check_imu_unit_values(norms[0], norms[1], source)
    else:
        v.check_mag_unit_values(norms[0], source)
    meta = pf.metadata
    starts = np.cumsum([0] + [meta.row_group(g).num_rows for g in range(meta.num_row_groups)])
    return SensorFile(path=path, columns=columns, t_s=t, rows=np.flatnonzero(~bad_all) if n_bad else None,
                      group_starts=starts)


@dataclass(frozen=True)
class RunSource:
    """A run folder whose imu and mag samples stay on disk until a window reads them.

    Attributes:
        meta: the checked meta.json content. imu, mag: the scanned tables (mag None: no magnetometer).
        aiding: name -> checked aiding table (read whole).
    """

    meta: dict[str, Any]
    imu: SensorFile
    mag: SensorFile | None
    aiding: dict[str, pd.DataFrame]

    @property
    def name(self) -> str:
        return str(self.meta.get("name", "run"))

    @property
    def t_s(self) -> np.ndarray:
        """IMU time stamps (N,) [s]."""
        return self.imu.t_s

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def sample_rate_hz(self) -> float:
        """Median IMU sample rate [Hz]."""
        return float(1.0 / np.median(np.diff(self.t_s)))

    @property
    def has_mag(self) -> bool:
        """Whether the run has a magnetometer table."""
        return self.mag is not None

    def slice(self, i0: int, i1: int) -> Run:
        """IMU rows [i0, i1) with the field and aiding margins of `Run.slice`."""
        t = self.t_s
        lo, hi = t[i0], t[i1 - 1]
        mag = None
        if self.mag is not None:
            mag = self.mag.read(*margin_rows(self.mag.t_s, lo, hi))
        aiding = {}
        for k, df in self.aiding.items():
            a, b = margin_rows(df["t"].to_numpy(), lo, hi)
            aiding[k] = df.iloc[a:b].reset_index(drop=True)
        return Run(imu=self.imu.read(i0, i1), meta=self.meta, mag=mag, aiding=aiding)

    def window(self, i0: int, i1: int) -> Run:
        """As `Run.window`: the whole run (aiding untrimmed) when [i0, i1) is all of it."""
        if (i0, i1) != (0, self.t_s.size):
            return self.slice(i0, i1)
        mag = None if self.mag is None else self.mag.read(0, self.mag.t_s.size)
        return Run(imu=self.imu.read(0, i1), meta=self.meta, mag=mag, aiding=dict(self.aiding))


def open_run(run_dir: str | os.PathLike[str]) -> RunSource:
    """Check a run folder as `read_run` does, keeping imu and mag on disk (see the module docs).
    Attitude tables and the scored mask are not read here; a command that reads one reads the run."""
    root = Path(run_dir)
    meta = read_meta(root)
    imu = scan_sensor(imu_table(root), "imu")
    mag_path = root / "mag.parquet"
    mag = scan_sensor(mag_path, "mag") if mag_path.is_file() else None
    aiding = read_aiding(root)
    check_clocks(root, imu.t_s, None if mag is None else pd.DataFrame({"t": mag.t_s}), aiding=aiding)
    return RunSource(meta=meta, imu=imu, mag=mag, aiding=aiding)


class _PieceWriter:
    """Appends checked pieces to one Parquet file (see `attitude_writer`)."""

    def __init__(self, path: Path, source: str) -> None:
        self.path, self.source = path, source
        self.writer: Any = None
        self.rows, self.finite = 0, False
        self.last_t = -np.inf

    def write(self, df: pd.DataFrame) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if len(df) == 0:
            return
        df = v.validate_attitude(df, self.source, chunk=True)
        t = df["t"].to_numpy()
        if t[0] <= self.last_t:
            raise InputError(f"{self.source}: column 't' goes backwards between pieces ({self.last_t:.6f} -> "
                             f"{t[0]:.6f} s; expected strictly increasing)")
        table = pa.Table.from_pandas(df.reset_index(drop=True), preserve_index=False)
        if self.writer is None:
            self.writer = pq.ParquetWriter(self.path, table.schema,
                                           use_dictionary=dictionary_columns(df.columns, df.dtypes))
        self.writer.write_table(table)
        self.rows += len(df)
        self.finite = self.finite or bool(np.isfinite(df[list(v.QUAT_COLUMNS)].to_numpy()).all(axis=1).any())
        self.last_t = float(t[-1])

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def finish(self) -> None:
        self.close()
        if self.rows < 2:
            raise InputError(f"{self.source}: only {self.rows} row(s) (expected at least 2)")
        if not self.finite:
            raise InputError(f"{self.source}: no finite quaternion (columns qw, qx, qy, qz are all NaN)")


@contextmanager
def attitude_writer(run_dir: str | os.PathLike[str], name: str) -> Iterator[Callable[[pd.DataFrame], None]]:
    """Yield ``write(piece)``; ``RUN/attitude/NAME.parquet`` is replaced when the block succeeds."""
    folder = Path(run_dir) / "attitude"
    folder.mkdir(exist_ok=True)
    path = folder / f"{check_name(name, 'attitude')}.parquet"
    with atomic_file(path) as tmp:  # 0644, as the run's other tables
        pieces = _PieceWriter(tmp, f"attitude table {name!r}")
        try:
            yield pieces.write
            pieces.finish()
        finally:
            pieces.close()
