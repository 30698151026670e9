"""Error metrics on analytic cases: a constant body roll, heading across the +-180 deg wrap."""

from __future__ import annotations

import math

import numpy as np

from ahrsref.eval.score import score
from ahrsref.geometry import quat_from_euler_zyx, quat_multiply


def test_constant_roll_error(level_run, table):
    yaw = np.linspace(-170.0, 170.0, 2000)
    run, t, q_ref = level_run(yaw)
    q_est = quat_multiply(q_ref, quat_from_euler_zyx(0.0, 0.0, math.radians(1.0)))  # 1 deg of body roll
    run.attitude = {"ref": table(t, q_ref), "est": table(t, q_est)}
    s = score(run, "est", "ref").stats
    assert abs(s["roll"]["mean"] - 1.0) < 1e-9 and s["roll"]["std"] < 1e-9
    assert abs(s["heading"]["max_abs"]) < 1e-9 and abs(s["pitch"]["max_abs"]) < 1e-9
    assert abs(s["inclination"]["mean"] - 1.0) < 1e-9 and abs(s["total"]["mean"] - 1.0) < 1e-9


def test_heading_wrap(level_run, table):
    yaw_ref = np.full(500, 179.5)
    run, t, q_ref = level_run(yaw_ref, roll_deg=0.0)
    q_est = quat_from_euler_zyx(np.full(500, math.radians(-179.5)), 0.0, 0.0)
    run.attitude = {"ref": table(t, q_ref), "est": table(t, q_est)}
    s = score(run, "est", "ref").stats
    assert abs(s["heading"]["mean"] - 1.0) < 1e-9 and abs(s["total"]["mean"] - 1.0) < 1e-9


def test_moving_mean_equals_convolution():
    from ahrsref.eval.metrics import _moving_mean

    rng = np.random.default_rng(2)
    for n, k in ((1000, 100), (50, 50), (7, 3), (10, 1), (101, 4)):
        x = rng.normal(size=n)
        np.testing.assert_allclose(_moving_mean(x, k), np.convolve(x, np.ones(k) / k, mode="same"), atol=1e-12)
