"""The Rasteiro .mat converter (benchmarks/rasteiro_io.py) on real files: a valid run, the
robot's tool z axis up at the initial rest, gravity where the module docs say it is."""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import numpy as np
import pytest

from ahrsref.datasets.run import read_run, write_run
from ahrsref.geometry import quat_to_matrix

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("AHRSREF_SHARED", REPO.parent / "shared"))
DATA = SHARED / "data" / "rasteiro"
G = 9.80665


def _converter():
    spec = importlib.util.spec_from_file_location("rasteiro_io", REPO / "benchmarks" / "rasteiro_io.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rio():
    if not (DATA / "eV50p").is_dir():
        pytest.skip(f"Rasteiro data not found at {DATA}")
    return _converter()


@pytest.mark.parametrize(("unit", "up_sign"), [("MPU9150", 1.0), ("MPU6050RM3100", 1.0), ("SENTRAL", -1.0)])
def test_converted_run_is_valid_with_gravity_and_reference_at_rest(rio, tmp_path, unit, up_sign):
    run = rio.load_run(rio.run_path(DATA, 1, unit))
    back = read_run(write_run(run, tmp_path / "run"))  # the on-disk contract holds
    assert back.imu.shape == run.imu.shape and np.isfinite(back.imu.to_numpy()).all()
    assert (back.mag is None) == (unit == "SENTRAL")
    assert np.all(np.diff(back.t_s) > 0)
    assert 95.0 < back.sample_rate_hz < 110.0 if unit != "MPU6050RM3100" else 80.0 < back.sample_rate_hz < 95.0
    # at the initial rest the robot's tool z axis points up in NED within 2 deg
    ref = back.attitude["reference"]
    q0 = ref[["qw", "qx", "qy", "qz"]].to_numpy()[:3]
    z_down = quat_to_matrix(q0)[:, 2, 2]
    assert np.all(z_down < -math.cos(math.radians(2.0)))
    # the specific force at rest is 1 g along the sensor's +z (raw units) or -z (SENTRAL), within 3 deg
    f = back.f_b_m_s2[:50].mean(axis=0)
    assert abs(np.linalg.norm(f) - G) < 0.05 * G
    assert up_sign * f[2] / np.linalg.norm(f) > math.cos(math.radians(3.0))


def test_field_in_micro_tesla(rio):
    """MPU9150 mG -> uT: the field's norm is Earth-like (tens of uT), not hundreds."""
    run = rio.load_run(rio.run_path(DATA, 1, "MPU9150"))
    norm = np.linalg.norm(run.mag[["mx", "my", "mz"]].to_numpy(), axis=1)
    assert 10.0 < float(np.median(norm)) < 60.0
