"""A run solved part by part: split at gaps, long parts in overlapping windows, results stitched.

The run is split at time-stamp gaps longer than ``gap_split_s`` (each part is
solved on its own: no factor bridges missing data), and parts longer than
``window_s`` are solved in windows overlapping by ``window_overlap_s``,
stitched at the middle of each overlap (memory stays bounded, cost linear);
each window starts its bias where the previous one left it, and, without a
magnetometer, its relative heading too (`ahrsref.smoother.heading.HeadingStart`:
the previous window's attitude and sigma_yaw at the new window's first sample,
a yaw prior there, and its bias with its sigma as the bias prior), so the
heading stays continuous. The handover is of marginals: the yaw-bias
correlation is dropped, so the windows' sigma_yaw grows somewhat slower
than one solve's (fms 180 s in 80 s windows: 5.8 vs 8.2 deg at the end). Parts too short to
smooth are left NaN, with a warning; after a gap a part starts a new relative
heading.

`solve_windows` yields each window's kept rows as soon as it is solved;
`smooth_in_parts` stitches them into one result, `stream_in_parts` hands them
to a sink (``ahrsref smooth`` writes each as a row group of
attitude/smoothed.parquet) and keeps only a summary. With a run read window
by window (`ahrsref.datasets.stream.RunSource`) peak memory is then one
window's, not the log's; what is kept per sample is the time stamp and the
sigma for the summary's median (32 bytes).
"""

from __future__ import annotations

import itertools
import multiprocessing
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ahrsref.calibration.model import Calibration
from ahrsref.datasets.run import Run, RunLike
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.progress import progress, set_quiet
from ahrsref.smoother.heading import HEADING_RELATIVE, HeadingStart
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.result import SmootherResult, SmootherSummary, concat, nan_result, trim

#: Most keyframes one window may hold: the navigation model has two variables a
#: keyframe, and GTSAM's COLAMD ordering (which Marginals uses) overflows the
#: stack near 120k variables (a segfault, GTSAM_NOTES pitfall 6).
MAX_WINDOW_KEYFRAMES = 40_000

#: ``solve_part(run, params, calibration, bias_start, heading_start)``: one gap-free part or window.
PartSolver = Callable[[Run, SmootherParams, Calibration, "np.ndarray | None", "HeadingStart | None"],
                      SmootherResult]


@dataclass(frozen=True)
class Window:
    """Rows [keep_from, keep_to) are kept from the solve of rows [solve_from, solve_to) (None: too short)."""

    keep_from: int
    keep_to: int
    solve_from: int | None
    solve_to: int | None
    part: int


def plan_windows(run: RunLike, params: SmootherParams) -> list[Window]:
    """The windows of ``run`` in time order (see the module docs)."""
    t = run.t_s
    cuts = np.flatnonzero(np.diff(t) > params.gap_split_s) + 1
    bounds = np.concatenate([[0], cuts, [t.size]])
    if cuts.size:
        listed = ", ".join(f"{t[c - 1]:.2f}-{t[c]:.2f} s" for c in cuts[:5])
        warnings.warn(f"{run.name}: {cuts.size} gap(s) longer than {params.gap_split_s:g} s ({listed}); "
                      "smoothed as separate parts", AhrsrefWarning, stacklevel=3)
    # cap a window's keyframes at the keyframe rate the sample rate really gives
    step = max(1, round(run.sample_rate_hz / params.keyframe_rate_hz))
    window_s = min(params.window_s, MAX_WINDOW_KEYFRAMES * step / run.sample_rate_hz)
    overlap_s = min(params.window_overlap_s, 0.25 * window_s)
    windows: list[Window] = []
    for part, (a, b) in enumerate(itertools.pairwise(bounds)):
        a, b = int(a), int(b)
        if t[b - 1] - t[a] < 2.0 / params.keyframe_rate_hz or b - a < 4:
            windows.append(Window(a, b, None, None, part))
            continue
        windows.extend(Window(k0, k1, s0, s1, part) for k0, k1, s0, s1 in window_spans(t, a, b, window_s, overlap_s))
    return windows


