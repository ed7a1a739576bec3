"""Type checks of configuration dataclasses, by their annotations, at construction.

``check_fields(obj, prefix)`` refuses, with a :class:`FieldTypeError` naming the field
(a ``TypeError`` and a ``ValueError``, so that both the type-minded and the library's
"invalid configuration is a ValueError" handlers catch it), what the annotation does not
admit:

- ``float``: a real number, not a bool (``True`` is not a time step); ``int``: an
  integer, not a bool; ``bool``: a bool (``"no"`` is not False); ``str``: a string;
- a class (another configuration, e.g. ``MpcConfig``): an instance of it;
- ``X | None``: None or what X admits.

Annotations ``object`` and ``tuple`` (vectors, sequences) are left to the dataclass's own
checks, which also check ranges. Meant as the first line of ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import numbers
import types
import typing
from functools import cache

import numpy as np

__all__ = ["FieldTypeError", "check_fields"]


class FieldTypeError(TypeError, ValueError):
    """A configuration field of the wrong type."""


@cache
def _hints(cls) -> tuple[tuple[str, object], ...]:
    hints = typing.get_type_hints(cls)
    return tuple((f.name, hints[f.name]) for f in dataclasses.fields(cls) if f.init)


def _admits(hint, value) -> str | None:
    """None if ``hint`` admits ``value``, else what it expects (for the message)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        expected = []
        for arg in typing.get_args(hint):
            if arg is type(None):
                if value is None:
                    return None
                expected.append("None")
                continue
            why = _admits(arg, value)
            if why is None:
                return None
            expected.append(why)
        return " or ".join(expected)
    if hint is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
        return None if ok else "a number"
    if hint is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
        return None if ok else "an integer"
    if hint is bool:
        return None if isinstance(value, (bool, np.bool_)) else "a boolean (True or False)"
    if hint is str:
        return None if isinstance(value, str) else "a string"
    if isinstance(hint, type) and hint not in (object, tuple, np.ndarray):
        return None if isinstance(value, hint) else f"a {hint.__name__}"
    return None


def check_fields(obj, prefix: str = "") -> None:
    """Raise :class:`FieldTypeError` naming the first field of the dataclass ``obj`` whose value its
    annotation does not admit (see the module doc); ``prefix`` is put before the name."""
    for name, hint in _hints(type(obj)):
        value = getattr(obj, name)
        expected = _admits(hint, value)
        if expected is not None:
            raise FieldTypeError(
                f"{prefix}{name} must be {expected}, got {type(value).__name__} {value!r}"
            )
