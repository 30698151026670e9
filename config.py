"""Reading the small TOML and JSON files users give (params, sensor models, calibrations).

Every failure becomes one `InputError` line naming the file and what is wrong.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

from ahrsref.errors import InputError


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
    if not isinstance(data, dict):
        raise InputError(f"{src}: expected a JSON object")
    return data
