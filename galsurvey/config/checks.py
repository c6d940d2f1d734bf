"""Validators shared by the configuration dataclasses: each raises :class:`~galsurvey.errors.ConfigError`
naming the field and the allowed range."""

from __future__ import annotations

import math

from ..errors import ConfigError

__all__ = ["check_positive", "check_range"]


def check_range(name, value, lo=-math.inf, hi=math.inf, *, strict_lo=False):
    """Check that ``value`` is a (min, max) pair with lo <= min < max <= hi.

    Parameters
    ----------
    name : str
        The field's dotted name for the error, e.g. ``"sersic.mag_range"``.
    value : sequence of 2 numbers
        The (min, max) pair to check.
    lo, hi : float
        The allowed bounds (default: unbounded).
    strict_lo : bool
        Require lo < min instead of lo <= min.

    Raises
    ------
    ConfigError
        If ``value`` is not a pair of numbers or is out of range.
    """
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, value, "expected a pair [min, max] of numbers") from None
    low_ok = a > lo if strict_lo else a >= lo
    if not (low_ok and b <= hi and a < b):
        raise ConfigError(name, value, f"expected {lo} {'<' if strict_lo else '<='} min < max <= {hi}")


def check_positive(name, value):
    """Check that ``value`` is a finite positive number.

    Parameters
    ----------
    name : str
        The field's dotted name for the error.
    value : int or float
        The value to check.

    Raises
    ------
    ConfigError
        If ``value`` is not a finite number > 0.
    """
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "expected a positive number")

