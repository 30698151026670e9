"""Magnetometer hard/soft iron and inertial sensor calibration (issue 4: not yet built)."""
