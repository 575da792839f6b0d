"""One rule for whether an option value fits its default's type, shared by configs that take user input."""

from __future__ import annotations

import dataclasses
from typing import Any


def fits_default(value: Any, default: Any) -> bool:
    """Whether ``value`` has the type of ``default``: an int also fits a float, a list a tuple, a bool only a bool.

    Defaults of other types (None, objects) accept any value.
    """
    kind = type(default)
    if kind not in (bool, int, float, str, tuple):
        return True
    if isinstance(value, bool):
        return kind is bool
    if kind is float:
        return isinstance(value, int | float)
    if kind is tuple:
        return isinstance(value, list | tuple)
    return isinstance(value, kind)


def field_default(f: dataclasses.Field) -> Any:
    """The default of a dataclass field, from ``default`` or ``default_factory``; None when it has neither."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None
