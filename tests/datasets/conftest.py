"""A small simulated run (with its EKF table) and a fresh run folder of it per test."""

from __future__ import annotations

from pathlib import Path

import pytest

from ahrsref.datasets.run import Run, write_run


@pytest.fixture(scope="session")
def small_run(sim) -> Run:
    """Read only (the session's cached simulation)."""
    return sim("fms", 7, 20.0, ekf=True).run


@pytest.fixture
def run_dir(tmp_path: Path, small_run: Run) -> Path:
    return write_run(small_run, tmp_path / "run")