def solve_windows(run: RunLike, params: SmootherParams, calibration: Calibration, solve_part: PartSolver,
                  workers: int = 1) -> Iterator[tuple[SmootherResult, int]]:
    """Solve ``run`` window by window; yield each window's kept rows (`trim`) and its part, in order.

    With a field the windows are independent (the heading is the field's; nothing is handed
    over), so up to ``workers`` processes solve them at once and the result does not depend
    on ``workers``. Without one the relative heading and the bias are handed over from window
    to window, in order. A relative heading's sigma is raised to its running maximum within
    each part (`_never_falls`) before the piece is yielded.
    """
    shortest = max(params.gravity_window_s, 2.0 / params.keyframe_rate_hz)
    if run.duration_s < shortest:
        raise InputError(f"{run.name}: {run.duration_s:.3f} s of IMU data is too short to smooth (at least "
                         f"{shortest:g} s: one gravity window, gravity_window_s)")
    windows = plan_windows(run, params)
    solvable = sum(w.solve_from is not None for w in windows)
    # workers are forked (the parent's imports and calibration shared); where fork does not exist, one process
    if run.has_mag and workers > 1 and solvable > 1 and "fork" in multiprocessing.get_all_start_methods():
        pieces = _parallel(run, params, calibration, solve_part, windows, min(workers, solvable))
    else:
        pieces = _in_order(run, params, calibration, solve_part, windows, handover=not run.has_mag)
    ceiling = -np.inf
    for w, (win, piece) in enumerate(zip(windows, progress(pieces, "smooth: windows", total=len(windows),
                                                           unit="window"), strict=True)):
        if w == 0 or windows[w - 1].part != win.part:
            ceiling = -np.inf
        if piece.heading_reference == HEADING_RELATIVE:
            ceiling = _never_falls(piece.sigma_rpy_rad[:, 2], ceiling)
        yield piece, win.part


def _too_short(run: RunLike, win: Window) -> SmootherResult:
    t = run.t_s
    warnings.warn(f"{run.name}: {t[win.keep_to - 1] - t[win.keep_from]:.2f} s between gaps is too short to "
                  "smooth; left NaN", AhrsrefWarning, stacklevel=4)
    return nan_result(t[win.keep_from:win.keep_to])


def _in_order(run: RunLike, params: SmootherParams, calibration: Calibration, solve_part: PartSolver,
              windows: list[Window], handover: bool) -> Iterator[SmootherResult]:
    """The windows one after another; ``handover``: each starts its bias (and a relative heading)
    where the previous window of its part left them."""
    bias_prev: np.ndarray | None = None
    heading_prev: HeadingStart | None = None
    for w, win in enumerate(windows):
        s0, e0 = win.solve_from, win.solve_to
        if s0 is None or e0 is None:
            bias_prev, heading_prev = None, None
            yield _too_short(run, win)
            continue
        res = solve_part(run.window(s0, e0), params, calibration, bias_prev, heading_prev)
        nxt = windows[w + 1] if w + 1 < len(windows) else None
        # the next window of the same part starts inside this one: hand over the bias (and a relative heading) there
        bias_prev, heading_prev = None, None
        if handover and nxt is not None and nxt.part == win.part and nxt.solve_from is not None:
            i = min(nxt.solve_from - s0, e0 - s0 - 1)
            bias_prev = res.gyro_bias_rad_s[i].copy()
            if res.heading_reference == HEADING_RELATIVE:
                heading_prev = HeadingStart(res.q_nb_wxyz[i].copy(), float(res.sigma_rpy_rad[i, 2]),
                                            float(np.max(res.gyro_bias_sigma_rad_s[i])))
        yield trim(res, win.keep_from - s0, win.keep_to - s0)


def _solve_in_worker(window_run: Run, params: SmootherParams, calibration: Calibration, solve_part: PartSolver,
                     keep: tuple[int, int]) -> tuple[SmootherResult, list[tuple[str, type[Warning]]]]:
    """One window in a worker process: its kept rows, and the warnings it raised (re-raised by the parent)."""
    set_quiet(True)  # the parent's bar counts the windows
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = solve_part(window_run, params, calibration, None, None)
    return trim(res, *keep), [(str(w.message), w.category) for w in caught]


def _parallel(run: RunLike, params: SmootherParams, calibration: Calibration, solve_part: PartSolver,
              windows: list[Window], workers: int) -> Iterator[SmootherResult]:
    """Independent windows on ``workers`` forked processes, yielded in order. The parent reads each
    window's samples (the workers never touch Parquet) and keeps at most ``workers + 1`` in flight;
    a worker that dies (killed, out of memory) is a `SolverError`, not a hang."""
    from concurrent.futures import Future, ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from ahrsref.smoother.solve import SolverError

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
    queued: list[tuple[Window, Future[Any] | None]] = []
    try:
        todo = iter(windows)
        while True:
            while len([f for _, f in queued if f is not None]) <= workers:
                win = next(todo, None)
                if win is None:
                    break
                s0, e0 = win.solve_from, win.solve_to
                fut = None if s0 is None or e0 is None else pool.submit(
                    _solve_in_worker, run.window(s0, e0), params, calibration, solve_part,
                    (win.keep_from - s0, win.keep_to - s0))
                queued.append((win, fut))
            if not queued:
                return
            win, fut = queued.pop(0)
            if fut is None:
                yield _too_short(run, win)
                continue
            piece, caught = fut.result()
            for message, category in caught:
                warnings.warn(message, category, stacklevel=2)
            yield piece
    except BrokenProcessPool:
        raise SolverError(f"{run.name}: a process solving a window died (killed, or out of memory); "
                          "run with --workers 1 to solve one window at a time") from None
    finally:  # an error here or in the caller: drop the windows not started, wait for the running ones
        pool.shutdown(wait=True, cancel_futures=True)


