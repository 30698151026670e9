"""The smoother on the BROAD development trials, scored with the BROAD metric.

Run: python benchmarks/broad.py [DATA_DIR] (default ../shared/data/broad).
Metric (BROAD, SOURCE.md): q_err = q_est * conj(q_ref); total = 2 acos|w|,
heading = 2 atan|z/w|, inclination = 2 acos sqrt(w^2 + z^2); RMSE over the
`movement` samples with a finite reference; then the mean over trials. The
metric is the same in NED as in ENU (the vertical axis only changes sign).
No calibration is applied (the trials have none).

Peers on the same files, default parameters, 9D: offlineVQF and VQF from the
`vqf` package (a benchmark-only dependency: ``pip install vqf``; skipped with a
note when absent). Their quaternions are sensor -> ENU (BROAD's frame) and are
converted to NED like the reference.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from common import Coverage, broad_errors, coverage, print_coverage

from ahrsref.datasets.broad import import_broad
from ahrsref.geometry import attitude_enu_to_ned
from ahrsref.progress import set_quiet
from ahrsref.smoother import choose_model, load_params, smooth


def peers(run) -> dict[str, np.ndarray]:
    """NED attitudes of offlineVQF and VQF on the run's raw samples ({} without vqf)."""
    try:
        import vqf
    except ImportError:
        return {}
    gyr = np.ascontiguousarray(run.omega_b_rad_s)
    acc = np.ascontiguousarray(run.f_b_m_s2)
    mag = np.ascontiguousarray(run.mag[["mx", "my", "mz"]].to_numpy())
    ts = 1.0 / run.sample_rate_hz
    out = {"offlineVQF": attitude_enu_to_ned(vqf.offlineVQF(gyr, acc, mag, ts)["quat9D"])}
    out["VQF"] = attitude_enu_to_ned(vqf.VQF(ts).updateBatch(gyr, acc, mag)["quat9D"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data", nargs="?", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/broad"))
    ap.add_argument("--params", help="smoother parameters (TOML), as `ahrsref smooth --params`")
    ap.add_argument("--ahrsref-only", action="store_true", help="skip offlineVQF and VQF")
    args = ap.parse_args()
    data = Path(args.data)
    params = load_params(args.params)
    set_quiet(True)
    rows: dict[str, list[tuple[float, float, float]]] = {"ahrsref": [], "offlineVQF": [], "VQF": []}
    cover: list[tuple[str, Coverage]] = []
    print("Total / heading / inclination RMSE [deg], BROAD metric")
    print()
    print("| trial | ahrsref | offlineVQF | VQF | ahrsref time |")
    print("|---|---|---|---|---|")
    for src in sorted(data.glob("*.hdf5")):
        run = import_broad(src)
        t0 = time.perf_counter()
        res = smooth(run, params)  # model auto: nav for these (no speed stream)
        model = choose_model(run, "auto")
        elapsed = time.perf_counter() - t0
        q_ref = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
        scored = run.scored["scored"].to_numpy()
        cover.append((src.stem[:2], coverage(res.q_nb_wxyz, res.sigma_rpy_rad, q_ref, scored)))
        estimates = {"ahrsref": res.q_nb_wxyz, **({} if args.ahrsref_only else peers(run))}
        cells = []
        for name in rows:
            if name in estimates:
                r = broad_errors(estimates[name], q_ref, scored)
                rows[name].append(r)
                cells.append(f"{r[0]:.2f} / {r[1]:.2f} / {r[2]:.2f}")
            else:
                cells.append("n/a")
        print(f"| {src.stem[:2]} {src.stem[3:]} | " + " | ".join(cells) + f" | {elapsed:.1f} s ({model}) |",
              flush=True)
    means = [np.mean(v, axis=0) if v else None for v in rows.values()]
    cells = [f"**{m[0]:.2f} / {m[1]:.2f} / {m[2]:.2f}**" if m is not None else "n/a" for m in means]
    print("| **mean** | " + " | ".join(cells) + " | |")
    print_coverage("The smoothed sigma against the error [deg] (movement samples)", "trial", cover)


if __name__ == "__main__":
    main()
