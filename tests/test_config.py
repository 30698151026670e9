"""Parameter declarations (`ahrsref.config`): one rule for every parameter dataclass."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import pytest

from ahrsref.config import check_fields, declarations, load_dataclass, load_toml_dataclass, param, param_table
from ahrsref.datasets.sensor_model import SensorModel, load_sensor_model
from ahrsref.errors import InputError
from ahrsref.filters.params import EkfParams, check_params
from ahrsref.filters.params import load_params as load_ekf_params
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.params import load_params as load_smoother_params


@dataclass(frozen=True)
class Toy:
    """A small parameter set exercising every kind of field."""

    KIND: ClassVar[str] = "toy parameter"

    rate_hz: float = param(10.0, unit="Hz", lo=1.0, hi=100.0, doc="a rate")
    rounds: int = param(0, unit="rounds", lo=0, hi=5, doc="refits")
    gain: float = param(0.5, unit="-", lo=0.1, hi=1.0, zero_ok=True, doc="a gain; 0 switches it off")
    declination_deg: float = param(float("nan"), unit="deg", lo=-180.0, hi=180.0, nan_ok=True,
                                   doc="NaN: take meta's")
    mode: Literal["auto", "on", "off"] = param("auto", unit="-", doc="a switch")
    enabled: bool = param(True, unit="-", doc="a flag")
    offset_m: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m", lo=-10.0, hi=10.0, doc="a vector")

    def __post_init__(self) -> None:
        check_fields(self)


def test_nearest_key_named_with_the_file(tmp_path: Path):
    (tmp_path / "p.toml").write_text("rate_hx = 20.0\n")
    with pytest.raises(InputError, match=r"p\.toml: unknown toy parameter 'rate_hx' \(did you mean 'rate_hz'\?\)"):
        load_toml_dataclass(Toy, tmp_path / "p.toml", "toy")


def test_a_far_key_lists_the_valid_ones():
    with pytest.raises(InputError, match=r"src: unknown toy parameter 'zzz' \(valid keys: rate_hz, rounds, "):
        load_dataclass(Toy, {"zzz": 1}, "src")


@pytest.mark.parametrize("val", [2.7, 0.5, -1.5])
def test_whole_number_rule(val: float):
    with pytest.raises(InputError, match=rf"rounds = {val}, expected a whole number"):
        load_dataclass(Toy, {"rounds": val}, "src")


def test_whole_floats_become_ints_and_ints_become_floats():
    toy = load_dataclass(Toy, {"rounds": 2.0, "rate_hz": 20}, "src")
    assert toy.rounds == 2 and type(toy.rounds) is int
    assert toy.rate_hz == 20.0 and type(toy.rate_hz) is float
    assert Toy(offset_m=[1, 2, 3]).offset_m == (1.0, 2.0, 3.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(("key", "val", "match"), [
    ("rate_hz", 0, r"src: rate_hz = 0, expected a positive number, in \[1, 100\] Hz"),
    ("rate_hz", 1e3, r"rate_hz = 1000.0, expected a value in \[1, 100\] Hz"),
    ("rounds", -1, r"rounds = -1, expected a number >= 0, in \[0, 5\] rounds"),
    ("gain", 0.05, r"gain = 0.05, expected a value in 0 or \[0.1, 1\]"),
    ("rate_hz", math.inf, r"rate_hz = inf, expected a finite number"),
    ("rate_hz", math.nan, r"rate_hz = nan, expected a finite number"),
    ("rate_hz", "10", r"rate_hz = '10', expected a number"),
    ("rate_hz", True, r"rate_hz = True, expected a number"),
    ("enabled", 1, r"enabled = 1, expected true or false"),
    ("mode", "yes", r"mode = 'yes', expected one of auto, on, off"),
    ("offset_m", [1.0, 2.0], r"offset_m must be numbers of shape \(3,\)"),
    ("offset_m", [1.0, 2.0, 30.0], r"offset_m = \[1.0, 2.0, 30.0\], expected each element in \[-10, 10\] m"),
])
def test_refusals(key: str, val: object, match: str):
    with pytest.raises(InputError, match=match):
        load_dataclass(Toy, {key: val}, "src")


def test_zero_ok_and_nan_ok_accepted():
    assert load_dataclass(Toy, {"gain": 0}, "src").gain == 0.0
    assert math.isnan(Toy().declination_deg) and Toy(declination_deg=7.5).declination_deg == 7.5
    with pytest.raises(InputError, match=r"declination_deg = 200.0, expected a value in \[-180, 180\] deg"):
        Toy(declination_deg=200.0)


def test_built_from_python_is_checked_too():
    """Without __post_init__ checks these meant 'off' silently, or a ZeroDivisionError later."""
    with pytest.raises(InputError, match=r"^SmootherParams: mag_states = 'yes', expected one of auto, on, off$"):
        SmootherParams(mag_states="yes")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"^SmootherParams: keyframe_rate_hz = 0, expected a positive number"):
        SmootherParams(keyframe_rate_hz=0)
    with pytest.raises(InputError, match=r"max_iterations = 2\.7, expected a whole number"):
        SmootherParams(max_iterations=2.7)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="gslave = 'no', expected true or false"):
        dataclasses.replace(EkfParams(), gslave="no")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="soft_iron_distortion must be symmetric positive definite"):
        SensorModel(soft_iron_distortion=((1.0, 0.2, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))


def test_issue_15_parameter_crashes_refused_up_front(tmp_path: Path):
    for text, load, match in (
        ("window_s = 1e-3", load_smoother_params, r"window_s = 0.001, expected a value in \[10, 86400\] s"),
        ("max_iterations = 1e12", load_smoother_params,
         r"max_iterations = 1000000000000\.0, expected a value in \[1, 10000\] iterations"),
        ("max_iterations = 2.7", load_smoother_params, "max_iterations = 2.7, expected a whole number"),
        ("sample_rate_hz = 1e-3", load_sensor_model, r"sample_rate_hz = 0.001, expected a value in \[10, 10000\] Hz"),
    ):
        (tmp_path / "p.toml").write_text(text + "\n")
        with pytest.raises(InputError, match=rf"^{re.escape(str(tmp_path / 'p.toml'))}: {match}"):
            load(tmp_path / "p.toml")


LOADERS = {
    "smoother": (load_smoother_params, "keyframe_rate_hz", "max_iterations", "use_speed", "smoother parameter"),
    "ekf": (load_ekf_params, "gslave_rate_rad_s", "mag_update_every", "gslave", "EKF parameter"),
    "sensor": (load_sensor_model, "sample_rate_hz", None, "earth_rate", "sensor field"),
}


@pytest.mark.parametrize("which", list(LOADERS))
def test_every_loader_refuses_alike(which: str, tmp_path: Path):
    load, a_float, an_int, a_bool, kind = LOADERS[which]
    src = tmp_path / "p.toml"
    at = re.escape(str(src))
    cases = [
        (f"{a_float[:-1]} = 1.0", rf"{at}: unknown {kind} '{a_float[:-1]}' \(did you mean '{a_float}'\?\)"),
        (f"{a_float} = 'x'", rf"{at}: {a_float} = 'x', expected a number"),
        (f"{a_float} = inf", rf"{at}: {a_float} = inf, expected a finite number"),
        (f"{a_float} = nan", rf"{at}: {a_float} = nan, expected a finite number"),
        (f"{a_float} = -1.0", rf"{at}: {a_float} = -1.0, expected a positive number, in \["),
        (f"{a_float} = 1e9", rf"{at}: {a_float} = 1000000000.0, expected a value in \["),
        (f"{a_bool} = 1", rf"{at}: {a_bool} = 1, expected true or false"),
        ("[table]\nx = 1", rf"{at}: unknown {kind} 'table'"),
    ]
    if an_int is not None:
        cases.append((f"{an_int} = 2.7", rf"{at}: {an_int} = 2.7, expected a whole number"))
    for text, match in cases:
        src.write_text(text + "\n")
        with pytest.raises(InputError, match=match):
            load(src)
    src.write_text("oops =\n")
    with pytest.raises(InputError, match=rf"{at}: not valid TOML"):
        load(src)


def test_tune_grid_values_checked_by_the_same_rules():
    assert check_params({"declination_deg": float("nan"), "accel_update_every": 2.0}, "grid").accel_update_every == 2
    with pytest.raises(InputError, match=r"grid: sigma_accel_rad = 1e-12, expected a value in \[0.003, 10\] rad"):
        check_params({"sigma_accel_rad": 1e-12}, "grid")


@pytest.mark.parametrize("cls", [SmootherParams, EkfParams, SensorModel, Toy])
def test_every_field_declared_and_every_default_valid(cls: type):
    decls = declarations(cls)
    assert [d.name for d in decls] == [f.name for f in dataclasses.fields(cls)]
    assert all(d.decl.doc and d.decl.unit for d in decls)
    cls()  # the defaults pass their own checks
    table = param_table(cls).splitlines()
    assert len(table) == 2 + len(decls) and all(line.count(" | ") == 4 for line in table[2:])
