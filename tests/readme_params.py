"""Regenerate README.md's parameter tables from the declarations (not a test).

Usage: ``python tests/readme_params.py`` rewrites the text between each pair of
``<!-- params:NAME -->`` / ``<!-- /params:NAME -->`` markers with
`ahrsref.config.param_table` of that block's dataclass; tests/test_readme.py
checks the README equals what this writes.
"""

from __future__ import annotations

import re
from pathlib import Path

from ahrsref.config import param_table
from ahrsref.datasets.sensor_model import SensorModel
from ahrsref.filters.params import EkfParams
from ahrsref.smoother.params import SmootherParams

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS: dict[str, type] = {"sensor": SensorModel, "smoother": SmootherParams, "ekf": EkfParams}


def render(text: str) -> str:
    """``text`` with every parameter block regenerated (ValueError if a block's markers are missing)."""
    for name, cls in BLOCKS.items():
        pattern = re.compile(rf"(<!-- params:{name} -->\n).*?(<!-- /params:{name} -->)", re.S)
        if len(pattern.findall(text)) != 1:
            raise ValueError(f"README.md: expected one <!-- params:{name} --> ... <!-- /params:{name} --> block")
        text = pattern.sub(lambda m, cls=cls: m.group(1) + "\n" + param_table(cls) + "\n" + m.group(2), text)
    return text


if __name__ == "__main__":
    old = README.read_text(encoding="utf-8")
    new = render(old)
    if new != old:
        README.write_text(new, encoding="utf-8")
    print(f"{README}: {'rewritten' if new != old else 'already up to date'}")
