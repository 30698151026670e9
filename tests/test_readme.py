"""The README's worked import example imports as the README says."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ahrsref.cli import main
from ahrsref.datasets.run import read_run

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_first_lines_are_the_setup_commands():
    text = README.read_text()
    first_block = re.search(r"```\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert first_block == ["pip install .", "ahrsref demo --out ahrsref-demo"]
    ci = (README.parent / ".ci" / "run").read_text()
    test_cmd = re.search(r"Tests: `(.*?)`", text).group(1)
    assert test_cmd == 'pip install ".[dev]" && pytest'
    assert 'pip install --quiet ".[dev]"' in ci and "\npytest\n" in ci


def test_readme_csv_example_imports(tmp_path: Path):
    text = README.read_text()
    section = text[text.index("## CSV and Parquet import maps"):]
    csv = re.search(r"```\n(time_ms,.*?)```", section, re.S).group(1)
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "log.csv").write_text(csv)
    (tmp_path / "map.toml").write_text(toml)
    assert main(["import", "csv", str(tmp_path / "log.csv"), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "run")]) == 0
    run = read_run(tmp_path / "run")
    np.testing.assert_allclose(run.t_s, [0.0, 0.01, 0.02])
    # FLU -> FRD: y and z change sign; deg/s -> rad/s; g -> m/s^2; mG -> uT
    np.testing.assert_allclose(run.omega_b_rad_s[0], np.radians([0.12, 0.03, -0.20]))
    np.testing.assert_allclose(run.f_b_m_s2[0], 9.80665 * np.array([0.0012, 0.0004, -1.0003]))
    np.testing.assert_allclose(run.mag.iloc[0][["mx", "my", "mz"]], [21.01, -4.43, 43.12])
    assert len(run.aiding["speed"]) == 2
    np.testing.assert_allclose(run.aiding["speed"].speed_m_s, np.array([15.9, 16.0]) * 0.5144444444444445)
    assert run.meta["name"] == "sea trial 3" and run.meta["body_frame"] == "FRD"
    # a level-ish FLU body facing north in ENU (yaw 90 deg about up) faces north in NED too
    q = run.attitude["reference"].iloc[0][["qw", "qx", "qy", "qz"]].to_numpy(dtype=float)
    from ahrsref.geometry import quat_rotate

    nose = quat_rotate(q, [1.0, 0.0, 0.0])
    assert nose[0] > 0.99


def test_readme_parameter_tables_are_the_declarations():
    """Each README parameter table is `param_table` of its dataclass (rewrite: python tests/readme_params.py)."""
    import runpy

    script = runpy.run_path(str(Path(__file__).with_name("readme_params.py")))
    text = README.read_text()
    assert script["render"](text) == text, "README parameter tables are stale: run python tests/readme_params.py"
    for name in script["BLOCKS"]:
        assert f"<!-- params:{name} -->" in text
