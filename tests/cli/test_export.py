"""`ahrsref export tum`: a TUM file that reads back as the run's table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ahrsref.cli import main
from ahrsref.datasets.run import read_run
from ahrsref.datasets.tum import read_tum


def test_export_tum_round_trip(tmp_path: Path):
    assert main(["simulate", "static", "--duration", "20", "--out", str(tmp_path / "r"), "-q"]) == 0
    assert main(["export", "tum", str(tmp_path / "r"), "truth", "--out", str(tmp_path / "t.tum")]) == 0
    lines = (tmp_path / "t.tum").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines[1].split()) == 8
    back = read_tum(tmp_path / "t.tum")
    truth = read_run(tmp_path / "r").attitude["truth"]
    np.testing.assert_allclose(back.t, truth.t, atol=1e-9)
    np.testing.assert_allclose(back[["qw", "qx", "qy", "qz"]], truth[["qw", "qx", "qy", "qz"]], atol=1e-11)
