"""The smoother on the BROAD development trials, scored with the BROAD metric.

Run: python benchmarks/broad.py [DATA_DIR] (default ../shared/data/broad).
Metric (BROAD, SOURCE.md): q_err = q_est * conj(q_ref); total = 2 acos|w|,
heading = 2 atan|z/w|, inclination = 2 acos sqrt(w^2 + z^2); RMSE over the
`movement` samples with a finite reference; then the mean over trials. The
metric is the same in NED as in ENU (the vertical axis only changes sign).
No calibration is applied (the trials have none). The VQF / offlineVQF
columns of issue 3 are not in this script yet: ../shared/ANCHORS.md lists them
(offlineVQF mean 2.21 deg, VQF 2.57 deg).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ahrsref.datasets.broad import import_broad
from ahrsref.geometry import quat_conjugate, quat_multiply
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth_attitude


def broad_errors(q_est: np.ndarray, q_ref: np.ndarray, scored: np.ndarray) -> tuple[float, float, float]:
    """(total, heading, inclination) RMSE [deg]."""
    e = quat_multiply(q_est, quat_conjugate(q_ref))
    ok = scored & np.isfinite(q_ref).all(axis=1)
    w, z = np.abs(e[ok, 0]), e[ok, 3]
    total = 2 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2 * np.arctan(np.abs(z / w))
    incl = 2 * np.arccos(np.clip(np.sqrt(e[ok, 0] ** 2 + z**2), 0.0, 1.0))
    rmse = [float(np.degrees(np.sqrt(np.mean(x**2)))) for x in (total, heading, incl)]
    return rmse[0], rmse[1], rmse[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data", nargs="?", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/broad"))
    data = Path(ap.parse_args().data)
    set_quiet(True)
    rows = []
    print("| trial | total | heading | inclination | time |")
    print("|---|---|---|---|---|")
    for src in sorted(data.glob("*.hdf5")):
        run = import_broad(src)
        t0 = time.perf_counter()
        res = smooth_attitude(run)
        elapsed = time.perf_counter() - t0
        q_ref = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
        r = broad_errors(res.q_nb_wxyz, q_ref, run.scored["scored"].to_numpy())
        rows.append(r)
        print(f"| {src.stem} | {r[0]:.2f} | {r[1]:.2f} | {r[2]:.2f} | {elapsed:.1f} s |", flush=True)
    m = np.mean(rows, axis=0)
    print(f"| **mean** | **{m[0]:.2f}** | **{m[1]:.2f}** | **{m[2]:.2f}** | |")


if __name__ == "__main__":
    main()
