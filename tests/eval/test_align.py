"""Alignment: known time, mount and heading offsets recovered, and the scores the same as with
the true offsets removed."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning
from ahrsref.eval import align as al
from ahrsref.eval.align import Alignment
from ahrsref.eval.metrics import all_stats, errors_deg
from ahrsref.eval.score import score
from ahrsref.geometry import quat_from_euler_zyx, quat_from_rotvec, quat_interp, quat_multiply

TAU_S, MOUNT_DEG, HEADING_DEG = 0.137, (1.5, -0.8, 2.0), 4.0


def offset_estimate(run: Run, noise_deg: float = 0.05, seed: int = 1) -> np.ndarray:
    """truth delayed by TAU_S, mounted by MOUNT_DEG, turned by HEADING_DEG, plus white noise."""
    tr = run.attitude["truth"]
    t, q = tr["t"].to_numpy(), tr[["qw", "qx", "qy", "qz"]].to_numpy()
    qm = quat_from_euler_zyx(*(math.radians(a) for a in MOUNT_DEG[::-1]))
    rz = quat_from_euler_zyx(math.radians(HEADING_DEG), 0.0, 0.0)
    noise = quat_from_rotvec(np.random.default_rng(seed).normal(scale=math.radians(noise_deg), size=(t.size, 3)))
    return quat_multiply(quat_multiply(rz, quat_multiply(quat_interp(t, q, t - TAU_S), qm)), noise)


@pytest.mark.parametrize(("profile", "duration"), [("static", None), ("mission", 600.0)])
def test_alignment_recovers_known_offsets(sim, table, profile: str, duration: float | None):
    run = copy.deepcopy(sim(profile, 3, duration).run)
    t = run.attitude["truth"]["t"].to_numpy()
    run.attitude["est"] = table(t, offset_estimate(run))
    with pytest.warns(AhrsrefWarning, match="not scored"):  # the delayed estimate starts with NaN rows
        res = score(run, "est", "truth", {"time", "mount", "heading"})
    a = res.alignment
    assert abs(a.time_offset_s - TAU_S) < 0.005, a.time_offset_s
    assert np.abs(np.array(a.mount_rpy_deg) - np.array(MOUNT_DEG)).max() < 0.1, a.mount_rpy_deg
    assert abs(a.heading_offset_deg - HEADING_DEG) < 0.1, a.heading_offset_deg
    # the same scores as with the true offsets removed
    true = Alignment(time_offset_s=TAU_S, mount_rpy_deg=MOUNT_DEG, heading_offset_deg=HEADING_DEG)
    with pytest.warns(AhrsrefWarning, match="not scored"):
        res_true = score(run, "est", "truth")
    q_ref = al.apply(true, t, t, run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy())
    err = errors_deg(res_true.q_est, q_ref)
    ok = np.isfinite(q_ref).all(axis=1)
    ref_stats = all_stats(err, ok)
    for k in ("roll", "pitch", "heading", "total"):
        for s in ("rms", "max_abs", "mean"):
            assert abs(res.stats[k][s] - ref_stats[k][s]) < 0.05, (k, s, res.stats[k][s], ref_stats[k][s])


def test_lagged_dots_equal_the_direct_sums():
    """The FFT correlation of the time-offset search against the sum it replaces."""
    rng = np.random.default_rng(11)
    a, b = rng.normal(size=997), rng.normal(size=997 + 60)
    direct = [float(np.dot(a, b[k:k + a.size])) for k in range(61)]
    np.testing.assert_allclose(al._lagged_dots(a, b, 60), direct, rtol=0, atol=1e-9)


def test_in_threads_returns_in_order_and_raises():
    assert al.in_threads(lambda: 1, lambda: 2, lambda: 3) == [1, 2, 3]
    assert al.in_threads(lambda: 5) == [5]

    def boom() -> None:
        raise ValueError("from a thread")

    with pytest.raises(ValueError, match="from a thread"):
        al.in_threads(lambda: 1, boom)
