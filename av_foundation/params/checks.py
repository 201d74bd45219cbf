"""The checks every parameter set shares: ParameterError and the range and vector checks."""
from __future__ import annotations

import array
import math

import numpy as np


class ParameterError(ValueError):
    """A parameter value is out of range or malformed; the message names it."""


def _is_number(value) -> bool:
    """A finite real number (int or float, not bool; ints too large for a float are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _short(value, n: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= n else r[:n] + "..."


def _check_range(name: str, value: float, lo: float, hi: float, lo_open=False, hi_open=False):
    if not _is_number(value):
        raise ParameterError(f"{name} must be a finite number, got {_short(value)}")
    if (value <= lo if lo_open else value < lo) or (value >= hi if hi_open else value > hi):
        lb = "(" if lo_open else "["
        ub = ")" if hi_open else "]"
        raise ParameterError(f"{name} = {value} is outside {lb}{lo}, {hi}{ub}")


def _check_ranges(obj, ranges: dict) -> None:
    for name, (lo, hi, _d) in ranges.items():
        _check_range(name, getattr(obj, name), lo, hi)


def _number_list(name: str, value, names: tuple, what: str) -> tuple:
    """``value`` as a tuple of len(names) floats; ParameterError for anything else (a string, a
    scalar, null, a mapping, bytes, an element that is not a real number). Range checks (NaN
    included) are the caller's, per element."""
    n = len(names)
    if isinstance(value, (np.ndarray, array.array)):  # numpy vectors, rclpy's double[] values
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f"{name} needs {n} values ({what}), got {type(value).__name__} {_short(value)}")
    if len(value) != n:
        raise ParameterError(f"{name} needs {n} values ({what}), got {len(value)}")
    out = []
    for label, v in zip(names, value):
        try:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError
            out.append(float(v))
        except (TypeError, OverflowError):
            raise ParameterError(f"{name}[{label}] must be a finite number, got {_short(v)}") from None
    return tuple(out)
