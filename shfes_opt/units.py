"""Spin speed: rad/s inside, rpm at the edges (files, command lines, reports, plots). The one conversion."""

from __future__ import annotations

import math

#: rad/s per rpm.
RPM = 2.0 * math.pi / 60.0


def to_rad_per_s(speed_rpm):
    """A speed [rpm] (number or array) in rad/s."""
    return speed_rpm * RPM


def to_rpm(omega_rad_per_s):
    """A speed [rad/s] (number or array) in rpm."""
    return omega_rad_per_s / RPM
