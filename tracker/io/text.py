"""How numbers are written in text meant for people."""

from __future__ import annotations

import math


def significant(value: float, digits: int = 3) -> str:
    """`value` with `digits` significant digits and no exponent: a rate of 0.04 frames/s stays
    0.04 where a fixed number of decimals would print 0.0; whole digits are never dropped (1234)."""
    if value == 0 or not math.isfinite(value):
        return format(value, ".0f")
    rounded = float(format(value, f".{digits}g"))  # 9.996 -> 10.0, so the digits count after rounding
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(rounded))))
    return format(value, f".{decimals}f")
