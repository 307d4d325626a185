"""One check for the numeric fields of the component dataclasses: finite, with the required sign."""

from __future__ import annotations

import math
import numbers
from typing import Any, Iterable

_NEED = {"positive": "> 0", "nonnegative": ">= 0", "negative": "< 0"}


def require(owner: str, obj_or_values: Any, names: Iterable[str], sign: str = "positive") -> None:
    """Raise ``ValueError`` naming ``owner.name`` and the value unless every field is a finite real number
    with the given sign.

    Parameters
    ----------
    owner
        Name used in the message (a class or function name).
    obj_or_values
        An object whose attributes are the named fields, or a mapping name -> value.
    names
        The fields to check.
    sign
        "positive" (> 0), "nonnegative" (>= 0) or "negative" (< 0).
    """
    get = obj_or_values.get if isinstance(obj_or_values, dict) else (lambda n: getattr(obj_or_values, n))
    for name in names:
        v = get(name)
        ok = not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v)
        ok = ok and {"positive": v > 0, "nonnegative": v >= 0, "negative": v < 0}[sign] if ok else False
        if not ok:
            raise ValueError(f"{owner}.{name} = {v!r}: must be a finite number {_NEED[sign]}")
