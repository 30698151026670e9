"""Smoother speed end to end (read the run folder, smooth, write attitude/smoothed).

Run: python benchmarks/speed.py [--hours 1 10]. Each length is simulated
(`mission` profile, 100 Hz) into a temporary run folder first (not timed), with
the simulator's true magnetometer calibration as RUN/calibration.json (the
calibrate step of a real pipeline; ``--uncalibrated`` writes none, and the
graph then estimates the hard iron); then
a fresh Python process runs `ahrsref smooth` on it, so peak memory (max RSS of
that process and its window workers: ``wait4`` on it alone, and their summed
proportional set size sampled every 0.2 s in a run of its own, since sampling
slows the run; the simulation runs in a process of its own) belongs to the
smoothing alone. ``--repeat R`` prints the median of R timed runs. Prints wall time, real-time
factor, peak memory, offlineVQF's time on the same samples (in-process: the
reading not timed) and the ratio to it, and the ratio of the longest to the
shortest time.
``--model nav`` smooths with the navigation model (the mission's speed and
depth streams as body-frame velocity and depth); ``--drop-speed`` removes the
speed stream and nominal speed first (the hand-held/lab form of the model,
which ``auto`` would then choose).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ahrsref.datasets.run import write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.progress import set_quiet


def make_run(run_dir: Path, hours: float, aided: bool, drop_speed: bool, uncalibrated: bool) -> int:
    """Simulate the mission of ``hours`` into ``run_dir`` (see the module docs); returns its IMU samples."""
    run = simulate("mission", seed=1, duration_s=hours * 3600.0).run
    if not aided:  # the figures before DVL and fixes existed: the model asked for, unaided
        run.aiding = {k: v for k, v in run.aiding.items() if k not in ("dvl", "position")}
        run.meta = {k: v for k, v in run.meta.items() if k not in ("dvl", "position_source")}
    if drop_speed:
        run.aiding = {}
        run.meta = {k: v for k, v in run.meta.items() if k != "nominal_speed_m_s"}
    write_run(run, run_dir)
    truth = run.meta["simulation"]
    if not uncalibrated:
        (run_dir / "calibration.json").write_text(json.dumps(
            {"mag": {"hard_iron_uT": truth["hard_iron_uT"], "soft_iron": truth["soft_iron"]}}))
    return len(run.imu)


def _tree_pss_kb(pid: int) -> int:
    """Proportional set size [kB] of ``pid`` and every process below it (0 when it is gone): pages
    a forked worker shares with its parent count once, split between them."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            rollup = Path(f"/proc/{p}/smaps_rollup").read_text()
            total += int(rollup.split("\nPss:")[1].split()[0]) if "\nPss:" in rollup else 0
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError, IndexError):
            continue
    return total


