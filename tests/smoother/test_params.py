"""Smoother parameters from a TOML file: values read, each bad value one clear InputError."""

from __future__ import annotations

from pathlib import Path

import pytest

from ahrsref.calibration.model import load_calibration
from ahrsref.errors import InputError
from ahrsref.smoother import load_params


def test_params_file(tmp_path: Path):
    (tmp_path / "p.toml").write_text("gyro_scale_error = 0.0\nhard_iron_rounds = 1\nkeyframe_rate_hz = 20\n"
                                     "use_speed = false\n")
    p = load_params(tmp_path / "p.toml")
    assert p.gyro_scale_error == 0.0 and p.hard_iron_rounds == 1 and p.keyframe_rate_hz == 20 and not p.use_speed
    for bad, match in (("keyframe_rate_hz = 0", "keyframe_rate_hz = 0, expected a positive number"),
                       ("hard_iron_rounds = -1", "expected a number >= 0"),
                       ("use_speed = 1", "expected true or false"),
                       ("gyro_noise_rad_s_rthz = 'x'", "expected a number")):
        (tmp_path / "b.toml").write_text(bad + "\n")
        with pytest.raises(InputError, match=match):
            load_params(tmp_path / "b.toml")


def test_mag_states_param_checked(tmp_path: Path):
    (tmp_path / "p.toml").write_text('mag_states = "maybe"\n')
    with pytest.raises(InputError, match="mag_states = 'maybe', expected one of auto, on, off"):
        load_params(tmp_path / "p.toml")
    (tmp_path / "p.toml").write_text('mag_states = "off"\n')
    assert load_params(tmp_path / "p.toml").mag_states == "off"


def test_calibration_coverage_checked(tmp_path: Path):
    """The calibration's coverage, which the mag_states rule reads (belongs in tests/calibration/test_model.py)."""
    (tmp_path / "c.json").write_text('{"mag": {"hard_iron_uT": [0, 0, 0], "coverage": "fair"}}')
    with pytest.raises(InputError, match=r"mag\.coverage 'fair', expected"):
        load_calibration(tmp_path / "c.json")
