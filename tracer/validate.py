"""Argument checks shared by the API, the scene files and the command line.

Each raises ValueError naming the argument and what it got, never OverflowError or a numpy
TypeError, so that the command line can report it as a usage error (status 2).
"""
from __future__ import annotations

import math
import numbers

import numpy as np


def int_in_range(name: str, value, lo: int, hi: int | None = None) -> int:
    """`value` as an int in [lo, hi] (hi None: no upper bound). Integers and integral floats
    are accepted; booleans, non-integral or non-finite numbers and other types are not."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
    if not ok and isinstance(value, (float, np.floating)) and math.isfinite(value):
        ok = float(value).is_integer()
    if not ok:
        raise ValueError(f"{name} must be an integer, got {value!r}")
    n = int(value)
    if n < lo or (hi is not None and n > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} must be an integer {bound}, got {n}")
    return n


def arg_int(lo: int, hi: int | None = None):
    """An argparse type: an integer in [lo, hi] (no upper bound when hi is None). A bad value is
    argparse's usage error (status 2) naming what was expected."""
    if hi is not None:
        want = f"an integer in [{lo}, {hi}]"
    else:
        want = {0: "a non-negative integer", 1: "a positive integer"}.get(lo, f"an integer >= {lo}")

    def parse(text: str) -> int:
        import argparse
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or n < lo or (hi is not None and n > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return n
    return parse


def real_number(name: str, value) -> float:
    """`value` as a float: an int or float (numpy's too), not a boolean, complex or string."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    return float(value)


def flag(name: str, value) -> bool:
    """`value` as a bool: True or False (numpy's too); not 1, "no" or None."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def real_array(value, name: str, copy: bool = True) -> np.ndarray:
    """A C-contiguous float64 array of `value`'s real numbers (integers or floats).
    Booleans, complex numbers, strings and objects are rejected: numpy would convert them
    silently (True -> 1.0, 1+2j -> 1.0). With copy=True (the default) the result never shares
    memory with `value`; copy=False avoids the copy when `value` is already such an array."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:      # ragged nested sequences
        raise ValueError(f"{name} must be an array of numbers: {exc}") from None
    if (isinstance(value, (list, tuple)) and len(value) <= 16
            and any(isinstance(x, (bool, np.bool_)) for x in value)):
        a = np.asarray(True)                     # a vector such as (True, 0, 0)
    if a.dtype.kind not in "iuf":
        what = {"b": "booleans", "c": "complex numbers"}.get(a.dtype.kind, f"dtype {a.dtype}")
        raise ValueError(f"{name} must hold real numbers (integers or floats), got {what}")
    if not copy:
        return np.asarray(a, dtype=np.float64, order="C")
    return np.array(a, dtype=np.float64, order="C", copy=True)


def unit(value, name: str) -> np.ndarray:
    """`value` (3 finite numbers, not all zero) scaled to unit length. The vector is divided by
    its largest component first, so the norm neither overflows (1e155 and above) nor
    underflows (subnormals such as 1e-320)."""
    v = real_array(value, name)
    if v.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    m = np.max(np.abs(v))
    if m == 0:
        raise ValueError(f"{name} must not be the zero vector")
    v = v / m
    return v / np.linalg.norm(v)


def unit_rows(a: np.ndarray) -> np.ndarray:
    """Each row of `a` (N, 3) scaled to unit length as `unit` does (by its largest component
    first); rows that are zero or not finite become zero."""
    a = np.asarray(a, dtype=np.float64)
    m = np.max(np.abs(a), axis=1, keepdims=True)
    good = np.isfinite(m) & (m > 0)
    b = np.divide(a, m, out=np.zeros_like(a), where=good)
    length = np.linalg.norm(b, axis=1, keepdims=True)
    return np.divide(b, length, out=np.zeros_like(a), where=good)
