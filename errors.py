"""The one exception base of ahrsref and the warning category.

`AhrsrefError` and its subclasses carry a message meant for the user: it names
the file, the column or value, the unit, and what is expected. The command line
prints it as one line and exits 2. Anything else is a bug (exit 1).
"""

from __future__ import annotations


class AhrsrefError(Exception):
    """Base of every error ahrsref raises on purpose."""


class InputError(AhrsrefError):
    """Bad input data or arguments: a missing column, a wrong unit, a bad file."""


class AhrsrefWarning(UserWarning):
    """A recoverable defect that was handled (NaN samples dropped, a gap found)."""
