"""Parts and windows: the kept rows of a long part's windows tile it; a gap splits a run into
parts that agree with the whole run away from it; windowed solves agree with the whole."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ahrsref.calibration.model import as_calibration
from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning
from ahrsref.geometry import quat_angle, quat_conjugate, quat_multiply
from ahrsref.smoother import SmootherParams, smooth, smooth_attitude, smooth_stream
from ahrsref.smoother.nav import solve_nav_part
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


@pytest.mark.parametrize("field", [True, False])
def test_streamed_windows_equal_the_stitched_result(sim, true_calibration, field):
    """`stream_in_parts` hands over the same rows `smooth_in_parts` stitches (a gap, four windows,
    and without a field the relative sigma's running maximum carried from piece to piece)."""
    run = sim("fms", 14, 200).run
    keep = ~((run.t_s > 120.0) & (run.t_s < 122.0))
    run = Run(imu=run.imu[keep].reset_index(drop=True), meta=run.meta,
              mag=run.mag.iloc[np.flatnonzero(keep)].reset_index(drop=True) if field else None, aiding=run.aiding)
    params = SmootherParams(window_s=50.0, window_overlap_s=10.0)
    cal = true_calibration(run)
    with pytest.warns(AhrsrefWarning, match="gap"):
        whole = smooth(run, params, cal, model="attitude")
    pieces = []
    with pytest.warns(AhrsrefWarning, match="gap"):
        summary = smooth_stream(run, pieces.append, params, cal, model="attitude")
    assert len(pieces) >= 5  # windows of both parts
    got = pd.concat([p.table() for p in pieces], ignore_index=True)
    np.testing.assert_array_equal(got.to_numpy(), whole.table().to_numpy())
    assert summary.samples == whole.t_s.size and summary.keyframes == whole.keyframe_t_s.size
    assert summary.iterations == whole.iterations and summary.heading_reference == whole.heading_reference
    np.testing.assert_allclose(summary.median_sigma_rpy_rad, np.nanmedian(whole.sigma_rpy_rad, axis=0), rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(summary.mean_gyro_bias_rad_s, np.nanmean(whole.gyro_bias_rad_s, axis=0), rtol=0,
                               atol=1e-12)  # rad/s: far below 1 deg/h (4.8e-6 rad/s)
    if not field:
        yaw = got["sigma_yaw"].to_numpy()
        part0 = yaw[got["t"].to_numpy() < 120.0]
        assert (np.diff(part0) >= 0).all()  # relative: never falls across the windows of a part


@pytest.mark.parametrize("samples", [8997, 8998, 8999])
def test_nav_marginals_where_the_window_ends_badly(sim, true_calibration, samples):
    """The unaided navigation model's marginals on windows whose end made GTSAM call the
    system indeterminate (fms, 90 s: 8997-8999 samples raised, 9001 did not) now solve,
    with the rotation sigma finite and its heading sigma close to a neighbouring length's."""
    full = sim("fms", 3, 95).run
    run = Run(imu=full.imu, meta=full.meta, mag=full.mag,
              aiding={k: v for k, v in full.aiding.items() if k not in ("dvl", "position")})
    cal = true_calibration(run)
    res = solve_nav_part(run.slice(0, samples), SmootherParams(), as_calibration(cal), None, None)
    ok = solve_nav_part(run.slice(0, 9001), SmootherParams(), as_calibration(cal), None, None)
    assert np.isfinite(res.sigma_rpy_rad).all() and np.isfinite(res.gyro_bias_sigma_rad_s).all()
    mid = samples // 2
    assert abs(res.sigma_rpy_rad[mid, 2] / ok.sigma_rpy_rad[mid, 2] - 1.0) < 0.05


def _dies(run, params, calibration, bias_start, heading_start):  # a window solver whose process dies
    import os

    os._exit(3)


def test_windows_on_two_processes_equal_one(sim, true_calibration):
    """With a field the windows are independent: two worker processes give the sequential result
    bit for bit, warnings raised in a worker reach the caller, and a worker that dies is one
    SolverError (not a hang)."""
    from ahrsref.smoother.parts import smooth_in_parts
    from ahrsref.smoother.solve import SolverError

    run = sim("fms", 15, 200).run
    params = SmootherParams(window_s=60.0, window_overlap_s=10.0)
    cal = true_calibration(run)
    one = smooth(run, params, cal, model="attitude", workers=1)
    two = smooth(run, params, cal, model="attitude", workers=2)
    np.testing.assert_array_equal(two.table().to_numpy(), one.table().to_numpy())
    assert two.iterations == one.iterations
    sensor = Run(imu=run.imu, meta={**run.meta, "body_frame": "sensor"}, mag=run.mag, aiding=run.aiding)
    with pytest.warns(AhrsrefWarning, match="no known forward axis"):
        smooth(sensor, params, cal, model="attitude", workers=2)
    with pytest.raises(SolverError, match="a process solving a window died"):
        smooth_in_parts(run, params, as_calibration(cal), _dies, workers=2)
