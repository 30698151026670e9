"""The typed calibration: JSON round trip, misspellings refused, the field calibrated as S (raw - h)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ahrsref.calibration.model import Calibration, as_calibration, load_calibration
from ahrsref.errors import InputError


def test_round_trip_and_apply(tmp_path: Path):
    soft = np.array([[1.1, 0.05, 0.0], [0.05, 0.95, 0.02], [0.0, 0.02, 1.0]])
    cal = Calibration(hard_iron_ut=np.array([5.0, -3.0, 2.0]), soft_iron=soft, coverage="good",
                      gyro_bias_rad_s=np.array([1e-3, -2e-3, 5e-4]))
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cal.to_json()))
    back = load_calibration(path)
    np.testing.assert_array_equal(back.hard_iron_ut, cal.hard_iron_ut)
    np.testing.assert_array_equal(back.soft_iron, soft)
    assert back.coverage == "good" and back.mag_calibrated
    raw = np.array([[30.0, 1.0, 40.0], [-10.0, 20.0, 35.0]])
    np.testing.assert_allclose(back.apply_mag(raw), (raw - [5.0, -3.0, 2.0]) @ soft.T, atol=1e-12)
    assert not as_calibration(None).mag_calibrated
    assert not Calibration(hard_iron_ut=np.zeros(3), coverage="poor").mag_calibrated


@pytest.mark.parametrize(("text", "match"), [
    ('{"mag": {"hardiron_uT": [1, 2, 3]}}', "looks like mag.'hard_iron_uT'"),
    ('{"mag": {"hard_iron_uT": [1, 2]}}', r"shape \(3,\)"),
    ('{"mag": {"soft_iron": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}}', "symmetric positive definite"),
    ('{"mag": {"coverage": "fair"}}', "expected \"good\" or \"poor\""),
    ('{"gyro_bias_rad_s": [0, "x", 0]}', "finite numbers"),
    ("[1, 2]", "expected a JSON object"),
])
def test_bad_calibrations_are_refused(tmp_path: Path, text: str, match: str):
    (tmp_path / "c.json").write_text(text)
    with pytest.raises(InputError, match=match):
        load_calibration(tmp_path / "c.json")
