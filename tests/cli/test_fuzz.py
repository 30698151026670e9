"""Property-based hostile input (issue 15): hypothesis generates run folders' meta.json, import
maps, calibration files and parameter files; every command given them holds the contract:
exit 0 or 2, on 2 one error line (no traceback), and nothing outside the requested output changed.

Examples are bounded (CI time); ``derandomize`` keeps a CI run repeatable, and a failure prints
the example that broke the contract.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ahrsref.cli import main  # noqa: E402
from ahrsref.datasets.run import write_run  # noqa: E402
from ahrsref.datasets.simulate import simulate  # noqa: E402

FUZZ = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

#: Values a careless or hostile file holds: numbers at the edges, words, nulls, nesting.
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**20, max_value=10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 1e300, 2.7, -1.0]),
    st.text(max_size=12), st.sampled_from(["", "east", "NED", "FRD", "sensor", "\n", "ms", "knots"]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)

META_KEYS = ["schema", "name", "nav_frame", "body_frame", "nominal_speed_m_s", "sample_rate_hz", "magnetic",
             "location", "dvl", "date", "position_source", "gyro_sample_covers", "magnetometer_calibrated",
             "smoothed_heading", "source"]
SUB_KEYS = {"magnetic": ["declination_deg", "dip_deg", "field_uT"], "location": ["lat_deg", "lon_deg", "alt_m"],
            "dvl": ["rotation_wxyz", "lever_arm_m"]}


def _sub_objects() -> st.SearchStrategy:
    return st.sampled_from(sorted(SUB_KEYS)).flatmap(
        lambda k: st.tuples(st.just(k), st.dictionaries(st.sampled_from(SUB_KEYS[k]), values, max_size=3)))


meta_changes = st.lists(st.one_of(st.tuples(st.sampled_from(META_KEYS), values), _sub_objects()),
                        min_size=1, max_size=4)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory) -> Path:
    return write_run(simulate("fms", seed=1, duration_s=20.0).run, tmp_path_factory.mktemp("fuzz") / "R")


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _holds_contract(code: int, err: str) -> None:
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err, err
    if code == 2:
        errors = [line for line in err.strip().splitlines() if not line.startswith("warning:")]
        assert len(errors) == 1 and ": error: " in errors[0], err


def _fresh(base: Path, where: Path) -> Path:
    if where.exists():
        shutil.rmtree(where)
    shutil.copytree(base, where)
    return where


def _with_meta(run: Path, changes: list[tuple[str, object]]) -> Path:
    """``run`` with its meta.json keys set to ``changes`` (NaN and Infinity written as JSON's
    extensions, as a user's file may hold them)."""
    meta = json.loads((run / "meta.json").read_text())
    for key, val in changes:
        meta[key] = val
    (run / "meta.json").write_text(json.dumps(meta))
    return run


@FUZZ
@given(changes=meta_changes)
def test_meta_json_fuzz_info_and_replay(base_run: Path, tmp_path_factory, capsys, changes):
    run = _with_meta(_fresh(base_run, tmp_path_factory.getbasetemp() / "fuzz_meta" / "R"), changes)
    outside = run.parent / "outside.txt"
    outside.write_text("mine")
    tables = {k: v for k, v in _digest(run).items() if k != "meta.json" and not k.startswith("attitude/replay")}
    for argv in (["info", str(run)], ["--quiet", "replay", str(run)]):
        code = main(argv)
        _holds_contract(code, capsys.readouterr().err)
    after = _digest(run)
    assert {k: v for k, v in after.items() if k in tables} == tables  # only attitude/replay may be written
    assert outside.read_text() == "mine"


@settings(FUZZ, max_examples=12)
@given(changes=meta_changes)
def test_meta_json_fuzz_smooth(base_run: Path, tmp_path_factory, capsys, changes):
    run = _with_meta(_fresh(base_run, tmp_path_factory.getbasetemp() / "fuzz_smooth" / "R"), changes)
    code = main(["--quiet", "smooth", str(run)])
    _holds_contract(code, capsys.readouterr().err)
    if code == 2:
        assert not (run / "attitude" / "smoothed.parquet").exists()


def _toml_value(v) -> str | None:
    """``v`` as a TOML value, or None where TOML has no such value (null, nested nulls)."""
    if v is None:
        return None
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if np.isnan(v) else ("inf" if v > 0 else "-inf") if np.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        items = [_toml_value(x) for x in v]
        return None if any(i is None for i in items) else "[" + ", ".join(items) + "]"
    return None


SMOOTH_KEYS = ["window_s", "max_iterations", "keyframe_rate_hz", "gyro_noise_rad_s_rthz", "mag_states",
               "evidence_window_s", "sigma_keyframe_stride", "bias_interval_s", "no_such_key", "hard_iron_prior_ut"]


@settings(FUZZ, max_examples=25)
@given(entries=st.dictionaries(st.sampled_from(SMOOTH_KEYS), scalars, min_size=1, max_size=3))
def test_parameter_file_fuzz(base_run: Path, tmp_path_factory, capsys, entries):
    run = _fresh(base_run, tmp_path_factory.getbasetemp() / "fuzz_params" / "R")
    lines = [f"{k} = {t}" for k, v in entries.items() if (t := _toml_value(v)) is not None]
    params = run.parent / "P.toml"
    params.write_text("\n".join(lines) + "\n")
    before = _digest(run)
    code = main(["--quiet", "smooth", str(run), "--params", str(params)])
    _holds_contract(code, capsys.readouterr().err)
    after = _digest(run)
    changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
    assert changed <= {"attitude/smoothed.parquet", "meta.json"}, changed  # smooth's own outputs only


MAG_KEYS = ["hard_iron_uT", "soft_iron", "coverage", "hard_iron_ut"]


@settings(FUZZ, max_examples=30)
@given(mag=st.dictionaries(st.sampled_from(MAG_KEYS), values, max_size=3),
       bias=st.one_of(st.none(), values))
def test_calibration_file_fuzz(base_run: Path, tmp_path_factory, capsys, mag, bias):
    from ahrsref.calibration.model import load_calibration
    from ahrsref.errors import InputError

    path = tmp_path_factory.getbasetemp() / "fuzz_cal.json"
    cal = {"mag": mag} | ({} if bias is None else {"gyro_bias_rad_s": bias})
    path.write_text(json.dumps(cal))
    try:
        c = load_calibration(path)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    # what loads is plausible: finite, within a sensor's range
    if c.hard_iron_ut is not None:
        assert np.isfinite(c.hard_iron_ut).all() and np.abs(c.hard_iron_ut).max() <= 5000.0
    if c.gyro_bias_rad_s is not None:
        assert np.abs(c.gyro_bias_rad_s).max() <= 0.5


BASE_MAP = {"time": {"column": "t", "unit": "s"},
            "imu": {"gyro": ["gx", "gy", "gz"], "accel": ["ax", "ay", "az"], "gyro_unit": "rad/s"},
            "aiding.speed": {"column": "speed", "scale": 1.0}, "meta": {"name": "fuzz"}}
MAP_KEYS = [("time", "column"), ("time", "unit"), ("imu", "gyro"), ("imu", "gyro_unit"), ("imu", "accel_unit"),
            ("imu", "accel"), ("aiding.speed", "scale"), ("aiding.speed", "column"), ("meta", "nominal_speed_m_s"),
            ("meta", "name"), ("meta", "body_frame"), ("frames", "nav"), ("frames", "body")]


@settings(FUZZ, max_examples=30)
@given(edits=st.lists(st.tuples(st.sampled_from(MAP_KEYS), values), min_size=1, max_size=3))
def test_import_map_fuzz(tmp_path_factory, capsys, edits):
    root = tmp_path_factory.getbasetemp() / "fuzz_map"
    if root.exists():
        shutil.rmtree(root)
    root.mkdir()
    t = np.arange(0.0, 10.0, 0.01)
    pd.DataFrame({"t": t, "gx": 0.01, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81,
                  "speed": 1.0}).to_csv(root / "log.csv", index=False)
    tables = {k: dict(v) for k, v in BASE_MAP.items()}
    for (section, key), val in edits:
        tables.setdefault(section, {})[key] = val
    lines = []
    for name, entries in tables.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {t}" for k, v in entries.items() if (t := _toml_value(v)) is not None]
    (root / "map.toml").write_text("\n".join(lines) + "\n")
    code = main(["--quiet", "import", "csv", str(root / "log.csv"), "--map", str(root / "map.toml"),
                 "--out", str(root / "R")])
    _holds_contract(code, capsys.readouterr().err)
    assert sorted(p.name for p in root.iterdir()) == (["R", "log.csv", "map.toml"] if code == 0
                                                       else ["log.csv", "map.toml"])


#: Tables of a run and the columns an edit may touch.
TABLE_COLUMNS = {"imu.parquet": ["t", "gx", "gy", "gz", "ax", "ay", "az"], "mag.parquet": ["t", "mx", "my", "mz"],
                 "attitude/truth.parquet": ["t", "qw", "qx", "qy", "qz"], "aiding/speed.parquet": ["t", "speed_m_s"],
                 "aiding/dvl.parquet": ["t", "vx", "vy", "vz", "valid"]}
EDGE_VALUES = [np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0, 1e-300, -1.0, 1e9]
DTYPES = ["int64", "float32", "str", "bool", "datetime64[ns]", "datetime64[ms]", "category"]
ROWS = ["empty", "one", "two", "reverse", "duplicate", "shuffle", "head"]


def _table_edits() -> st.SearchStrategy:
    def for_table(name: str) -> st.SearchStrategy:
        col = st.sampled_from(TABLE_COLUMNS[name])
        edit = st.one_of(
            st.tuples(st.just("value"), col, st.sampled_from(EDGE_VALUES), st.floats(0.0, 1.0)),
            st.tuples(st.just("dtype"), col, st.sampled_from(DTYPES)),
            st.tuples(st.just("drop"), col),
            st.tuples(st.just("rename"), col),
            st.tuples(st.just("rows"), st.sampled_from(ROWS)),
            st.tuples(st.just("time"), st.sampled_from([1e3, 1e-3, 1e9, -1.0]), st.sampled_from([0.0, 90.0, -1e9])),
        )
        return st.tuples(st.just(name), edit)
    return st.sampled_from(sorted(TABLE_COLUMNS)).flatmap(for_table)


def _edit_table(df: pd.DataFrame, edit: tuple, rng: np.random.Generator) -> pd.DataFrame:
    kind = edit[0]
    if kind == "value":
        _, col, val, share = edit
        rows = rng.random(len(df)) < share
        df[col] = df[col].astype(float)
        df.loc[rows, col] = val
    elif kind == "dtype":
        _, col, dtype = edit
        if dtype.startswith("datetime64"):
            df[col] = pd.to_datetime(df[col].astype(float) * 1e9, unit="ns").astype(dtype)
        elif dtype == "int64":
            df[col] = np.nan_to_num(df[col].astype(float)).astype("int64")
        else:
            df[col] = df[col].astype(dtype)
    elif kind == "drop":
        df = df.drop(columns=[edit[1]])
    elif kind == "rename":
        df = df.rename(columns={edit[1]: edit[1].upper() + " "})
    elif kind == "rows":
        how = edit[1]
        picks = {"empty": df.iloc[:0], "one": df.iloc[:1], "two": df.iloc[:2], "reverse": df.iloc[::-1],
                 "duplicate": pd.concat([df, df.iloc[10:20]]), "shuffle": df.sample(frac=1.0, random_state=1),
                 "head": df.iloc[: len(df) // 10]}
        df = picks[how]
    elif kind == "time":
        _, scale, shift = edit
        df["t"] = df["t"].astype(float) * scale + shift
    return df


@settings(FUZZ, max_examples=30)
@given(edits=st.lists(_table_edits(), min_size=1, max_size=3), seed=st.integers(0, 3))
def test_table_fuzz_info_replay_score(base_run: Path, tmp_path_factory, capsys, edits, seed):
    """Run folders whose Parquet tables hold hostile contents: wrong dtypes (ints, strings,
    datetimes, categories), non-finite and absurd values, missing and renamed columns, empty,
    reversed, duplicated or shuffled rows, time in another unit or far away."""
    run = _fresh(base_run, tmp_path_factory.getbasetemp() / "fuzz_tables" / "R")
    rng = np.random.default_rng(seed)
    for name, edit in edits:
        path = run / name
        _edit_table(pd.read_parquet(path), edit, rng).to_parquet(path)
    outside = run.parent / "outside.txt"
    outside.write_text("mine")
    tables = _digest(run)
    for argv in (["info", str(run)], ["--quiet", "replay", str(run)],
                 ["--quiet", "score", str(run), "--estimate", "replay", "--reference", "truth",
                  "--out", str(run.parent / "S")]):
        code = main(argv)
        _holds_contract(code, capsys.readouterr().err)
        if argv[1] == "replay" and code != 0:
            break
    after = _digest(run)
    assert {k: v for k, v in after.items() if k in tables} == tables  # no table of the run was changed
    assert set(after) - set(tables) <= {"attitude/replay.parquet"}
    assert outside.read_text() == "mine"


@settings(FUZZ, max_examples=10)
@given(edits=st.lists(_table_edits(), min_size=1, max_size=2), seed=st.integers(0, 3))
def test_table_fuzz_smooth(base_run: Path, tmp_path_factory, capsys, edits, seed):
    run = _fresh(base_run, tmp_path_factory.getbasetemp() / "fuzz_tables_smooth" / "R")
    rng = np.random.default_rng(seed)
    for name, edit in edits:
        path = run / name
        _edit_table(pd.read_parquet(path), edit, rng).to_parquet(path)
    tables = _digest(run)
    code = main(["--quiet", "smooth", str(run)])
    _holds_contract(code, capsys.readouterr().err)
    after = _digest(run)
    assert {k: v for k, v in after.items() if k in tables and k != "meta.json"} == \
        {k: v for k, v in tables.items() if k != "meta.json"}
    if code == 2:
        assert not (run / "attitude" / "smoothed.parquet").exists() and after == tables
