"""Shared fixtures: the BROAD data folder (skip when absent) and small simulated runs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("AHRSREF_SHARED", REPO.parent / "shared"))
BROAD_DIR = SHARED / "data" / "broad"


@pytest.fixture(scope="session")
def broad_dir() -> Path:
    if not BROAD_DIR.is_dir() or not any(BROAD_DIR.glob("*.hdf5")):
        pytest.skip(f"BROAD data not found at {BROAD_DIR}")
    return BROAD_DIR


@pytest.fixture(scope="session")
def fms_sim():
    from ahrsref.datasets.simulate import simulate

    return simulate("fms", seed=3)
