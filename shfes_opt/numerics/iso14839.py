"""ISO 14839-3 evaluation zones for the peak of the sensitivity function of an AMB control axis.

The standard grades the peak magnitude of the (closed-loop) sensitivity function measured per control
axis, with the disturbance injected at the controller input:

=====  ============  ===================================================
zone   peak |S|      meaning
=====  ============  ===================================================
A      < 3 (9.5 dB)  newly commissioned machines
B      < 4 (12 dB)   unrestricted long-term operation
C      < 5 (14 dB)   limited operation
D      >= 5          damage may occur
=====  ============  ===================================================

The limits are on the magnitude ratio; the dB values are the standard's rounded equivalents
(20 log10 3 = 9.54 dB). An upper limit is exclusive: a peak of exactly 3.0 is in zone B.
"""

from __future__ import annotations

import math
from types import MappingProxyType

__all__ = ["ZONE_LIMITS", "zone", "zone_limit", "zone_at_most", "zone_of_limit"]

#: Exclusive upper bound of |S|_peak for each zone (D is unbounded).
ZONE_LIMITS = MappingProxyType({"A": 3.0, "B": 4.0, "C": 5.0, "D": math.inf})

_ORDER = ("A", "B", "C", "D")


def _check_peak(peak_abs: float) -> float:
    value = float(peak_abs)
    if math.isnan(value) or value < 0.0:
        raise ValueError(f"peak sensitivity must be a non-negative magnitude ratio, got {peak_abs!r}")
    return value


def _check_letter(letter: str) -> str:
    key = str(letter).strip().upper()
    if key not in ZONE_LIMITS:
        raise ValueError(f"unknown ISO 14839-3 zone {letter!r}; expected one of {', '.join(_ORDER)}")
    return key


def zone(peak_abs: float) -> str:
    """Zone letter of a peak sensitivity.

    Parameters
    ----------
    peak_abs : float
        Peak of |S(jw)| over frequency [-] (a magnitude ratio, not dB).

    Returns
    -------
    str
        ``"A"``, ``"B"``, ``"C"`` or ``"D"``.
    """
    value = _check_peak(peak_abs)
    for letter in _ORDER:
        if value < ZONE_LIMITS[letter]:
            return letter
    return "D"  # only reached for peak_abs = inf


def zone_limit(zone_letter: str) -> float:
    """Exclusive upper bound of |S|_peak for a zone [-]: 3, 4, 5 for A, B, C and inf for D."""
    return ZONE_LIMITS[_check_letter(zone_letter)]


def zone_at_most(peak_abs: float, letter: str) -> bool:
    """True if ``peak_abs`` [-] lies in zone ``letter`` or a better one (e.g. ``zone_at_most(3.5, "B")``)."""
    value = _check_peak(peak_abs)
    key = _check_letter(letter)
    return key == "D" or value < ZONE_LIMITS[key]


def zone_of_limit(peak_limit: float) -> str:
    """The zone a design bound ``|S|_peak <= peak_limit`` [-] aims at: the best zone whose (exclusive) limit the
    bound does not exceed, e.g. ``"A"`` for 3.0 (the zone-A limit itself). A design exactly at the bound is in
    the next zone by :func:`zone`; the check that follows a design judges it by :func:`zone_at_most` and refuses it."""
    value = _check_peak(peak_limit)
    return next(letter for letter in _ORDER if value <= ZONE_LIMITS[letter])
