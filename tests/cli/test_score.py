"""`ahrsref score`: its argument parsing; one run and several (a summary); bad input, an
infinite limit and output folders that would hide data refused with exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from ahrsref.cli import main
from ahrsref.cli.score import parse_align, parse_spec
from ahrsref.datasets.run import write_run
from ahrsref.errors import InputError


def test_spec_and_align():
    assert parse_spec("roll_pitch=0.5,heading=2") == (0.5, 2.0)
    assert parse_spec("heading=4") == (1.0, 4.0)
    assert parse_align("time, heading") == {"time", "heading"} and parse_align(None) == set()
    for bad, match in (("yaw=3", "unknown limit 'yaw'"), ("heading=x", "expected a number of degrees"),
                       ("heading=-1", "expected a positive number")):
        with pytest.raises(InputError, match=match):
            parse_spec(bad)
    with pytest.raises(InputError, match="unknown spin"):
        parse_align("time,spin")


def test_score_command_single_and_several_runs(sim, tmp_path: Path, capsys):
    for seed in (1, 2):
        write_run(sim("fms", seed, 40.0, ekf=True).run, tmp_path / f"r{seed}")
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
def test_score_bad_input_exit_2(sim, tmp_path: Path, capsys, extra: list[str], match: str):
    write_run(sim("fms", 1, 10.0, ekf=True).run, tmp_path / "r")
    assert main(["--quiet", "score", str(tmp_path / "r"), *extra, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert not (tmp_path / "o").exists()


def test_infinite_limit_and_outputs_that_would_hide_data(sim, tmp_path: Path, capsys):
    """Fixes from review: an infinite limit, --out inside the run folder, --out a file
    (the short and constant cases: tests/eval/test_score.py)."""
    write_run(sim("fms", 1, 10.0, ekf=True).run, tmp_path / "r")
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--spec", "roll_pitch=inf", "--out", str(tmp_path / "x")]) == 2
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--out", str(tmp_path / "r" / "attitude")]) == 2
    assert "inside the run folder" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["--quiet", "score", str(tmp_path / "r"), "--estimate", "ekf", "--reference", "truth",
                 "--out", str(tmp_path / "afile")]) == 2
    assert (tmp_path / "afile").read_text() == "x"


def test_relative_smoothed_heading_is_aligned_with_a_warning(sim, tmp_path: Path, capsys):
    d = write_run(sim("fms", 3, ekf=True).run, tmp_path / "run")  # 180 s: see test_six_axis.py on 60-80 s
    (d / "mag.parquet").unlink()
    assert main(["--quiet", "smooth", str(d)]) == 0
    capsys.readouterr()
    assert main(["--quiet", "score", str(d), "--estimate", "ekf", "--reference", "smoothed",
                 "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "relative heading" in err and "heading alignment is required and was applied" in err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert abs(m["alignment"]["heading_offset_deg"]) > 1.0  # the sim's true heading is not 0 at the start
    assert m["errors_deg"]["heading"]["rms"] < 1.0
    assert "relative heading" in (tmp_path / "out" / "report.md").read_text()


def test_several_runs_are_written_all_or_nothing(sim, tmp_path: Path, capsys, monkeypatch):
    """A failure at the summary (the last write) leaves the earlier score's folder as it was:
    no run's new outputs beside the old summary, no folder where there was none."""
    import ahrsref.pipelines.score as pipeline

    for seed in (1, 2):
        write_run(sim("fms", seed, 20.0, ekf=True).run, tmp_path / f"r{seed}")
    argv = ["--quiet", "score", str(tmp_path / "r1"), str(tmp_path / "r2"), "--reference", "truth"]
    out = tmp_path / "two"
    assert main([*argv, "--estimate", "ekf", "--out", str(out)]) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def full_disk(_results, folder: Path):  # the disk fills while summary.csv's temporary is written
        from ahrsref.atomic import atomic_file

        with atomic_file(folder / "summary.csv") as tmp:
            raise OSError(28, "No space left on device", str(tmp))

    monkeypatch.setattr(pipeline, "write_summary", full_disk)
    capsys.readouterr()
    assert main([*argv, "--estimate", "truth", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{out / 'summary.csv'}: No space left" in err, err  # not the temporary
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before  # truth_vs_truth outputs of r1 and r2 were not left in
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    assert main([*argv, "--estimate", "truth", "--out", str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()
