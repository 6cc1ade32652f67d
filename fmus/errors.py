"""Errors of the model cores and checks of parameter values.

Every check raises :class:`ParameterError`, whose message names the parameter, its
value and the allowed range, so that an FMU can log it as it is and a person can fix
the input without reading a traceback.
"""

from __future__ import annotations

import math
import os
from typing import Iterable

import numpy as np

__all__ = [
    "AirbearingError",
    "ParameterError",
    "require_finite",
    "require_positive",
    "require_nonnegative",
    "require_choice",
    "is_number",
    "is_whole",
    "is_flag",
    "is_path",
]


class AirbearingError(Exception):
    """Root of this project's errors: every error a person can act on derives from it (and from the
    builtin that fits, as python-control does), so the command line catches this one class and a
    bug still shows its traceback."""


class ParameterError(AirbearingError, ValueError):
    """A parameter value outside its allowed range.

    Parameters
    ----------
    name : str
        Parameter name as the FMU declares it (``J_xx``, ``k_db``).
    value : object
        The offending value.
    allowed : str
        The allowed range in words (``> 0``, ``finite``, ``one of FKEq, FKEqb``).
    """

    def __init__(self, name: str, value: object, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"parameter {name} = {value!r} is not allowed: it must be {allowed}")


def is_number(value: object) -> bool:
    """Whether ``value`` is a number an option can take: an int or a float, numpy's too, but not a bool
    (``True`` is an int to Python)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def is_whole(value: object) -> bool:
    """Whether ``value`` is a whole number: an int (numpy's too), not a bool or a float."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_flag(value: object) -> bool:
    """Whether ``value`` is True or False (numpy's too): a string such as ``"no"``, true to Python, is not."""
    return isinstance(value, (bool, np.bool_))


def is_path(value: object) -> bool:
    """Whether ``value`` can name a file: a str or an ``os.PathLike`` (a Path), not None or a number."""
    return isinstance(value, (str, os.PathLike))


def require_finite(name: str, value: float) -> float:
    """Return ``float(value)``; raise :class:`ParameterError` if it is NaN or infinite."""
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(name, value, "a finite number")
    return v


def require_positive(name: str, value: float) -> float:
    """Return ``float(value)``; raise :class:`ParameterError` unless finite and > 0."""
    v = require_finite(name, value)
    if not v > 0.0:
        raise ParameterError(name, value, "a finite number > 0")
    return v


def require_nonnegative(name: str, value: float) -> float:
    """Return ``float(value)``; raise :class:`ParameterError` unless finite and >= 0."""
    v = require_finite(name, value)
    if not v >= 0.0:
        raise ParameterError(name, value, "a finite number >= 0")
    return v


def require_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """Return ``value``; raise :class:`ParameterError` unless it is one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        raise ParameterError(name, value, "one of " + ", ".join(choices))
    return value
