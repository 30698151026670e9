"""The score command's argument parsing."""

from __future__ import annotations

import pytest

from ahrsref.cli.score import parse_align, parse_spec
from ahrsref.errors import InputError


def test_spec_and_align():
    assert parse_spec("roll_pitch=0.5,heading=2") == (0.5, 2.0)
    assert parse_spec("heading=4") == (1.0, 4.0)
    assert parse_align("time, heading") == {"time", "heading"} and parse_align(None) == set()
    for bad, match in (("yaw=3", "unknown limit 'yaw'"), ("heading=x", "expected a number of degrees"),
                       ("heading=-1", "expected a positive number")):
        with pytest.raises(InputError, match=match):
            parse_spec(bad)
    with pytest.raises(InputError, match="unknown spin"):
        parse_align("time,spin")
