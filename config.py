"""Reading the small TOML and JSON files users give, and the parameter declarations.

Every failure becomes one `InputError` line naming the file and what is wrong.

Parameters (smoother, EKF, sensor model) are frozen dataclasses whose fields are
declared with `param`: default, unit, range and doc in one place. `check_fields`
(called from ``__post_init__``) checks a value built from Python as strictly as
`load_dataclass` / `load_toml_dataclass` check a file: an unknown key is refused
naming the nearest valid one; a bool must be a bool; an ``int`` field takes whole
numbers only (2.0 yes, 2.7 no); a number must be finite (unless its declaration
says NaN means something) and inside its declared range; a ``Literal`` field takes
one of its words; a tuple field takes numbers of the default's shape. `param_table`
renders the declarations as the README's markdown tables.
"""

from __future__ import annotations

import contextvars
import dataclasses
import difflib
import json
import math
import os
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ahrsref.errors import InputError

T = TypeVar("T")


def read_toml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The parsed TOML table of ``path`` (``what`` names the file's role in messages)."""
    src = Path(path)
    try:
        return tomllib.loads(src.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{src}: {what} file not found") from None
    except OSError as exc:  # a folder, no permission
        raise InputError(f"{src}: cannot read the {what} file ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{src}: not valid TOML ({exc})") from None
    except RecursionError:
        raise InputError(f"{src}: nested too deeply to be a {what} file") from None


def read_json_object(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The parsed JSON object of ``path``."""
    src = Path(path)
    try:
        data = json.loads(src.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{src}: {what} file not found") from None
    except OSError as exc:
        raise InputError(f"{src}: cannot read the {what} file ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{src}: not valid JSON ({exc})") from None
    except RecursionError:
        raise InputError(f"{src}: nested too deeply to be a {what} file") from None
    if not isinstance(data, dict):
        raise InputError(f"{src}: expected a JSON object")
    return data


# --------------------------------------------------------------------------- parameter declarations

_DECL = "ahrsref.param"
_SOURCE: contextvars.ContextVar[str | None] = contextvars.ContextVar("ahrsref_param_source", default=None)


@dataclass(frozen=True)
class Param:
    """One parameter's declaration: what `param` puts in the field's metadata.

    ``lo``/``hi`` bound a number (each element of a tuple) inclusively, in ``unit``;
    ``zero_ok`` accepts 0 besides [lo, hi] (0 switches the term off); ``nan_ok``
    accepts NaN (the parameter's doc says what NaN takes instead); ``choices``
    are the words of a ``Literal[...]`` field (filled from the annotation);
    ``check`` is an extra test of a tuple field's array returning what is wrong
    (or None).
    """

    unit: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    zero_ok: bool = False
    nan_ok: bool = False
    choices: tuple[str, ...] = ()
    check: Callable[[np.ndarray], str | None] | None = None


def param(default: Any, *, unit: str, doc: str, lo: float | None = None, hi: float | None = None,
          zero_ok: bool = False, nan_ok: bool = False, choices: tuple[str, ...] = (),
          check: Callable[[np.ndarray], str | None] | None = None) -> Any:
    """A dataclass field whose default, unit, range and doc are declared together.

    Use in a frozen dataclass whose ``__post_init__`` calls `check_fields`; the kind
    of value (bool, whole number, number, word, tuple of numbers) comes from the
    field's annotation (``int`` fields take whole numbers only, ``Literal[...]``
    fields one of its words, tuple fields the default's shape).
    """
    decl = Param(unit=unit, doc=" ".join(doc.split()), lo=lo, hi=hi, zero_ok=zero_ok, nan_ok=nan_ok,
                 choices=choices, check=check)
    return dataclasses.field(default=default, metadata={_DECL: decl})


@dataclass(frozen=True)
class Declared:
    """A declared field of a dataclass: its name, default, kind and `Param`."""

    name: str
    default: Any
    kind: str  # "bool" | "int" | "float" | "choice" | "array"
    decl: Param


_DECLARED: dict[type, tuple[Declared, ...]] = {}


def declarations(cls: type) -> tuple[Declared, ...]:
    """The declared fields of dataclass ``cls``, in order (each must come from `param`)."""
    if cls not in _DECLARED:
        _DECLARED[cls] = _declare(cls)
    return _DECLARED[cls]


def _declare(cls: type) -> tuple[Declared, ...]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        decl = f.metadata.get(_DECL)
        if not isinstance(decl, Param):
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with ahrsref.config.param")
        hint = hints[f.name]
        if typing.get_origin(hint) is typing.Literal:
            kind, decl = "choice", dataclasses.replace(decl, choices=tuple(typing.get_args(hint)))
        elif hint is bool:
            kind = "bool"
        elif hint is int:
            kind = "int"
        elif hint is float:
            kind = "float"
        elif typing.get_origin(hint) is tuple:
            kind = "array"
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: annotation {hint!r} has no declared kind")
        out.append(Declared(f.name, f.default, kind, decl))
    return tuple(out)


def _num(x: float) -> str:
    """``x`` in 6 significant digits with a short exponent (1e-06 -> 1e-6)."""
    text = f"{x:.6g}"
    mant, sep, exp = text.partition("e")
    return mant + sep + (str(int(exp)) if sep else "")


def _range_text(decl: Param, unit: bool = True) -> str:
    """``[lo, hi] unit`` (``0 or [lo, hi]`` with zero_ok); '' without bounds."""
    if decl.lo is None and decl.hi is None:
        return ""
    lo = "-inf" if decl.lo is None else _num(decl.lo)
    hi = "inf" if decl.hi is None else _num(decl.hi)
    text = f"[{lo}, {hi}]" + (f" {decl.unit}" if unit and decl.unit not in ("", "-") else "")
    return f"0 or {text}" if decl.zero_ok else text


def _is_number(val: Any) -> bool:
    return isinstance(val, int | float | np.integer | np.floating) and not isinstance(val, bool | np.bool_)


def _check_number(name: str, val: Any, d: Declared, src: str) -> float | int:
    """``val`` as the field's float or int, checked against the declaration."""
    decl = d.decl
    if not _is_number(val):
        raise InputError(f"{src}: {name} = {val!r}, expected a {'whole ' if d.kind == 'int' else ''}number")
    if math.isnan(val) and decl.nan_ok:
        return float("nan")
    if not math.isfinite(val):
        raise InputError(f"{src}: {name} = {val!r}, expected a finite number")
    if d.kind == "int" and int(val) != val:
        raise InputError(f"{src}: {name} = {val!r}, expected a whole number")
    lo = -math.inf if decl.lo is None else decl.lo
    hi = math.inf if decl.hi is None else decl.hi
    if not (lo <= val <= hi or (decl.zero_ok and val == 0)):
        if val <= 0 < lo and not decl.zero_ok:
            what = f"a positive number, in {_range_text(decl)}"
        elif val < 0 == lo:
            what = f"a number >= 0, in {_range_text(decl)}"
        else:
            what = f"a value in {_range_text(decl)}"
        raise InputError(f"{src}: {name} = {val!r}, expected {what}")
    return int(val) if d.kind == "int" else float(val)


def _check_array(name: str, val: Any, d: Declared, src: str) -> tuple[Any, ...]:
    """``val`` as nested tuples of floats of the default's shape, checked."""
    shape = np.shape(d.default)
    try:
        arr = np.asarray(val, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if isinstance(val, str | bytes) or arr.shape != shape or not np.isfinite(arr).all():
        raise InputError(f"{src}: {name} must be numbers of shape {shape}")
    lo = -math.inf if d.decl.lo is None else d.decl.lo
    hi = math.inf if d.decl.hi is None else d.decl.hi
    if not ((lo <= arr) & (arr <= hi)).all():
        raise InputError(f"{src}: {name} = {arr.tolist()}, expected each element in {_range_text(d.decl)}")
    if d.decl.check is not None and (problem := d.decl.check(arr)) is not None:
        raise InputError(f"{src}: {name} must be {problem}")
    return tuple(tuple(r) for r in arr.tolist()) if arr.ndim == 2 else tuple(arr.tolist())


def check_value(name: str, val: Any, d: Declared, src: str) -> Any:
    """``val`` normalised to field ``d``'s type (int -> float, list -> tuple), or InputError."""
    if d.kind == "bool":
        if not isinstance(val, bool | np.bool_):
            raise InputError(f"{src}: {name} = {val!r}, expected true or false")
        return bool(val)
    if d.kind == "choice":
        if not isinstance(val, str) or val not in d.decl.choices:
            raise InputError(f"{src}: {name} = {val!r}, expected one of {', '.join(d.decl.choices)}")
        return val
    if d.kind == "array":
        return _check_array(name, val, d, src)
    return _check_number(name, val, d, src)


def check_fields(obj: Any, src: str | None = None) -> None:
    """Check and normalise every declared field of dataclass instance ``obj`` (InputError).

    Call it from ``__post_init__``. Messages start with ``src``, else the file a
    `load_dataclass` call is reading, else the class name.
    """
    src = src or _SOURCE.get() or type(obj).__name__
    for d in declarations(type(obj)):
        val = getattr(obj, d.name)
        new = check_value(d.name, val, d, src)
        if new is not val:
            object.__setattr__(obj, d.name, new)  # frozen: normalise in place (20 -> 20.0, list -> tuple)


def nearest_key_hint(key: str, names: typing.Iterable[str]) -> str:
    """``did you mean 'NAME'?`` for the valid name nearest ``key``, else ``valid keys: ...``."""
    names = list(names)
    close = difflib.get_close_matches(str(key), names, n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}?" if close else f"valid keys: {', '.join(names)}"


def _unknown_key(cls: type, key: str, src: str) -> InputError:
    names = [d.name for d in declarations(cls)]
    kind = getattr(cls, "KIND", "field")
    return InputError(f"{src}: unknown {kind} {key!r} ({nearest_key_hint(key, names)})")


def load_dataclass(cls: type[T], mapping: Mapping[str, Any], src: str) -> T:
    """Defaults of dataclass ``cls`` with the fields ``mapping`` gives replaced, checked.

    An unknown key is refused naming the nearest valid one; every value is checked
    against its declaration (`check_fields`); messages start with ``src``.
    """
    by_name = {d.name: d for d in declarations(cls)}
    values = {}
    for key, val in mapping.items():
        if key not in by_name:
            raise _unknown_key(cls, key, src)
        values[key] = check_value(key, val, by_name[key], src)
    token = _SOURCE.set(src)
    try:
        return cls(**values)
    finally:
        _SOURCE.reset(token)


def load_toml_dataclass(cls: type[T], path: str | os.PathLike[str], what: str) -> T:
    """`load_dataclass` of the TOML table in ``path`` (``what`` names the file's role)."""
    return load_dataclass(cls, read_toml(path, what), str(path))


def _fmt(val: Any) -> str:
    if isinstance(val, bool):
        return "true" if val else "false"
    if isinstance(val, str):
        return f'"{val}"'
    if isinstance(val, tuple):
        return "[" + ", ".join(_fmt(v) for v in val) + "]"
    if isinstance(val, float) and math.isnan(val):
        return "NaN"
    text = _num(val)
    return text if float(text) == val else f"~{text}"


def param_table(cls: type) -> str:
    """The markdown table of ``cls``'s declarations: name, default, unit, range, meaning."""
    rows = ["| parameter | default | unit | range | meaning |", "|---|---|---|---|---|"]
    for d in declarations(cls):
        if d.kind == "bool":
            rng = "true, false"
        elif d.kind == "choice":
            rng = ", ".join(f'"{c}"' for c in d.decl.choices)
        else:
            rng = _range_text(d.decl, unit=False)
            if d.kind == "int":
                rng += ", whole"
            if d.kind == "array":
                rng = f"shape {np.shape(d.default)}, each {rng}"
            if d.decl.nan_ok:
                rng += ", or NaN"
        cells = [f"`{d.name}`", _fmt(d.default), d.decl.unit or "-", rng.removeprefix(", "), d.decl.doc]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows) + "\n"
