"""The field's time-stamp check (`ahrsref.datasets.validate.check_mag_time`) on real and simulated runs.

Run: python benchmarks/mag_time.py [--seeds K]. For every BROAD development trial and
Rasteiro run with a magnetometer, and for K seeds of every simulated profile, the
field's misfit against the gyro as stamped (time 0) and at the best other offset
tried, their ratio, and whether the check refuses the field as recorded (a false
alarm), stamped 0.1, 0.2 and 0.3 s late (a magnetometer's latency: refusing it is a
false alarm too; a warning is right) and 5 s, 30 s and 90 s late (a catch; a field wholly
after the run is caught by `check_run_overlap` first, as when a run is read). The rule: the
best offset's misfit below `MAG_TIME_BETTER` x time 0's and below 2 x `MAG_TIME_MISFIT_OK`
(time 0 passes at once below `MAG_TIME_MISFIT_OK`) refuses the field at an offset of
`MAG_TIME_REFUSE_S` or more, and warns (a latency) at a shorter one.
"""

from __future__ import annotations

import argparse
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
SHIFTS_S = (0.1, 0.2, 0.3, 5.0, 30.0, 90.0)


def _streams(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    assert run.mag is not None
    return run.t_s, run.omega_b_rad_s, run.mag["t"].to_numpy(), run.mag[["mx", "my", "mz"]].to_numpy()


def _verdict(t: np.ndarray, om: np.ndarray, tm: np.ndarray, m: np.ndarray) -> str:
    """"refused" (by the streams' overlap, a field wholly after a short run, or by the field-clock
    check), "warned" (a best offset under `MAG_TIME_REFUSE_S`: a latency) or "no"."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            v.check_run_overlap(t, {"mag": tm})
            v.check_mag_time(t, om, tm, m, "probe")
        except InputError:
            return "refused"
    return "warned" if any("latency" in str(w.message) for w in caught) else "no"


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
    print(f"rule: best < {v.MAG_TIME_BETTER} x misfit at 0 and best < {2 * v.MAG_TIME_MISFIT_OK}: refused at an "
          f"offset of {v.MAG_TIME_REFUSE_S:g} s or more, warned (a latency) below\n")
    print("| data | run | misfit at 0 | best other (offset) | ratio | as recorded | "
          + " | ".join(f"+{s:g} s" for s in SHIFTS_S) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(SHIFTS_S))
    tally: dict[str, list[list[int]]] = {}
    for data, name, run in _runs(args.seeds):
        t, om, tm, m = _streams(run)
        at0, best, off = v.mag_time_offsets(t, om, tm, m)
        cells = [_verdict(t, om, tm, m)] + [_verdict(t, om, tm + s, m) for s in SHIFTS_S]
        row = tally.setdefault(data, [[0, 0] for _ in range(len(cells) + 1)])
        row[0][0] += 1
        for i, c in enumerate(cells):
            row[1 + i][0] += c == "refused"
            row[1 + i][1] += c == "warned"
        print(f"| {data} | {name} | {at0:.3f} | {best:.3f} ({off:+g} s) | {best / at0:.2f} | "
              + " | ".join(cells) + " |", flush=True)
    print("\nrefused (warned) runs")
    print("\n| data | runs | as recorded | " + " | ".join(f"+{s:g} s" for s in SHIFTS_S) + " |")
    print("|---|---|---|" + "---|" * len(SHIFTS_S))
    for data, row in tally.items():
        print(f"| {data} | {row[0][0]} | " + " | ".join(f"{r} ({w})" for r, w in row[1:]) + " |")


if __name__ == "__main__":
    main()
