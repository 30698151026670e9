"""calibrate(): the accelerometer's not-estimable reason in the JSON, the WMM comparison."""

from __future__ import annotations

import numpy as np

from ahrsref.calibration import calibrate
from ahrsref.datasets.simulate import SensorModel, simulate


def test_accelerometer_not_estimable_says_why(sim):
    res = calibrate(sim("fms", 1).run)
    assert not res.accel.estimable and "six-position" in res.accel.reason
    assert res.to_json()["accel"] == {"estimable": False, "reason": res.accel.reason,
                                      "positions": res.accel.positions}


def test_wmm_comparison():
    """A sensor simulated with the model's own field and dip: both differences vanish."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=52.5, glon=13.4, alt=0.0, time=2026.95)
    sensor = SensorModel(field_ut=r.f / 1000.0, dip_deg=r.i)
    run = simulate("tumble", seed=8, sensor=sensor).run
    run.meta["location"] = {"lat_deg": 52.5, "lon_deg": 13.4, "alt_m": 0.0}
    run.meta["date"] = "2026-12-13"
    res = calibrate(run)
    assert res.wmm is not None and res.wmm["model"].startswith("WMM")
    soft = np.asarray(run.meta["simulation"]["soft_iron"])
    # the fit's field is the true one up to det(S) = 1
    assert abs(res.wmm["field_diff_uT"] - r.f / 1000.0 * (np.linalg.det(soft) ** (-1 / 3) - 1)) < 0.3
    assert abs(res.wmm["dip_diff_deg"]) < 0.5
