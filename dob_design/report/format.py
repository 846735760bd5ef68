"""The one number format of dob-design's outputs (report, CLI tables, notebooks): a leaf module
that imports nothing of the package, so that figures, charts and the report can share it."""

from __future__ import annotations

import math
import numbers

__all__ = ["fmt", "fmt_gap", "fmt_vector", "fmt_seconds"]


def fmt(x, digits: int = 4) -> str:
    """The one number format of the report: ``digits`` significant digits, scientific with a
    compact exponent below 1e-3 and from 1e4 on.

    ``fmt(232.8147) == "232.8"``, ``fmt(0.0001208) == "1.208e-4"``, ``fmt(3.3744e-07) ==
    "3.374e-7"``, ``fmt(1.4069e6) == "1.407e6"``, ``fmt(5e-6) == "5e-6"``; integers print
    exactly, None prints an em dash, booleans "yes"/"no", strings pass through. Both templates
    call this, so the HTML and the PDF show the same digits.
    """
    if x is None:
        return "\u2014"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if isinstance(x, str):
        return x
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    rounded = f"{x:.{digits - 1}e}"  # decide on the printed value, so 9.9997e-4 prints 0.001
    if x != 0 and not (1e-3 <= abs(float(rounded)) < 10.0 ** digits):
        mantissa, exponent = rounded.split("e")
        if "." in mantissa:
            mantissa = mantissa.rstrip("0").rstrip(".")
        return f"{mantissa}e{int(exponent)}"
    return f"{x:.{digits}g}"


def fmt_gap(gap) -> str:
    """The one gap format (report and CLI): the relative gap (certified - sampled) / sampled
    as a percentage with three significant digits, ``fmt_gap(0.03127) == "3.13 %"``; an em
    dash when there is no gap (not certified, or a sampled value of 0)."""
    if gap is None:
        return fmt(None)
    return f"{fmt(100 * float(gap), 3)} %"


def fmt_vector(v) -> str:
    """``[a, b, c]`` with :func:`fmt` on every entry."""
    if v is None:
        return fmt(None)
    if isinstance(v, (int, float)):
        return fmt(v)
    return "[" + ", ".join(fmt(x) for x in v) + "]"


def fmt_seconds(s) -> str:
    if s is None:
        return fmt(None)
    return f"{fmt(s, 3)} s"
