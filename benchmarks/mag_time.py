"""The field's time-stamp check (`ahrsref.datasets.validate.check_mag_time`) on real and simulated runs.

Run: python benchmarks/mag_time.py [--seeds K]. For every BROAD development trial and
Rasteiro run with a magnetometer, and for K seeds of every simulated profile, the
field's misfit against the gyro as stamped (time 0) and at the best other offset
tried, their ratio, and whether the check refuses the field as recorded (a false
alarm), stamped 5 s, 30 s and 90 s late (a catch; a field wholly after the run is
caught by `check_run_overlap` first, as when a run is read). The rule refuses when the best
offset's misfit is below `MAG_TIME_BETTER` x time 0's and below 2 x `MAG_TIME_MISFIT_OK`
(time 0 passes at once below `MAG_TIME_MISFIT_OK`).
"""

from __future__ import annotations

import argparse
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from rasteiro_io import DATA, iter_runs

from ahrsref.datasets import validate as v
from ahrsref.datasets.broad import import_broad
from ahrsref.datasets.run import Run
from ahrsref.datasets.simulate import PROFILES, simulate
from ahrsref.errors import InputError
from ahrsref.progress import set_quiet

BROAD = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
SHIFTS_S = (5.0, 30.0, 90.0)


def _streams(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    assert run.mag is not None
    return run.t_s, run.omega_b_rad_s, run.mag["t"].to_numpy(), run.mag[["mx", "my", "mz"]].to_numpy()


def _ratio(t: np.ndarray, om: np.ndarray, tm: np.ndarray, m: np.ndarray) -> tuple[float, float, float]:
    """(misfit at 0, best misfit at another offset, that offset [s])."""
    at0 = v._best_misfit(t, om, tm, m, 0.0)
    tried = [(v._best_misfit(t, om, tm, m, s * o), s * o) for o in v.MAG_TIME_OFFSETS_S for s in (1.0, -1.0)]
    tried = [x for x in tried if math.isfinite(x[0])]
    best, off = min(tried) if tried else (float("nan"), 0.0)
    return at0, best, off


def _refused(t: np.ndarray, om: np.ndarray, tm: np.ndarray, m: np.ndarray) -> bool:
    """Whether a run with these streams is refused: by the streams' overlap (a field wholly after
    a short run) or by the field-clock check."""
    try:
        v.check_run_overlap(t, {"mag": tm})
        v.check_mag_time(t, om, tm, m, "probe")
    except InputError:
        return True
    return False


def _runs(seeds: int) -> Iterator[tuple[str, str, Run]]:
    for f in sorted(BROAD.glob("*.hdf5")):
        yield "BROAD", f.stem[:30], import_broad(f)
    for seq, unit, run in iter_runs(DATA):
        if run.mag is not None:
            yield "Rasteiro", f"{seq} {unit}", run
    for prof in PROFILES:
        for seed in range(1, seeds + 1):
            yield "simulated", f"{prof} seed {seed}", simulate(prof, seed=seed).run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    set_quiet(True)
    warnings.simplefilter("ignore")
    print(f"rule: refuse when best < {v.MAG_TIME_BETTER} x misfit at 0 and best < {2 * v.MAG_TIME_MISFIT_OK}\n")
    print("| data | run | misfit at 0 | best other (offset) | ratio | refused as recorded | "
          + " | ".join(f"caught +{s:g} s" for s in SHIFTS_S) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(SHIFTS_S))
    tally: dict[str, list[int]] = {}
    for data, name, run in _runs(args.seeds):
        t, om, tm, m = _streams(run)
        at0, best, off = _ratio(t, om, tm, m)
        false_alarm = _refused(t, om, tm, m)
        caught = [_refused(t, om, tm + s, m) for s in SHIFTS_S]
        row = tally.setdefault(data, [0, 0] + [0] * len(SHIFTS_S))
        row[0] += 1
        row[1] += false_alarm
        for i, c in enumerate(caught):
            row[2 + i] += c
        print(f"| {data} | {name} | {at0:.3f} | {best:.3f} ({off:+g} s) | {best / at0:.2f} | "
              f"{'YES' if false_alarm else 'no'} | " + " | ".join("yes" if c else "no" for c in caught) + " |",
              flush=True)
    print("\n| data | runs | false alarms | " + " | ".join(f"caught +{s:g} s" for s in SHIFTS_S) + " |")
    print("|---|---|---|" + "---|" * len(SHIFTS_S))
    for data, row in tally.items():
        print(f"| {data} | {row[0]} | {row[1]} | " + " | ".join(str(x) for x in row[2:]) + " |")


if __name__ == "__main__":
    main()
