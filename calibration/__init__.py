"""Magnetometer hard/soft iron and inertial sensor calibration.

`calibrate` (in `ahrsref.calibration.calibrate`) returns a typed
`CalibrationResult` whose ``to_json()`` is the calibration JSON of DESIGN.md;
the fits live in `ahrsref.calibration.mag` and `ahrsref.calibration.inertial`.
"""

from ahrsref.calibration.calibrate import CalibrationResult, calibrate
from ahrsref.calibration.mag import MagCalibration, calibrate_mag

__all__ = ["CalibrationResult", "MagCalibration", "calibrate", "calibrate_mag"]
