"""score(): a reference with NaN gaps scored on its valid samples only; a 5-sample estimate,
a constant error (its histogram draws), a constant reference with time alignment."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from ahrsref.errors import AhrsrefWarning
from ahrsref.eval.report import write_outputs
from ahrsref.eval.score import score
from ahrsref.geometry import quat_from_euler_zyx, quat_multiply


def test_reference_nan_gaps_scored_on_valid_samples_only(level_run, table):
    yaw = np.linspace(0.0, 90.0, 2000)
    run, t, q_ref = level_run(yaw)
    q_est = quat_multiply(quat_from_euler_zyx(math.radians(2.0), 0.0, 0.0), q_ref)  # 2 deg of heading
    q_gap = q_ref.copy()
    q_gap[500:800] = np.nan  # tracking lost for 3 s
    run.attitude = {"ref": table(t, q_gap), "est": table(t, q_est)}
    with pytest.warns(AhrsrefWarning, match="300 of 2000 est samples not scored"):
        res = score(run, "est", "ref")
    assert res.samples == 2000 - 300  # the valid samples either side of the gap bound it and are kept
    assert abs(res.stats["heading"]["mean"] - 2.0) < 1e-9 and res.stats["heading"]["std"] < 1e-9
    assert not res.mask[500:800].any()


def test_short_and_constant_cases(sim, table, tmp_path: Path):
    """Fixes from review: a 5-sample estimate, a constant error (its histogram), a
    constant reference with --align time (no fake offset); the infinite limit and the
    refused output folders: tests/cli/test_score.py."""
    run = copy.deepcopy(sim("fms", 4, 30.0).run)
    tr = run.attitude["truth"]
    t, q = tr["t"].to_numpy(), tr[["qw", "qx", "qy", "qz"]].to_numpy()
    run.attitude = {"truth": tr, "short": table(t[1000:1005], q[1000:1005]),
                    "turned": table(t, quat_multiply(quat_from_euler_zyx(math.radians(5.0), 0.0, 0.0), q)),
                    "still": table(t, np.tile(q[0], (t.size, 1)))}
    assert score(run, "short", "truth").samples == 5
    res = score(run, "turned", "truth")
    assert abs(res.stats["heading"]["mean"] - 5.0) < 1e-9
    write_outputs(res, tmp_path / "o")  # the constant error's histogram draws
    r2 = score(run, "truth", "still", {"time"})
    assert r2.alignment.time_offset_s == 0.0 and any("time offset not estimated" in n for n in r2.alignment.notes)


def test_a_relative_smoothed_reference_is_aligned_in_heading_by_any_caller(sim):
    """score_tracks (as tune calls it) reads meta.json smoothed_heading itself."""
    import copy
    import math

    from ahrsref.eval.score import Track, score_tracks, track
    from ahrsref.geometry import quat_from_euler_zyx, quat_multiply

    run = copy.deepcopy(sim("static", 3, 60.0).run)
    truth = run.attitude["truth"]
    q = truth[["qw", "qx", "qy", "qz"]].to_numpy()
    turned = quat_multiply(quat_from_euler_zyx(math.radians(40.0), 0.0, 0.0), q)
    run.attitude["smoothed"] = truth[["t"]].assign(qw=turned[:, 0], qx=turned[:, 1], qy=turned[:, 2], qz=turned[:, 3])
    run.meta["smoothed_heading"] = "relative"
    with pytest.warns(AhrsrefWarning, match="relative heading"):
        res = score_tracks(run, Track.from_table("truth", truth), track(run, "smoothed"))
    assert abs(res.alignment.heading_offset_deg + 40.0) < 0.01 and res.stats["heading"]["rms"] < 0.01
