"""Magnetometer fits: hard and soft iron from a full sphere, the constrained fits, the
automatic choice, vehicle-like (poor) coverage, spikes and diverged fits, the plane fit."""

from __future__ import annotations

import numpy as np
import pytest

from ahrsref.calibration import calibrate_mag
from ahrsref.datasets.simulate import SensorModel, simulate


def raw_field(run) -> np.ndarray:
    return run.mag[["mx", "my", "mz"]].to_numpy()


def test_full_sphere_recovers_hard_and_soft_iron(sim):
    run = sim("tumble", 4).run
    truth = run.meta["simulation"]
    cal = calibrate_mag(raw_field(run))
    assert cal.coverage == "good" and cal.fit == "full"
    assert np.abs(cal.hard_iron_ut - np.asarray(truth["hard_iron_uT"])).max() < 0.5
    assert cal.residual_pct <= 1.0
    soft = np.asarray(truth["soft_iron"])
    np.testing.assert_allclose(cal.soft_iron, soft / np.linalg.det(soft) ** (1 / 3), atol=0.01)
    # the field itself: |S (raw - h)| is the simulated 50 uT up to det(S) = 1
    assert abs(cal.field_norm_ut - 50.0 * np.linalg.det(soft) ** (-1 / 3)) < 0.5


@pytest.mark.parametrize("fit", ["sphere", "diag", "full"])
def test_constrained_fits(sim, fit: str):
    run = sim("tumble", 5).run
    cal = calibrate_mag(raw_field(run), fit)
    assert cal.fit == fit
    off = cal.soft_iron - np.diag(np.diag(cal.soft_iron))
    if fit == "sphere":
        np.testing.assert_allclose(cal.soft_iron, np.eye(3))
    if fit in ("sphere", "diag"):
        assert np.abs(off).max() == 0.0
    assert np.allclose(cal.soft_iron, cal.soft_iron.T) and abs(np.linalg.det(cal.soft_iron) - 1) < 1e-9
    # a symmetric soft iron of a few percent: the full fit's residual is the noise, the others' are not
    assert (cal.residual_pct < 1.0) == (fit == "full"), cal.residual_pct


def test_auto_takes_sphere_without_soft_iron():
    ident = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    run = simulate("tumble", seed=6, sensor=SensorModel(soft_iron_distortion=ident)).run
    cal = calibrate_mag(raw_field(run))
    assert cal.fit == "sphere"
    assert np.abs(cal.hard_iron_ut - np.array([12.0, -7.0, 4.0])).max() < 0.5


@pytest.mark.parametrize("profile", ["static", "mission"])
def test_vehicle_like_coverage_is_poor_and_z_is_not_trusted(sim, profile: str):
    """Yaw all round, tilt within +-10 deg: the thin direction is body z."""
    run = sim(profile, 3, 600.0).run
    for fit in ("auto", "full"):
        cal = calibrate_mag(raw_field(run), fit)
        assert cal.coverage == "poor" and cal.fit == "plane"
        assert cal.unobserved_axis is not None and abs(cal.unobserved_axis[2]) > 0.99
        assert cal.hard_iron_sigma_ut[2] >= 10.0  # not reported as measured
        js = cal.to_json()
        assert js["coverage"] == "poor" and "hard_iron_unobserved_axis" in js
    assert any("not used" in n for n in calibrate_mag(raw_field(run), "full").notes)


def test_spikes_are_dropped_and_diverged_fits_never_reported(sim):
    run = sim("tumble", 3).run
    raw = raw_field(run).copy()
    raw[[100, 5000, 9000], 0] = 1e4  # three wild samples
    with pytest.warns(Warning, match="3 spike samples dropped"):
        cal = calibrate_mag(raw)
    assert cal.fit == "full" and np.abs(cal.hard_iron_ut - np.array([12.0, -7.0, 4.0])).max() < 0.5
    # a noisy 30 deg arc must not pass as coverage of the sphere, nor give a wild hard iron
    rng = np.random.default_rng(0)
    yaw = np.radians(np.linspace(0.0, 30.0, 6000))
    arc = np.column_stack([25 * np.cos(yaw), 25 * np.sin(yaw), np.full(yaw.size, 43.3)]) + np.array([12.0, -7.0, 4.0])
    arc += rng.normal(scale=1.0, size=arc.shape)
    c = calibrate_mag(arc)
    assert c.coverage == "poor" and np.isfinite(c.hard_iron_ut).all() and np.linalg.norm(c.hard_iron_ut) < 100


def test_plane_soft_iron_keeps_the_horizontal_field_size(sim):
    """Level yaw-only turns: the plane fit's soft iron has det 1 (its scale is not seen)."""
    run = sim("static", 3, 600.0).run
    cal = calibrate_mag(raw_field(run))
    assert cal.fit == "plane" and abs(np.linalg.det(cal.soft_iron) - 1.0) < 1e-6
