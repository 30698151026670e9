"""Rasteiro IMU_dataset .mat files (150 mm/s runs) -> `ahrsref.datasets.run.Run`.

A benchmark-side converter (a real reader comes with the readers issue); the
data facts are in ../shared/data/rasteiro/SOURCE.md. One file
``eV50p/Sequencia<N>/<UNIT>.mat`` is one robot run with its own reference.

Units and axes (body frame = the gyro's axes, ``meta.body_frame = "sensor"``):

* gyro ``SENSgyro`` [deg/s] -> rad/s, axes as they are;
* accelerometer ``SENSacc`` [g] -> specific force [m/s^2] (x 9.80665). The raw
  units (MPU9150, MPU6050/6500 + RM3100) read +1 g on their z axis at the
  initial rest: the specific force as it is, z up (a FLU-like sensor frame:
  level at rest it reads (0, 0, +9.81)). SENTRAL's ``SENSacc`` is minus the
  specific force (it too reads +1 g on z at rest): negated here, so its z axis
  is down (FRD-like at rest, (0, 0, -9.81));
* field ``SENSmag`` -> uT in the gyro's axes (TestScript.m): MPU9150 [mG]
  (x 0.1) with x and y swapped and z negated; RM3100 units [uT]
  (x, y, z) -> (-y, -x, -z). SENTRAL's field is all zero: no ``mag``.

Time: the wireless units deliver a backlog in bursts during the first seconds,
so ``MATLABtime`` (the PC's arrival time) compresses the start. The sensor
clock is rebuilt as uniform, t_i = t_end - (N - 1 - i) * cycle, anchored at
the last sample's arrival time; ``cycle`` is the steady-state arrival period
(a least-squares slope of ``MATLABtime`` over the second half of the run:
0.4-0.8 % longer than the sensor's own ``SENScycle_time``, which over a
30 s run would be a 0.1-0.2 s drift, 10-25 deg at the robot's 120 deg/s).
``clock="cycle"`` uses the median ``SENScycle_time`` instead, ``clock="matlab"``
the arrival times as they are (both for comparison).

Reference (``attitude/reference``): the robot's native samples, the columns of
``table`` (rows: time, token, quaternion w x y z, position) at
``TokenPosition``, timed by ``ABBtime[token - 1]`` (the interpolated
full-rate ``ABBquaternion`` glitches across the robot's w >= 0 sign flips).
The conjugated ABB quaternion rotates tool -> base; the base z axis is up
(ENU-like, arbitrary heading), so q_ned_tool = q_ned_enu * conj(q_abb). Its
body is the robot's tool frame, not the sensor's: a constant mounting and a
heading offset remain for the scorer to fit.

Corrupt samples (a non-finite value, or beyond |gyro| 5000 deg/s, |acc| 50 g,
|field| 1e4 uT in any stream, or an all-zero accelerometer row: the first read
of most files is all zero) are linearly interpolated over in every stream.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run
from ahrsref.errors import InputError
from ahrsref.geometry import attitude_enu_to_ned, quat_conjugate, quat_normalize

G_M_S2 = 9.80665
RAW_UNITS = ("MPU9150", "MPU6050RM3100", "MPU6500RM3100", "SENTRAL")
PATHS = (1, 2, 3, 4)
#: default data folder: ../shared/data/rasteiro from the repository root
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rasteiro"
_LIMITS = {"gyro": 5000.0, "acc": 50.0, "mag": 1e4}


def run_path(data: Path, seq: int, unit: str) -> Path:
    return Path(data) / "eV50p" / f"Sequencia{seq}" / f"{unit}.mat"


def iter_runs(data: Path) -> Iterator[tuple[int, str, Run]]:
    """(path, unit, run) for every raw-unit file present under ``data``, in path order."""
    for seq in PATHS:
        for unit in RAW_UNITS:
            src = run_path(data, seq, unit)
            if src.is_file():
                yield seq, unit, load_run(src)


def _bad_rows(streams: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) samples to repair: a non-finite or absurd value in any stream, or an accelerometer
    row of exact zeros (the first read of most files is all zero)."""
    bad = np.zeros(next(iter(streams.values())).shape[0], dtype=bool)
    for name, x in streams.items():
        bad |= (~np.isfinite(x) | (np.abs(x) > _LIMITS[name])).any(axis=1)
    bad |= (streams["acc"] == 0).all(axis=1)
    if bad.all():
        raise InputError("no valid sample")
    return bad


def _repair(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """(N, 3) with the ``bad`` rows linearly interpolated over (by index; the ends held)."""
    x = np.array(x, dtype=np.float64)
    if bad.any():
        i = np.arange(x.shape[0])
        for c in range(3):
            x[bad, c] = np.interp(i[bad], i[~bad], x[~bad, c])
    return x


def _arrival_times(d: dict[str, Any], n: int) -> np.ndarray:
    """``MATLABtime`` (N,) [s] with corrupt entries (non-finite, or off their neighbours' median by
    over 0.5 s: a lost packet is stored as 0) interpolated over by index."""
    mt = np.asarray(d["MATLABtime"], dtype=np.float64).ravel()[:n].copy()
    i = np.arange(n)
    pad = np.pad(mt, 5, mode="edge")
    med = np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, 11), axis=1)
    bad = ~np.isfinite(mt) | (np.abs(mt - med) > 0.5)
    mt[bad] = np.interp(i[bad], i[~bad], mt[~bad])
    return mt


