"""Section properties of a hollow circular tube (outer diameter D, wall t)."""

from __future__ import annotations

import numpy as np


def _check(diameter_mm, thickness_mm):
    d = np.asarray(diameter_mm, dtype=float)
    t = np.asarray(thickness_mm, dtype=float)
    if np.any(d <= 0):
        raise ValueError(f"diameter must be > 0 mm, got {d.min()} mm")
    if np.any(t <= 0):
        raise ValueError(f"wall thickness must be > 0 mm, got {t.min()} mm")
    if np.any(2 * t > d * (1 + 1e-12)):
        raise ValueError("wall thickness exceeds the radius (t > D/2): no such tube")
    return d, np.minimum(t, d / 2)


def second_moment_mm4(diameter_mm, thickness_mm):
    """Second moment of area of a hollow tube, I = pi/64 (D^4 - (D - 2t)^4).

    Parameters
    ----------
    diameter_mm, thickness_mm : array_like, mm
        Outer diameter and wall thickness (broadcast together); t = D/2 is a solid rod.

    Returns
    -------
    ndarray, mm^4
    """
    d, t = _check(diameter_mm, thickness_mm)
    return np.pi / 64.0 * (d**4 - (d - 2 * t) ** 4)


def area_mm2(diameter_mm, thickness_mm):
    """Cross-section area pi/4 (D^2 - (D - 2t)^2), mm^2."""
    d, t = _check(diameter_mm, thickness_mm)
    return np.pi / 4.0 * (d**2 - (d - 2 * t) ** 2)


def bore_mm(diameter_mm, thickness_mm):
    """Inner (bore) diameter D - 2t, mm."""
    d, t = _check(diameter_mm, thickness_mm)
    return d - 2 * t


def thickness_for_second_moment(diameter_mm, second_moment):
    """Invert I(D, t) for t: the wall that gives a tube of diameter D the second moment I.

    Returns NaN where I is larger than a solid rod's (no wall can give it) or not positive.

    Parameters
    ----------
    diameter_mm : array_like, mm
    second_moment : array_like, mm^4

    Returns
    -------
    ndarray, mm
    """
    d = np.asarray(diameter_mm, dtype=float)
    i = np.asarray(second_moment, dtype=float)
    inner4 = d**4 - 64.0 * i / np.pi
    with np.errstate(invalid="ignore"):
        t = (d - np.where(inner4 >= 0, inner4, np.nan) ** 0.25) / 2
    return np.where(i > 0, t, np.nan)
