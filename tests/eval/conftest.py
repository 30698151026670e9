"""Attitude tables from arrays, and a level run with a yaw sweep, for the scoring tests."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest

from ahrsref.datasets.run import Run
from ahrsref.geometry import quat_from_euler_zyx


def _table(t: np.ndarray, q: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"t": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]})


@pytest.fixture(scope="session")
def table() -> Callable[[np.ndarray, np.ndarray], pd.DataFrame]:
    """``table(t, q_wxyz)``: an attitude table (t, qw, qx, qy, qz)."""
    return _table


@pytest.fixture
def level_run(sim) -> Callable[..., tuple[Run, np.ndarray, np.ndarray]]:
    """``level_run(yaw_deg, roll_deg=10.0) -> (run, t, q)``: a copy of a 20 s static run (its
    attitude tables free to replace), its first ``yaw_deg.size`` times and the attitude of that
    yaw at that roll."""

    def make(yaw_deg: np.ndarray, roll_deg: float = 10.0) -> tuple[Run, np.ndarray, np.ndarray]:
        run = copy.deepcopy(sim("static", 1, 20.0).run)
        t = run.attitude["truth"]["t"].to_numpy()[: yaw_deg.size]
        q = quat_from_euler_zyx(np.radians(yaw_deg), 0.0, math.radians(roll_deg))
        return run, t, q

    return make