def timed(cmd: list[str], sample_memory: bool = False) -> tuple[float, float]:
    """Run ``cmd``; (wall time [s], peak memory [MB]): its own peak RSS (``wait4`` on that child
    alone), and with ``sample_memory`` the larger of that and the peak of the summed
    proportional set size of it and its window workers, sampled every 0.2 s (a page shared by
    forked processes counts once). Sampling slows the run measured (reading smaps_rollup holds
    its memory-map lock: 0.3-0.5 s on the hour), so `main` times runs without it."""
    import threading

    peak_tree = [0]
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        done = threading.Event()

        def sample() -> None:
            while not done.wait(0.2):
                peak_tree[0] = max(peak_tree[0], _tree_pss_kb(proc.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        if sample_memory:
            sampler.start()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        done.set()
        if sample_memory:
            sampler.join()
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            err.seek(0)
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read().decode()[-2000:]}")
    return wall, max(usage.ru_maxrss, peak_tree[0]) / 1024


def offline_vqf_seconds(run_dir: Path) -> float:
    """offlineVQF (9D) on the run's samples, in this process (the reading not timed) [s]; NaN without vqf."""
    try:
        import vqf
    except ImportError:
        return float("nan")
    import numpy as np
    import pandas as pd

    imu = pd.read_parquet(run_dir / "imu.parquet")
    mag = pd.read_parquet(run_dir / "mag.parquet")
    t = imu["t"].to_numpy()
    gyr = np.ascontiguousarray(imu[["gx", "gy", "gz"]].to_numpy())
    acc = np.ascontiguousarray(imu[["ax", "ay", "az"]].to_numpy())
    m = np.ascontiguousarray(np.column_stack([np.interp(t, mag["t"].to_numpy(), mag[c].to_numpy())
                                              for c in ("mx", "my", "mz")]))
    t0 = time.perf_counter()
    vqf.offlineVQF(gyr, acc, m, float(np.median(np.diff(t))))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 10.0])
    ap.add_argument("--model", choices=("auto", "attitude", "nav"), default="auto")
    ap.add_argument("--drop-speed", action="store_true", help="remove aiding/speed and meta.nominal_speed_m_s")
    ap.add_argument("--aided", action="store_true",
                    help="keep the simulated DVL and position fixes (auto then picks the aided nav model); "
                         "without it they are removed, as the mission had none when the README's table was made")
    ap.add_argument("--uncalibrated", action="store_true",
                    help="write no calibration.json: the graph then estimates the hard iron (mag_states auto)")
    ap.add_argument("--params", help="smoother parameters (TOML), passed to `ahrsref smooth --params`")
    ap.add_argument("--repeat", type=int, default=1,
                    help="smooth each length this many times and print the median wall time (and the largest peak)")
    ap.add_argument("--make", help=argparse.SUPPRESS)  # internal: simulate one run folder here and exit
    args = ap.parse_args()
    if args.make:
        set_quiet(True)
        print(make_run(Path(args.make), args.hours[0], args.aided, args.drop_speed, args.uncalibrated))
        return
    hours = args.hours
    set_quiet(True)
    exe = str(Path(sys.executable).with_name("ahrsref"))
    times = []
    print(f"model {args.model}{', uncalibrated' if args.uncalibrated else ''}{', DVL + fixes' if args.aided else ''}"
          f"{', speed dropped' if args.drop_speed else ''}\n")
    print("| log | samples | wall time | real-time factor | peak memory | offlineVQF in-process | ratio |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for h in hours:
            run_dir = Path(tmp) / f"run{h:g}h"
            # the run is simulated in a process of its own: a child forked from a parent holding
            # the simulation would count the parent's pages in its peak (Linux carries the
            # pre-exec high-water mark into ru_maxrss)
            make = [sys.executable, __file__, "--make", str(run_dir), "--hours", f"{h!r}"]
            make += [flag for flag, on in (("--aided", args.aided), ("--drop-speed", args.drop_speed),
                                           ("--uncalibrated", args.uncalibrated)) if on]
            n = int(subprocess.run(make, check=True, capture_output=True, text=True).stdout.split()[-1])
            extra = ["--params", str(Path(args.params).resolve())] if args.params else []
            cmd = [exe, "--quiet", "smooth", str(run_dir), "--model", args.model, *extra]
            wall = statistics.median(timed(cmd)[0] for _ in range(max(1, args.repeat)))
            peak_mb = timed(cmd, sample_memory=True)[1]  # a run of its own: sampling slows it
            times.append(wall)
            vqf_s = offline_vqf_seconds(run_dir)
            print(f"| {h:g} h | {n} | {wall:.1f} s | {h * 3600 / wall:.0f} x | {peak_mb:.0f} MB | {vqf_s:.2f} s "
                  f"| {wall / vqf_s:.0f} x |", flush=True)
    if len(times) > 1:
        print(f"\nratio {hours[-1]:g} h / {hours[0]:g} h: {times[-1] / times[0]:.1f} (lengths ratio "
              f"{hours[-1] / hours[0]:g})")


if __name__ == "__main__":
    main()
