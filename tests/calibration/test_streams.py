"""The prepared streams: interval gyro, calibrated field at the IMU times, coverage, forward speed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ahrsref.calibration.model import Calibration
from ahrsref.calibration.streams import prepare_streams
from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning, InputError


def _run(meta: dict | None = None, mag_t: np.ndarray | None = None) -> Run:
    t = np.arange(0.0, 10.0, 0.01)
    g = np.column_stack([t, 2 * t, 3 * t])
    imu = pd.DataFrame({"t": t, "gx": g[:, 0], "gy": g[:, 1], "gz": g[:, 2], "ax": 0.0, "ay": 0.0, "az": -9.8})
    tm = np.arange(0.0, 10.0, 0.05) if mag_t is None else mag_t
    mag = pd.DataFrame({"t": tm, "mx": 20.0 + tm, "my": 0.0 * tm, "mz": 40.0 + 0 * tm})
    return Run(imu=imu, meta={"name": "r", "body_frame": "FRD", **(meta or {})}, mag=mag,
               aiding={"speed": pd.DataFrame({"t": [0.0, 10.0], "speed_m_s": [1.0, 3.0]})})


def test_streams_apply_the_calibration_and_the_sample_rule():
    run = _run({"gyro_sample_covers": "previous_interval", "magnetic": {"declination_deg": 4.0}})
    cal = Calibration(hard_iron_ut=np.array([1.0, 0.0, 0.0]), soft_iron=np.diag([2.0, 1.0, 0.5]))
    s = prepare_streams(run, cal)
    np.testing.assert_allclose(s.omega_b_rad_s[:-1], run.omega_b_rad_s[1:])  # sample k+1 covers [t_k, t_k+1]
    t = s.t_s
    inside = t <= 9.95  # the last field sample; beyond it the interpolation holds it
    np.testing.assert_allclose(s.mag_b_ut[inside, 0], 2.0 * (20.0 + t[inside] - 1.0), atol=1e-9)
    np.testing.assert_allclose(s.mag_b_ut[:, 2], 20.0, atol=1e-12)
    assert s.mag_covered.all() and s.magnetic.declination_deg == 4.0
    assert s.speed is not None and s.speed.source == "aiding/speed"
    np.testing.assert_allclose(s.speed.speed_m_s, 1.0 + 0.2 * t)
    np.testing.assert_allclose(s.speed.rate_m_s2, 0.2)
    assert prepare_streams(run, cal, use_speed=False).speed is None


def test_sensor_frame_has_no_forward_speed_and_a_late_field_warns():
    with pytest.warns(AhrsrefWarning, match="no known forward axis"):
        assert prepare_streams(_run({"body_frame": "sensor"})).speed is None
    with pytest.warns(AhrsrefWarning, match="covers 60 %"):
        s = prepare_streams(_run(mag_t=np.arange(5.0, 10.0, 0.05)))
    assert not s.mag_covered[s.t_s < 3.9].any() and s.mag_covered[s.t_s > 5.0].all()
    with pytest.raises(InputError, match=r"magnetic\.declination_deg = 'east'"):
        prepare_streams(_run({"magnetic": {"declination_deg": "east"}}))
