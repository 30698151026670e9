"""Every real log in ../shared/data imported and read back: the input checks raise no false alarm.

Run: python benchmarks/real_imports.py. BROAD trials, the PX4 ULogs, the ArduPilot
DataFlash log and the NovAtel capture go through `ahrsref import FORMAT` and
`ahrsref info` (subprocesses, as a user runs them); the Rasteiro runs, converted by
benchmarks/rasteiro_io.py, through `write_run` and `read_run`. Prints one row a log:
the exit codes, the stderr lines and the last of them, and the import time; a
refusal of a log as recorded is a false alarm of a check (units, rates, clocks,
streams' overlap, gyro consistency).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rasteiro_io import DATA, iter_runs

from ahrsref.datasets.run import read_run, write_run
from ahrsref.errors import InputError

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
EXE = str(Path(sys.executable).with_name("ahrsref"))


def _logs() -> list[tuple[str, Path]]:
    return ([("broad", f) for f in sorted((SHARED / "broad").glob("*.hdf5"))]
            + [("px4", f) for f in sorted((SHARED / "px4").glob("*.ulg"))]
            + [("ardupilot", f) for f in sorted((SHARED / "ardupilot").glob("*.BIN"))]
            + [("novatel", f) for f in sorted((SHARED / "novatel").glob("*.pcap"))])


def main() -> None:
    refused = 0
    rows = 0
    with tempfile.TemporaryDirectory() as tmp:
        print("| format | log | import | info | stderr lines | last line | import (Rasteiro: write + read) [s] |")
        print("|---|---|---|---|---|---|---|")
        for fmt, src in _logs():
            out = Path(tmp) / src.stem
            t0 = time.perf_counter()
            imp = subprocess.run([EXE, "-q", "import", fmt, str(src), "--out", str(out)], capture_output=True,
                                 text=True)
            dt = time.perf_counter() - t0
            info = (subprocess.run([EXE, "info", str(out)], capture_output=True, text=True)
                    if imp.returncode == 0 else None)
            err = (imp.stderr + (info.stderr if info else "")).strip().splitlines()
            ok = imp.returncode == 0 and info is not None and info.returncode == 0
            refused += not ok
            rows += 1
            last = err[-1][:90] if err else ""
            print(f"| {fmt} | {src.name} | {imp.returncode} | {info.returncode if info else '-'} | {len(err)} | "
                  f"{last} | {dt:.1f} |", flush=True)
        for seq, unit, run in iter_runs(DATA):
            t0 = time.perf_counter()
            try:
                read_run(write_run(run, Path(tmp) / f"rasteiro-{seq}-{unit}"))
                code, last = 0, ""
            except InputError as exc:
                code, last = 2, str(exc)[:90]
            refused += code != 0
            rows += 1
            print(f"| rasteiro | path {seq} {unit} | {code} | - | {int(code != 0)} | {last} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)
    print(f"\n{rows} logs, {refused} refused")


if __name__ == "__main__":
    main()
