"""A run folder read and written window by window: the same windows, checks and messages as
the whole-table path, across row groups and dropped rows; the piece writer all or nothing."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from ahrsref.datasets.run import read_attitude, read_run, write_run
from ahrsref.datasets.stream import attitude_writer, open_run
from ahrsref.errors import AhrsrefWarning, InputError


def _frames_equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.to_numpy(), b.to_numpy())


@pytest.fixture
def run_dir(sim, tmp_path):
    """A 60 s fms run whose imu and mag tables hold several small row groups and a few NaN rows."""
    run = sim("fms", 31, 60).run
    out = write_run(run, tmp_path / "run")
    for name, table in (("imu", run.imu), ("mag", run.mag)):
        df = table.copy()
        df.loc[[7, 2500, 2501, 4999], df.columns[1]] = np.nan  # 4 of 6000 rows: dropped with a warning
        df.to_parquet(out / f"{name}.parquet", index=False, row_group_size=777)
    return out


def test_windows_equal_the_whole_table_path(run_dir):
    with pytest.warns(AhrsrefWarning, match="dropped 4 row"):
        whole = read_run(run_dir)
    with pytest.warns(AhrsrefWarning, match="dropped 4 row"):
        source = open_run(run_dir)
    np.testing.assert_array_equal(source.t_s, whole.t_s)
    assert source.sample_rate_hz == whole.sample_rate_hz and source.duration_s == whole.duration_s
    n = whole.t_s.size
    rng = np.random.default_rng(4)
    spans = [(0, n), (0, 10), (n - 10, n), (770, 2 * 777 + 5)]
    spans += [tuple(sorted(rng.integers(0, n, 2))) for _ in range(6)]
    for i0, i1 in spans:
        if i1 - i0 < 2:
            continue
        got, want = source.window(i0, i1), whole.window(i0, i1)
        _frames_equal(got.imu, want.imu)
        _frames_equal(got.mag, want.mag)
        assert got.aiding.keys() == want.aiding.keys()
        for k in want.aiding:
            _frames_equal(got.aiding[k], want.aiding[k])


@pytest.mark.parametrize(("edit", "match"), [
    (lambda df: df.drop(columns="gy"), "missing column 'gy'"),
    (lambda df: df.assign(gx=np.degrees(df["gx"]) * 100.0), "look like deg/s"),
    (lambda df: df.assign(ax=df["ax"] / 9.80665, ay=df["ay"] / 9.80665, az=df["az"] / 9.80665), "look like g"),
    (lambda df: df.assign(t=df["t"].where(df.index != 3000, 1.0)), "goes backwards at row"),
    (lambda df: df.assign(gz=df["gz"].where(df.index % 50 != 0, np.nan)),
     r"have NaN or inf values \(first in column 'gz'\)"),
    (lambda df: df.iloc[:1], r"only 1 row\(s\)"),
    (lambda df: df.iloc[:0], "table is empty"),
])
def test_bad_imu_gives_the_same_line(sim, tmp_path, edit, match):
    run = sim("fms", 31, 60).run
    out = write_run(run, tmp_path / "run")
    edit(run.imu).to_parquet(out / "imu.parquet", index=False, row_group_size=1000)
    with pytest.raises(InputError, match=match) as whole:
        read_run(out)
    with pytest.raises(InputError, match=match) as streamed:
        open_run(out)
    assert str(streamed.value) == str(whole.value)


def test_damaged_parquet_is_one_line(sim, tmp_path):
    out = write_run(sim("fms", 31, 60).run, tmp_path / "run")
    data = (out / "imu.parquet").read_bytes()
    (out / "imu.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"imu.parquet: not a readable Parquet file"):
        open_run(out)


def _table(t0: float, n: int) -> pd.DataFrame:
    t = t0 + 0.01 * np.arange(n)
    half = 0.5 * t
    return pd.DataFrame({"t": t, "qw": np.cos(half), "qx": np.zeros(n), "qy": np.zeros(n), "qz": np.sin(half),
                         "sigma_roll": np.full(n, 0.01), "sigma_pitch": np.full(n, 0.01),
                         "sigma_yaw": np.full(n, 0.02)})


def test_pieces_read_back_as_one_table(sim, tmp_path):
    out = write_run(sim("fms", 31, 60).run, tmp_path / "run")
    nan_piece = _table(2.0, 3).assign(qw=np.nan, qx=np.nan, qy=np.nan, qz=np.nan, sigma_roll=np.nan,
                                      sigma_pitch=np.nan, sigma_yaw=np.nan)
    pieces = [_table(0.0, 100), _table(1.0, 1), nan_piece, _table(3.0, 50)]
    with attitude_writer(out, "streamed") as write:
        for p in pieces:
            write(p)
    _frames_equal(read_attitude(out, "streamed"), pd.concat(pieces, ignore_index=True))


def test_a_failed_write_leaves_the_old_table(sim, tmp_path):
    out = write_run(sim("fms", 31, 60).run, tmp_path / "run")
    with attitude_writer(out, "streamed") as write:
        write(_table(0.0, 10))
    before = (out / "attitude" / "streamed.parquet").read_bytes()
    with pytest.raises(InputError, match="goes backwards between pieces"), attitude_writer(out, "streamed") as write:
        write(_table(0.0, 10))
        write(_table(0.05, 10))
    with pytest.raises(RuntimeError, match="solver died"), attitude_writer(out, "streamed") as write:
        write(_table(0.0, 10))
        raise RuntimeError("solver died")
    assert (out / "attitude" / "streamed.parquet").read_bytes() == before
    assert sorted(p.name for p in (out / "attitude").iterdir()) == sorted(["streamed.parquet", "truth.parquet"])
    with pytest.raises(InputError, match="no finite quaternion"), attitude_writer(out, "empty") as write:
        write(_table(0.0, 10).assign(qw=np.nan))
    assert not (out / "attitude" / "empty.parquet").exists()
    shutil.rmtree(out)


def test_other_column_types_read_as_the_whole_table_does(sim, tmp_path):
    """float32 and integer columns (another writer's) convert as read_run converts them."""
    run = sim("fms", 31, 60).run
    out = write_run(run, tmp_path / "run")
    imu = run.imu.astype({"gx": np.float32, "gy": np.float32, "gz": np.float32})
    imu["ax"] = np.round(imu["ax"] * 1000).astype(np.int64) / 1000.0  # still float64 ...
    imu = imu.astype({"az": np.float32})
    imu.to_parquet(out / "imu.parquet", index=False, row_group_size=1000)
    whole, source = read_run(out), open_run(out)
    n = whole.t_s.size
    for i0, i1 in ((0, n), (1500, 2600)):
        _frames_equal(source.window(i0, i1).imu, whole.window(i0, i1).imu)
