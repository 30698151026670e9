"""Scoring: alignment recovery, analytic error cases, NaN gaps, the outputs
(metrics.json per DESIGN.md, the rerun recording read back, the evo zip) and
the score command's bad inputs."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import Run, write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.errors import AhrsrefWarning
from ahrsref.eval.align import Alignment
from ahrsref.eval.score import score
from ahrsref.geometry import quat_from_euler_zyx, quat_from_rotvec, quat_interp, quat_multiply
from ahrsref.pipelines import simulate_run

TAU_S, MOUNT_DEG, HEADING_DEG = 0.137, (1.5, -0.8, 2.0), 4.0


def _table(t: np.ndarray, q: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"t": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]})


def _offset_estimate(run: Run, noise_deg: float = 0.05, seed: int = 1) -> np.ndarray:
    """truth delayed by TAU_S, mounted by MOUNT_DEG, turned by HEADING_DEG, plus white noise."""
    tr = run.attitude["truth"]
    t, q = tr["t"].to_numpy(), tr[["qw", "qx", "qy", "qz"]].to_numpy()
    qm = quat_from_euler_zyx(*(math.radians(a) for a in MOUNT_DEG[::-1]))
    rz = quat_from_euler_zyx(math.radians(HEADING_DEG), 0.0, 0.0)
    noise = quat_from_rotvec(np.random.default_rng(seed).normal(scale=math.radians(noise_deg), size=(t.size, 3)))
    return quat_multiply(quat_multiply(rz, quat_multiply(quat_interp(t, q, t - TAU_S), qm)), noise)


@pytest.mark.parametrize(("profile", "duration"), [("static", None), ("mission", 600.0)])
def test_alignment_recovers_known_offsets(profile: str, duration: float | None):
    run = simulate(profile, seed=3, duration_s=duration).run
    t = run.attitude["truth"]["t"].to_numpy()
    run.attitude["est"] = _table(t, _offset_estimate(run))
    with pytest.warns(AhrsrefWarning, match="not scored"):  # the delayed estimate starts with NaN rows
        res = score(run, "est", "truth", {"time", "mount", "heading"})
    a = res.alignment
    assert abs(a.time_offset_s - TAU_S) < 0.005, a.time_offset_s
    assert np.abs(np.array(a.mount_rpy_deg) - np.array(MOUNT_DEG)).max() < 0.1, a.mount_rpy_deg
    assert abs(a.heading_offset_deg - HEADING_DEG) < 0.1, a.heading_offset_deg
    # the same scores as with the true offsets removed
    from ahrsref.eval import align as al

    true = Alignment(time_offset_s=TAU_S, mount_rpy_deg=MOUNT_DEG, heading_offset_deg=HEADING_DEG)
    with pytest.warns(AhrsrefWarning, match="not scored"):
        res_true = score(run, "est", "truth")
    q_ref = al.apply(true, t, t, run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy())
    from ahrsref.eval.metrics import all_stats, errors_deg

    err = errors_deg(res_true.q_est, q_ref)
    ok = np.isfinite(q_ref).all(axis=1)
    ref_stats = all_stats(err, ok)
    for k in ("roll", "pitch", "heading", "total"):
        for s in ("rms", "max_abs", "mean"):
            assert abs(res.stats[k][s] - ref_stats[k][s]) < 0.05, (k, s, res.stats[k][s], ref_stats[k][s])


def _level_run(yaw_deg: np.ndarray, roll_deg: float = 10.0) -> tuple[Run, np.ndarray, np.ndarray]:
    run = simulate("static", seed=1, duration_s=20.0).run
    t = run.attitude["truth"]["t"].to_numpy()[: yaw_deg.size]
    q = quat_from_euler_zyx(np.radians(yaw_deg), 0.0, math.radians(roll_deg))
    return run, t, q


def test_constant_roll_error():
    yaw = np.linspace(-170.0, 170.0, 2000)
    run, t, q_ref = _level_run(yaw)
    q_est = quat_multiply(q_ref, quat_from_euler_zyx(0.0, 0.0, math.radians(1.0)))  # 1 deg of body roll
    run.attitude = {"ref": _table(t, q_ref), "est": _table(t, q_est)}
    s = score(run, "est", "ref").stats
    assert abs(s["roll"]["mean"] - 1.0) < 1e-9 and s["roll"]["std"] < 1e-9
    assert abs(s["heading"]["max_abs"]) < 1e-9 and abs(s["pitch"]["max_abs"]) < 1e-9
    assert abs(s["inclination"]["mean"] - 1.0) < 1e-9 and abs(s["total"]["mean"] - 1.0) < 1e-9


def test_heading_wrap():
    yaw_ref = np.full(500, 179.5)
    run, t, q_ref = _level_run(yaw_ref, roll_deg=0.0)
    q_est = quat_from_euler_zyx(np.full(500, math.radians(-179.5)), 0.0, 0.0)
    run.attitude = {"ref": _table(t, q_ref), "est": _table(t, q_est)}
    s = score(run, "est", "ref").stats
    assert abs(s["heading"]["mean"] - 1.0) < 1e-9 and abs(s["total"]["mean"] - 1.0) < 1e-9


def test_reference_nan_gaps_scored_on_valid_samples_only():
    yaw = np.linspace(0.0, 90.0, 2000)
    run, t, q_ref = _level_run(yaw)
    q_est = quat_multiply(quat_from_euler_zyx(math.radians(2.0), 0.0, 0.0), q_ref)  # 2 deg of heading
    q_gap = q_ref.copy()
    q_gap[500:800] = np.nan  # tracking lost for 3 s
    run.attitude = {"ref": _table(t, q_gap), "est": _table(t, q_est)}
    with pytest.warns(AhrsrefWarning, match="300 of 2000 est samples not scored"):
        res = score(run, "est", "ref")
    assert res.samples == 2000 - 300  # the valid samples either side of the gap bound it and are kept
    assert abs(res.stats["heading"]["mean"] - 2.0) < 1e-9 and res.stats["heading"]["std"] < 1e-9
    assert not res.mask[500:800].any()


def test_outputs_recording_and_evo_zip(tmp_path: Path):
    import rerun.chunk as rc

    from ahrsref.eval.report import write_outputs

    run = simulate_run("fms", seed=4, duration_s=60.0).run
    res = score(run, "ekf", "truth")
    files = {p.name for p in write_outputs(res, tmp_path / "out")}
    assert {"metrics.json", "details.json", "report.md", "report.html", "recording.rrd", "ekf_vs_truth.zip",
            "errors_time.png", "errors_hist.png", "attitude_time.png"} <= files
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert set(metrics) == {"estimate", "reference", "samples", "alignment", "errors_deg", "spec"}
    assert set(metrics["errors_deg"]) == {"roll", "pitch", "heading", "inclination", "total"}
    assert set(metrics["errors_deg"]["roll"]) == {"mean", "mean_abs", "std", "rms", "max_abs", "p95_abs"}
    assert metrics["alignment"] == {"time_offset_s": 0.0, "mount_rpy_deg": [0.0, 0.0, 0.0],
                                    "heading_offset_deg": 0.0}
    assert "data:image/png;base64," in (tmp_path / "out" / "report.html").read_text()
    # the recording, read back
    reader = rc.RrdReader(str(tmp_path / "out" / "recording.rrd"))
    found: dict[str, pd.DataFrame] = {}
    for chunk in reader.stream():
        found.setdefault(str(chunk.entity_path), chunk.to_record_batch().to_pandas())
    for ent in ("/world/estimate", "/world/reference", "/errors/roll", "/errors/heading", "/angles/estimate/roll"):
        assert ent in found, sorted(found)
    roll = found["/errors/roll"]
    vals = np.array([v[0] for v in roll["Scalars:scalars"]])
    np.testing.assert_allclose(vals, res.errors_deg["roll"][: vals.size], atol=1e-9)
    quats = np.stack(found["/world/estimate"]["Transform3D:quaternion"].map(lambda v: np.asarray(v[0])).to_list())
    np.testing.assert_allclose(quats[:, [3, 0, 1, 2]], res.q_est[: quats.shape[0]], atol=1e-6)
    # evo's result zip
    with zipfile.ZipFile(tmp_path / "out" / "ekf_vs_truth.zip") as z:
        assert {"info.json", "stats.json", "error_array.npz", "timestamps.npz"} <= set(z.namelist())
        stats = json.loads(z.read("stats.json"))
        import io

        arr = np.load(io.BytesIO(z.read("error_array.npz")))
    assert abs(stats["rmse"] - metrics["errors_deg"]["total"]["rms"]) < 1e-9
    assert arr.shape == (metrics["samples"],)


def test_score_command_single_and_several_runs(tmp_path: Path, capsys):
    for seed in (1, 2):
        write_run(simulate_run("fms", seed=seed, duration_s=40.0).run, tmp_path / f"r{seed}")
    assert main(["--quiet", "score", str(tmp_path / "r1"), "--estimate", "ekf", "--reference", "truth",
                 "--align", "heading", "--out", str(tmp_path / "one")]) == 0
    out = capsys.readouterr().out
    assert "ekf against truth" in out and "spec" in out
    m = json.loads((tmp_path / "one" / "metrics.json").read_text())
    assert m["alignment"]["time_offset_s"] == 0.0 and m["alignment"]["heading_offset_deg"] != 0.0
    assert main(["--quiet", "score", str(tmp_path / "r1"), str(tmp_path / "r2"), "--estimate", "ekf",
                 "--reference", "truth", "--out", str(tmp_path / "two")]) == 0
    assert (tmp_path / "two" / "r1" / "metrics.json").is_file() and (tmp_path / "two" / "r2" / "report.md").is_file()
    summary = pd.read_csv(tmp_path / "two" / "summary.csv")
    assert list(summary["run"]) == ["sim-fms-I-seed1", "sim-fms-I-seed2"]
    assert "mean" in capsys.readouterr().out


@pytest.mark.parametrize(("extra", "match"), [
    (["--estimate", "nope", "--reference", "truth"], "no attitude table 'nope' (the run has: ekf, truth)"),
    (["--estimate", "ekf", "--reference", "truth", "--align", "time,spin"], "unknown spin"),
    (["--estimate", "ekf", "--reference", "truth", "--spec", "roll_pitch=x"], "expected a number of degrees"),
    (["--estimate", "ekf", "--reference", "truth", "--spec", "yaw=3"], "unknown limit 'yaw'"),
])
def test_score_bad_input_exit_2(tmp_path: Path, capsys, extra: list[str], match: str):
    write_run(simulate_run("fms", seed=1, duration_s=10.0).run, tmp_path / "r")
    assert main(["--quiet", "score", str(tmp_path / "r"), *extra, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert not (tmp_path / "o").exists()


def test_short_constant_and_bad_cases(tmp_path: Path, capsys):
    """Fixes from review: a 5-sample estimate, a constant error (its histogram), a
    constant reference with --align time (no fake offset), an infinite limit."""
    from ahrsref.eval.report import write_outputs

    run = simulate("fms", seed=4, duration_s=30.0).run
    tr = run.attitude["truth"]
    t, q = tr["t"].to_numpy(), tr[["qw", "qx", "qy", "qz"]].to_numpy()
    run.attitude = {"truth": tr, "short": _table(t[1000:1005], q[1000:1005]),
                    "turned": _table(t, quat_multiply(quat_from_euler_zyx(math.radians(5.0), 0.0, 0.0), q)),
                    "still": _table(t, np.tile(q[0], (t.size, 1)))}
    assert score(run, "short", "truth").samples == 5
    res = score(run, "turned", "truth")
    assert abs(res.stats["heading"]["mean"] - 5.0) < 1e-9
    write_outputs(res, tmp_path / "o")  # the constant error's histogram draws
    r2 = score(run, "truth", "still", {"time"})
    assert r2.alignment.time_offset_s == 0.0 and any("time offset not estimated" in n for n in r2.alignment.notes)
    write_run(simulate_run("fms", seed=1, duration_s=10.0).run, tmp_path / "r")
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--spec", "roll_pitch=inf", "--out", str(tmp_path / "x")]) == 2
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--out", str(tmp_path / "r" / "attitude")]) == 2
    assert "inside the run folder" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--out", str(tmp_path / "afile")]) == 2
    assert (tmp_path / "afile").read_text() == "x"