def _clock(d: dict[str, Any], n: int, clock: str) -> tuple[np.ndarray, float]:
    """Sensor time stamps (N,) [s] and the sample period used [s]."""
    mt = _arrival_times(d, n)
    if clock == "matlab":
        return mt, float(np.median(np.diff(mt)))
    if clock == "cycle":
        cycle = float(np.nanmedian(np.asarray(d["SENScycle_time"], dtype=np.float64).ravel()[:n]))
    elif clock == "fitted":
        half = np.arange(n // 2, n)
        cycle = float(np.polyfit(half, mt[half], 1)[0])
    else:
        raise ValueError(f"clock {clock!r}: expected fitted, cycle or matlab")
    return mt[-1] - (n - 1 - np.arange(n)) * cycle, cycle


def _reference(d: dict[str, Any]) -> pd.DataFrame:
    """The robot's native samples as body(tool) -> NED quaternions."""
    table = np.asarray(d["table"], dtype=np.float64)
    cols = np.asarray(d["TokenPosition"]).ravel().astype(int) - 1
    abb_t = np.asarray(d["ABBtime"], dtype=np.float64).ravel()
    cols = cols[(cols >= 0) & (cols < table.shape[1])]
    token = table[1, cols].astype(int)
    keep = (token >= 1) & (token <= abb_t.size)
    cols, token = cols[keep], token[keep]
    t = abb_t[token - 1]
    q_abb = table[2:6, cols].T
    ok = np.isfinite(q_abb).all(axis=1) & np.isfinite(t) & (np.abs(np.linalg.norm(q_abb, axis=1) - 1) < 0.01)
    t, q_abb = t[ok], q_abb[ok]
    order = np.argsort(t, kind="stable")
    t, q_abb = t[order], q_abb[order]
    uniq = np.concatenate([[True], np.diff(t) > 0])
    t, q_abb = t[uniq], q_abb[uniq]
    q = attitude_enu_to_ned(quat_conjugate(quat_normalize(q_abb)))
    # one hemisphere along the track (the robot keeps w >= 0, which flips the sign)
    flip = np.concatenate([[False], np.sum(q[1:] * q[:-1], axis=1) < 0])
    q = np.where((np.cumsum(flip) % 2 == 1)[:, None], -q, q)
    return pd.DataFrame({"t": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]})


def _field_uT(unit: str, m: np.ndarray) -> np.ndarray | None:
    if unit == "MPU9150":
        return 0.1 * np.column_stack([m[:, 1], m[:, 0], -m[:, 2]])
    if unit in ("MPU6050RM3100", "MPU6500RM3100"):
        return np.column_stack([-m[:, 1], -m[:, 0], -m[:, 2]])
    return None


def load_run(path: str | Path, clock: str = "fitted",
             gyro_sample_covers: str = "previous_interval") -> Run:
    """Read one Rasteiro .mat run of a raw unit into a validated `Run` (see the module docs)."""
    import scipy.io as sio

    src = Path(path)
    unit = src.stem
    if unit not in RAW_UNITS:
        raise InputError(f"{src}: unit {unit!r} has no raw sensors, expected one of {', '.join(RAW_UNITS)}")
    if not src.is_file():
        raise InputError(f"{src}: file not found")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the files hold a duplicate variable named "None"
        d = sio.loadmat(src)
    n = int(np.asarray(d["MATLABtime"]).size)
    raw = {"gyro": np.asarray(d["SENSgyro"], dtype=np.float64)[:, :n].T,
           "acc": np.asarray(d["SENSacc"], dtype=np.float64)[:, :n].T}
    if unit != "SENTRAL":
        raw["mag"] = np.asarray(d["SENSmag"], dtype=np.float64)[:, :n].T
    try:
        bad = _bad_rows(raw)
    except InputError as exc:
        raise InputError(f"{src}: {exc}") from None
    omega = np.radians(_repair(raw["gyro"], bad))
    acc = _repair(raw["acc"], bad)
    f_b = G_M_S2 * (-acc if unit == "SENTRAL" else acc)
    t, cycle = _clock(d, n, clock)
    imu = pd.DataFrame({"t": t, "gx": omega[:, 0], "gy": omega[:, 1], "gz": omega[:, 2],
                        "ax": f_b[:, 0], "ay": f_b[:, 1], "az": f_b[:, 2]})
    mag_df = None
    if "mag" in raw:
        m = _field_uT(unit, _repair(raw["mag"], bad))
        assert m is not None
        mag_df = pd.DataFrame({"t": t, "mx": m[:, 0], "my": m[:, 1], "mz": m[:, 2]})
    seq = src.parent.name.replace("Sequencia", "")
    meta: dict[str, Any] = {
        "schema": 1, "name": f"rasteiro_p{seq}_{unit}", "nav_frame": "NED", "body_frame": "sensor",
        "sample_rate_hz": 1.0 / cycle, "gyro_sample_covers": gyro_sample_covers,
        "magnetometer_calibrated": False,
        "source": {"format": "rasteiro-mat", "file": f"{src.parent.name}/{src.name}", "clock": clock,
                   "cycle_s": cycle, "repaired_samples": int(bad.sum())},
    }
    run = Run(imu=imu, meta=meta, mag=mag_df, attitude={"reference": _reference(d)})
    return run.validated(str(src))
