"""Real runs smoothed with their own magnetometer fit where that fit's coverage is poor.

Run: python benchmarks/own_calibration.py. For every BROAD development trial and
Rasteiro run whose own `calibrate_mag` fit falls back to the plane fit (coverage
poor), the run is smoothed with that fit as its calibration twice: with the
soft iron of a poor-coverage fit taken as unknown (the uncalibrated soft-iron
term stays in sigma_yaw, `ahrsref.smoother.setup.soft_iron_known`) and, for
comparison, taken as known (the rule before). Prints the heading RMS, the median
sigma_yaw and the share of samples within 3 sigma (BROAD: movement samples, BROAD
metric; Rasteiro: the robot's samples after the fitted lag and rotation, as
benchmarks/rasteiro.py scores them).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

from common import Coverage, coverage
from rasteiro import reference_arrays, score_robot, smoothed_coverage
from rasteiro_io import iter_runs

import ahrsref.smoother.setup as setup
from ahrsref.calibration.mag import calibrate_mag
from ahrsref.datasets.broad import import_broad
from ahrsref.errors import InputError
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RULES = {"unknown (now)": setup.soft_iron_known,
         "known (before)": lambda cal, meta: cal.soft_iron is not None or meta}


def _broad(run, res) -> Coverage:
    q_ref = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
    return coverage(res.q_nb_wxyz, res.sigma_rpy_rad, q_ref, run.scored["scored"].to_numpy())


def _rasteiro(run, res) -> Coverage:
    t_ref, q_ref = reference_arrays(run)
    return smoothed_coverage(res, score_robot(run.t_s, res.q_nb_wxyz, t_ref, q_ref), run.t_s)


def runs() -> Iterator[tuple[str, object, object]]:
    for f in sorted((DATA / "broad").glob("*.hdf5")):
        run = import_broad(f)
        run.meta.pop("magnetometer_calibrated", None)  # the fit given is then the run's calibration
        yield f"BROAD {f.name[:2]}", run, _broad
    for seq, unit, run in iter_runs(DATA / "rasteiro"):
        if run.mag is not None:
            yield f"Rasteiro {seq} {unit}", run, _rasteiro


def main() -> None:
    set_quiet(True)
    warnings.simplefilter("ignore")
    print("| run | poor-coverage soft iron | heading RMS [deg] | median sigma_yaw [deg] | heading in 3 sigma |")
    print("|---|---|---|---|---|")
    for name, run, score in runs():
        try:
            fit = calibrate_mag(run.mag[["mx", "my", "mz"]].to_numpy())
        except InputError:
            continue  # no fit at all (a disturbed field)
        if fit.coverage != "poor":
            continue
        cal = {"mag": {"hard_iron_uT": fit.hard_iron_ut.tolist(), "soft_iron": fit.soft_iron.tolist(),
                       "coverage": "poor"}}
        for rule, fn in RULES.items():
            setup.soft_iron_known = fn
            try:
                c = score(run, smooth(run, calibration=cal))
            finally:
                setup.soft_iron_known = RULES["unknown (now)"]
            print(f"| {name} | {rule} | {c.heading_rms_deg:.2f} | {c.heading_sigma_median_deg:.2f} | "
                  f"{100 * c.heading_3:.1f} % |", flush=True)


if __name__ == "__main__":
    main()