def _never_falls(col: np.ndarray, ceiling: float) -> float:
    """A relative heading's sigma is its uncertainty against the part's start, which only grows
    with time; the hand-over between windows keeps the yaw and bias sigmas but not their
    correlation, so a window can start a little below where the last one ended. ``col``
    (a piece's sigma_yaw, in place) is raised to its running maximum, starting from
    ``ceiling`` (the part's maximum so far); returns the new maximum."""
    finite = np.isfinite(col)
    if finite.any():
        col[finite] = np.maximum.accumulate(np.maximum(col[finite], ceiling))
        return float(col[finite][-1])
    return ceiling


def smooth_in_parts(run: RunLike, params: SmootherParams, calibration: Calibration,
                    solve_part: PartSolver, workers: int = 1) -> SmootherResult:
    """Solve ``run`` window by window with ``solve_part`` and stitch the results."""
    return concat([piece for piece, _ in solve_windows(run, params, calibration, solve_part, workers)], run.t_s)


def stream_in_parts(run: RunLike, params: SmootherParams, calibration: Calibration, solve_part: PartSolver,
                    sink: Callable[[SmootherResult], None], workers: int = 1) -> SmootherSummary:
    """As `smooth_in_parts`, but each window's kept rows go to ``sink`` as they are solved
    (in time order) and only a summary is kept: memory is bounded by a window."""
    light: list[SmootherResult] = []
    rows: list[int] = []
    sigmas: list[np.ndarray] = []
    bias_sum, bias_count = np.zeros(3), np.zeros(3, dtype=np.int64)
    for piece, _ in solve_windows(run, params, calibration, solve_part, workers):
        sink(piece)
        rows.append(int(piece.t_s.size))
        sigmas.append(piece.sigma_rpy_rad)
        finite = np.isfinite(piece.gyro_bias_rad_s)
        bias_sum += np.where(finite, piece.gyro_bias_rad_s, 0.0).sum(axis=0)
        bias_count += finite.sum(axis=0)
        light.append(replace(piece, t_s=piece.t_s[[0, -1]].copy(), q_nb_wxyz=_EMPTY, sigma_rpy_rad=_EMPTY,
                             gyro_bias_rad_s=_EMPTY, gyro_bias_sigma_rad_s=_EMPTY, sigma_marginal_rpy_rad=None))
    return SmootherSummary.of_pieces(light, rows, np.concatenate(sigmas), bias_sum, bias_count)


_EMPTY = np.zeros((0, 3))


def window_spans(t: np.ndarray, a: int, b: int, window_s: float,
                  overlap_s: float) -> list[tuple[int, int, int, int]]:
    """Windows over rows [a, b): (keep_from, keep_to, solve_from, solve_to) each.

    Windows are ``window_s`` long, start ``window_s - overlap_s`` apart, and
    the last one ends at the part's end (so none is a sliver); each keeps the
    rows between the middles of its overlaps, so the kept rows tile [a, b).
    """
    t_end = float(t[b - 1])
    starts = [float(t[a])]
    while starts[-1] + window_s < t_end:
        nxt = starts[-1] + window_s - overlap_s
        if nxt + window_s >= t_end:
            nxt = t_end - window_s  # the last window: anchored to the end
        starts.append(nxt)
    solve_from = [min(max(int(np.searchsorted(t, s0, side="left")), a), b - 1) for s0 in starts]
    solve_to = [min(int(np.searchsorted(t, s0 + window_s, side="right")), b) for s0 in starts]
    solve_to[-1] = b
    mids = [int(np.searchsorted(t, 0.5 * (starts[w + 1] + starts[w] + window_s))) for w in range(len(starts) - 1)]
    keep = [a, *mids, b]
    return [(keep[w], keep[w + 1], solve_from[w], solve_to[w]) for w in range(len(starts))
            if keep[w] < keep[w + 1]]
