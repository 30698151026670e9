"""The score outputs: metrics.json per DESIGN.md, the report, the plots, the rerun recording
read back and evo's result zip."""

from __future__ import annotations

import io
import json
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.eval.report import write_outputs
from ahrsref.eval.score import score


def test_outputs_recording_and_evo_zip(sim, tmp_path: Path):
    import rerun.chunk as rc

    run = sim("fms", 4, 60.0, ekf=True).run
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
    for chunk in reader.stream():  # an entity's static chunks (view coordinates) and its data apart
        df = chunk.to_record_batch().to_pandas()
        if "Scalars:scalars" in df or "Transform3D:quaternion" in df:
            found.setdefault(str(chunk.entity_path), df)
    for ent in ("/world/estimate", "/world/reference", "/errors/roll", "/errors/heading", "/angles/estimate/roll"):
        assert ent in found, sorted(found)
    roll = found["/errors/roll"]
    vals = np.array([v[0] for v in roll["Scalars:scalars"]])
    np.testing.assert_allclose(vals, res.errors_deg["roll"][: vals.size], atol=1e-9)
    quats = np.stack(found["/world/estimate"]["Transform3D:quaternion"].map(lambda v: np.asarray(v[0])).to_list())
    np.testing.assert_allclose(quats[:, [3, 0, 1, 2]], res.q_est[: quats.shape[0]], atol=1e-6)
    # evo's result zip
    with zipfile.ZipFile(tmp_path / "out" / "ekf_vs_truth.zip") as z:
        assert {"info.json", "stats.json", "error_array.npy", "timestamps.npy"} <= set(z.namelist())
        stats = json.loads(z.read("stats.json"))
        arr = np.load(io.BytesIO(z.read("error_array.npy")))
    assert abs(stats["rmse"] - metrics["errors_deg"]["total"]["rms"]) < 1e-9
    assert arr.shape == (metrics["samples"],)


def test_envelope_keeps_spikes_and_gaps():
    from ahrsref.eval.plots import envelope

    t = np.arange(100_000) * 0.01
    y = np.sin(t)
    y[12_345] = 40.0  # a one-sample spike
    y[50_000:50_200] = np.nan  # a gap of 2 s
    tt, yy = envelope(t, y, buckets=1000)
    assert tt.size == yy.size == 2000
    assert np.nanmax(yy) == 40.0
    assert np.all(np.diff(tt) >= 0)
    gap = (tt > 500.3) & (tt < 501.7)
    assert gap.any() and np.isnan(yy[gap]).all()
    assert np.nanmin(yy) == pytest.approx(-1.0, abs=1e-6)
    short_t, short_y = envelope(t[:500], y[:500], buckets=1000)
    assert short_t.size == 500  # a short series is drawn as it is
    np.testing.assert_array_equal(short_y, y[:500])


def _fails() -> None:
    from ahrsref.errors import InputError

    warnings.warn("drawn with a warning", UserWarning, stacklevel=1)
    raise InputError("bad plot input")


def _dies() -> None:
    os._exit(3)


def test_beside_gives_back_the_childs_error_and_warnings():
    import multiprocessing

    from ahrsref.errors import InputError
    from ahrsref.eval.report import _beside

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork here: the plots are drawn in this process")
    wait = _beside(_fails)
    with pytest.warns(UserWarning, match="drawn with a warning"), pytest.raises(InputError, match="bad plot input"):
        wait()
    with pytest.raises(RuntimeError, match="exit code 3"):
        _beside(_dies)()


def test_plots_written_beside_the_recording_are_real_pngs(sim, tmp_path: Path):
    run = sim("fms", 4, 60.0, ekf=True).run
    write_outputs(score(run, "ekf", "truth"), tmp_path / "out")
    for name in ("errors_time.png", "errors_hist.png", "attitude_time.png"):
        data = (tmp_path / "out" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
