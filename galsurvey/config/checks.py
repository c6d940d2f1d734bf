"""Validators shared by the configuration dataclasses: each raises :class:`~galsurvey.errors.ConfigError`
naming the field and the allowed range."""

from __future__ import annotations

import math

from ..errors import ConfigError

__all__ = ["check_positive", "check_range"]


def check_range(name, value, lo=-math.inf, hi=math.inf, *, strict_lo=False):
    """Check that ``value`` is a (min, max) pair with lo <= min < max <= hi."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, value, "expected a pair [min, max] of numbers") from None
    low_ok = a > lo if strict_lo else a >= lo
    if not (low_ok and b <= hi and a < b):
        raise ConfigError(name, value, f"expected {lo} {'<' if strict_lo else '<='} min < max <= {hi}")


def check_positive(name, value):
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "expected a positive number")

