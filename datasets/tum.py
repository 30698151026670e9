"""Export an attitude table as a TUM trajectory file, for evo and its users.

TUM format: one pose a line, ``t tx ty tz qx qy qz qw`` (scalar last). ahrsref
has no positions, so ``tx ty tz`` are zero; the quaternion is the table's
body -> NED attitude. Rows without a finite quaternion are left out.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from ahrsref.atomic import atomic_file
from ahrsref.errors import InputError


def write_tum(df: pd.DataFrame, path: str | os.PathLike[str]) -> int:
    """Write ``df`` (t, qw, qx, qy, qz) to ``path``; returns the number of poses."""
    t = df["t"].to_numpy(dtype=np.float64)
    q = df[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
    ok = np.isfinite(q).all(axis=1)
    if not ok.any():
        raise InputError(f"{path}: nothing to write (no finite quaternion in the table)")
    rows = np.column_stack([t[ok], np.zeros((int(ok.sum()), 3)), q[ok][:, [1, 2, 3, 0]]])
    with atomic_file(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw (ahrsref: attitude body->NED, no position)\n")
        np.savetxt(fh, rows, fmt=["%.9f"] + ["%.1f"] * 3 + ["%.12f"] * 4)
    return int(ok.sum())


def read_tum(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a TUM file back as an attitude table (positions are dropped)."""
    try:
        a = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable TUM file ({exc})") from None
    if a.shape[1] != 8:
        raise InputError(f"{path}: {a.shape[1]} columns, expected 8 (t tx ty tz qx qy qz qw)")
    return pd.DataFrame({"t": a[:, 0], "qw": a[:, 7], "qx": a[:, 4], "qy": a[:, 5], "qz": a[:, 6]})
