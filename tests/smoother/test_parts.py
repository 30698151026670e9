"""Parts and windows: the kept rows of a long part's windows tile it; a gap splits a run into
parts that agree with the whole run away from it; windowed solves agree with the whole."""

from __future__ import annotations

import numpy as np
import pytest

from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning
from ahrsref.geometry import quat_angle, quat_conjugate, quat_multiply
from ahrsref.smoother import SmootherParams, smooth_attitude
from ahrsref.smoother.parts import window_spans


def test_window_spans_tile_every_part():
    for n in range(700, 40001, 173):  # spans from 7 s to 400 s at 100 Hz
        t = np.arange(n) * 0.01
        for window_s, overlap_s in ((70.0, 17.5), (10.0, 0.001), (3600.0, 120.0)):
            spans = window_spans(t, 0, n, window_s, overlap_s)
            assert spans[0][0] == 0 and spans[-1][1] == n
            for (a, b, s0, e0), nxt in zip(spans, [*spans[1:], None], strict=True):
                assert s0 <= a < b <= e0  # each window solves the rows it keeps
                assert nxt is None or nxt[0] == b  # kept rows tile, none lost or twice
            if len(spans) > 1:
                assert min(e0 - s0 for _, _, s0, e0 in spans) >= 0.9 * window_s / 0.01  # no sliver window


def test_split_at_gap_matches_whole_run_away_from_it(sim, true_calibration):
    run = sim("fms", 12, 150).run
    cal = true_calibration(run)
    whole = smooth_attitude(run, calibration=cal)
    t = run.t_s
    keep = ~((t > 74.0) & (t < 76.0))
    gapped = Run(imu=run.imu[keep].reset_index(drop=True), meta=run.meta, mag=run.mag[keep].reset_index(drop=True),
                 aiding=run.aiding)
    with pytest.warns(AhrsrefWarning, match=r"1 gap\(s\) longer than 1 s \(74.00-76.00 s\); smoothed as separate"):
        split = smooth_attitude(gapped, calibration=cal)
    diff = np.degrees(quat_angle(quat_multiply(split.q_nb_wxyz, quat_conjugate(whole.q_nb_wxyz[keep]))))
    far = np.abs(t[keep] - 75.0) > 20.0
    assert diff[far].max() < 0.05, diff[far].max()


def test_windowed_solve_matches_whole(sim, true_calibration, errors_deg):
    run = sim("fms", 13, 180).run
    cal = true_calibration(run)
    whole = smooth_attitude(run, calibration=cal)
    windowed = smooth_attitude(run, SmootherParams(window_s=70.0, window_overlap_s=20.0), calibration=cal)
    diff = np.degrees(quat_angle(quat_multiply(windowed.q_nb_wxyz, quat_conjugate(whole.q_nb_wxyz))))
    assert diff.max() < 0.05, diff.max()
    err = errors_deg(windowed.q_nb_wxyz, run)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.5


def test_windowing_edge_cases_solve(sim):
    cal = None
    for duration, params in ((110.0, SmootherParams(window_s=70.0, window_overlap_s=20.0)),
                             (30.0, SmootherParams(window_s=10.0, window_overlap_s=0.001)),
                             (63.96, SmootherParams()), (7.99, SmootherParams())):
        run = sim("fms", 5, duration).run
        res = smooth_attitude(run, params, cal)
        assert res.q_nb_wxyz.shape == (len(run.imu), 4) and np.isfinite(res.q_nb_wxyz).all(), duration
