"""A result zip that evo's ``evo_res`` reads, without importing evo (GPL).

evo's ``file_interface.load_res_file`` wants ``info.json``, ``stats.json``
and ``error_array.npz`` in the zip, and loads every ``*.npz`` member with
``np.load`` (the members are ``np.save`` bytes under that name). Written:
info (title, ref_name, est_name, label), stats of the total attitude error
(rmse, mean, median, std, min, max, sse) and the arrays ``error_array``,
``timestamps`` and ``seconds_from_start``.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def write_evo_zip(res: Any, path: Path, metric: str = "total") -> Path:
    """Write the ``metric`` error of ``res`` (a `ScoreResult`) as an evo result zip."""
    e = res.errors_deg[metric][res.mask]
    t = res.t_s[res.mask]
    info = {"title": f"{res.run_name}: {metric} attitude error, {res.estimate} against {res.reference}",
            "ref_name": res.reference, "est_name": res.estimate, "label": f"{metric} error (deg)"}
    stats = {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(e.mean()), "median": float(np.median(e)),
             "std": float(e.std()), "min": float(e.min()), "max": float(e.max()), "sse": float(np.sum(e**2))}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("info.json", json.dumps(info))
        z.writestr("stats.json", json.dumps(stats))
        z.writestr("error_array.npz", _npy(e))
        z.writestr("timestamps.npz", _npy(t))
        z.writestr("seconds_from_start.npz", _npy(t - t[0]))
    return path
