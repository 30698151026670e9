"""ahrsref: offline reference attitude for MEMS AHRS runs, and scoring against it.

Subpackages: `ahrsref.datasets` (run folders, formats, simulator),
`ahrsref.calibration`, `ahrsref.smoother`, `ahrsref.eval`, `ahrsref.filters`;
modules `ahrsref.geometry` and `ahrsref.cli`.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ahrsref")
except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0+unknown"

__all__ = ["__version__"]
