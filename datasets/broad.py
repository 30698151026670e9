"""Import a BROAD trial (Laidig et al., Data 6(7):72, 2021) into a `Run`.

The HDF5 layout (../shared/data/broad/SOURCE.md): ``imu_gyr`` [rad/s],
``imu_acc`` [m/s^2] (specific force: about +9.81 on the up axis at rest),
``imu_mag`` [uT], all in the sensor's axes; ``opt_quat`` (w, x, y, z) rotating
sensor -> ENU (y = magnetic north), NaN where the optical system lost the body;
``movement`` (bool), the samples that count; attribute ``sampling_rate`` [Hz].

At the boundary the reference is converted to sensor -> NED
(``q_ned_s = q_ned_enu * q_enu_s``); the body frame stays the sensor's axes
(``meta.body_frame = "sensor"``), so the IMU columns are copied as they are.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run
from ahrsref.datasets.validate import QUAT_NORM_TOLERANCE
from ahrsref.errors import InputError
from ahrsref.geometry import attitude_enu_to_ned

_DATASETS = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement")


def _check_arrays(arrays: dict[str, np.ndarray], fs: float, src: Path) -> None:
    """The trial's datasets: shapes, the rate, a 0/1 movement mask and unit quaternions, checked
    before any conversion (which would normalise a scaled opt_quat)."""
    n = len(arrays["imu_gyr"])
    for k, a in arrays.items():
        want = (n,) if k == "movement" else (n, 4 if k == "opt_quat" else 3)
        if a.shape != want:
            raise InputError(f"{src}: dataset {k!r} has shape {a.shape}, expected {want}")
    if not np.isfinite(fs) or fs <= 0:
        raise InputError(f"{src}: sampling_rate {fs!r}, expected a positive rate in Hz")
    mv = arrays["movement"]
    if mv.dtype.kind not in "biuf" or not np.isin(mv.astype(np.float64), (0.0, 1.0)).all():
        raise InputError(f"{src}: dataset 'movement' holds {mv.dtype} values other than 0/1 (expected booleans)")
    norm = np.linalg.norm(arrays["opt_quat"].astype(np.float64), axis=1)
    off = np.isfinite(norm) & (np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if off.any():
        i = int(np.argmax(off))
        raise InputError(f"{src}: dataset 'opt_quat' row {i} has norm {norm[i]:.6g} (expected unit quaternions, "
                         f"within {QUAT_NORM_TOLERANCE:g}; NaN rows mark a lost reference)")


def import_broad(path: str | os.PathLike[str]) -> Run:
    """Read one BROAD ``.hdf5`` trial; the result is validated."""
    import h5py

    src = Path(path)
    if not src.is_file():
        raise InputError(f"{src}: file not found")
    try:
        f = h5py.File(src, "r")
    except OSError as exc:
        raise InputError(f"{src}: not a readable HDF5 file ({exc})") from None
    with f:
        missing = [k for k in _DATASETS if k not in f]
        if missing:
            raise InputError(
                f"{src}: no dataset {missing[0]!r} (a BROAD trial has {', '.join(_DATASETS)})"
            )
        if "sampling_rate" not in f.attrs:
            raise InputError(f"{src}: no attribute 'sampling_rate' (expected Hz)")
        try:
            fs = float(np.asarray(f.attrs["sampling_rate"]))
            arrays = {k: np.asarray(f[k][()]) for k in _DATASETS}
        except (OSError, ValueError, TypeError) as exc:
            raise InputError(f"{src}: damaged or truncated dataset ({exc})") from None
        info = f.attrs.get("info", "")
        info = info.decode() if isinstance(info, bytes) else str(info)
    n = len(arrays["imu_gyr"])
    _check_arrays(arrays, fs, src)

    t = np.arange(n, dtype=np.float64) / fs
    gyr, acc, mag = arrays["imu_gyr"], arrays["imu_acc"], arrays["imu_mag"]
    imu = pd.DataFrame({"t": t, "gx": gyr[:, 0], "gy": gyr[:, 1], "gz": gyr[:, 2],
                        "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})
    mag_df = pd.DataFrame({"t": t, "mx": mag[:, 0], "my": mag[:, 1], "mz": mag[:, 2]})
    q_enu = arrays["opt_quat"].astype(np.float64)
    q_ned = attitude_enu_to_ned(q_enu)  # NaN rows stay NaN
    ref = pd.DataFrame({"t": t, "qw": q_ned[:, 0], "qx": q_ned[:, 1], "qy": q_ned[:, 2],
                        "qz": q_ned[:, 3]})
    scored = pd.DataFrame({"t": t, "scored": arrays["movement"].astype(bool)})
    meta: dict[str, Any] = {
        "schema": 1,
        "name": src.stem,
        "nav_frame": "NED",
        "body_frame": "sensor",
        "sample_rate_hz": fs,
        "heading_reference": "magnetic",
        # measured: integrating sample k over [t_k-1, t_k] (as VQF, by BROAD's
        # authors, does) matches the optical reference; [t_k, t_k+1] lags it
        "gyro_sample_covers": "previous_interval",
        # the trials' field is calibrated already: a sphere fit on the rotation trials
        # (01-07, 21) finds a hard iron under 1 uT and a norm spread of 2-3.5 %
        "magnetometer_calibrated": True,
        "source": {"format": "broad", "file": src.name, "info": info},
    }
    run = Run(imu=imu, meta=meta, mag=mag_df, attitude={"reference": ref}, scored=scored)
    return run.validated(str(src))
