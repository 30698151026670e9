"""score_runs and score_tracks: scoring arrays gives what scoring tables gives."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ahrsref.datasets.run import write_run
from ahrsref.eval.score import Track, score, score_tracks, track
from ahrsref.geometry import quat_from_euler_zyx, quat_multiply
from ahrsref.pipelines import score_runs, simulate_run


def test_arrays_score_as_tables():
    run = simulate_run("fms", seed=13, duration_s=40.0).run
    by_name = score(run, "ekf", "truth")
    arrays = score_tracks(run, track(run, "ekf"), track(run, "truth"))
    assert arrays.stats == by_name.stats and arrays.samples == by_name.samples
    assert set(run.attitude) == {"truth", "ekf"}  # nothing planted


def test_a_known_heading_offset_in_arrays():
    """An estimate turned 2 deg about the vertical scores 2 deg of heading error and none in tilt."""
    run = simulate_run("static", seed=14, duration_s=30.0).run
    ref = track(run, "truth")
    turned = quat_multiply(quat_from_euler_zyx(math.radians(2.0), 0.0, 0.0), ref.q_nb_wxyz)
    res = score_tracks(run, Track("turned", ref.t_s, turned), ref)
    assert abs(res.stats["heading"]["mean"] - 2.0) < 1e-6
    assert res.stats["inclination"]["max_abs"] < 1e-6
    assert res.estimate == "turned"


def test_score_runs_writes_metrics(tmp_path: Path):
    run_dir = write_run(simulate_run("fms", seed=15, duration_s=20.0).run, tmp_path / "r")
    done = score_runs([run_dir], "ekf", "truth", tmp_path / "out")
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["samples"] == done.results[0].samples
    assert np.isclose(metrics["errors_deg"]["total"]["rms"], done.results[0].stats["total"]["rms"])
    assert tmp_path / "out" / "metrics.json" in done.files
