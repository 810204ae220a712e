"""A tube as the physics sees it: outer diameter and second moment of area along its length.

Uniform campaign tubes and designed parts with a varying wall (measured from a hollowed mesh's own
cross-sections) are the same type, so the simulator, the models and verification treat them alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mechanics.section import second_moment_mm4


@dataclass(frozen=True)
class Tube:
    """Geometry of a straight tube along its axis, s = 0 at the clamped end.

    Attributes
    ----------
    length_mm : float, mm
        Whole printed length (clamped part included).
    s_mm : (K,) float, mm
        Stations along the axis, increasing, covering 0 .. length_mm.
    outer_diameter_mm : (K,) float, mm
    second_moment_mm4 : (K,) float, mm^4
        Second moment of area of the cross-section about the bending axis.
    thickness_mm : (K,) float or None, mm
        Nominal wall, where known (uniform tubes, designs); informative only.
    """

    length_mm: float
    s_mm: np.ndarray
    outer_diameter_mm: np.ndarray
    second_moment_mm4: np.ndarray
    thickness_mm: np.ndarray | None = None

    def __post_init__(self):
        s = np.asarray(self.s_mm, dtype=float)
        if s.ndim != 1 or s.size < 2 or np.any(np.diff(s) <= 0):
            raise ValueError("Tube.s_mm must be a strictly increasing 1-D array of >= 2 stations")
        if abs(s[0]) > 1e-9 or abs(s[-1] - self.length_mm) > 1e-6 * max(1.0, self.length_mm):
            raise ValueError(f"Tube stations must run from 0 to length_mm = {self.length_mm} mm")
        for name in ("outer_diameter_mm", "second_moment_mm4"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != s.shape or np.any(~np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"Tube.{name} must be positive, finite and match s_mm in shape")

    @classmethod
    def uniform(cls, diameter_mm: float, thickness_mm: float, length_mm: float = 100.0) -> "Tube":
        """A campaign tube: constant outer diameter D and wall t (t = D/2 is a solid rod)."""
        i = float(second_moment_mm4(diameter_mm, thickness_mm))
        s = np.array([0.0, float(length_mm)])
        return cls(float(length_mm), s, np.full(2, float(diameter_mm)), np.full(2, i), np.full(2, float(thickness_mm)))

    @property
    def is_uniform(self) -> bool:
        i = np.asarray(self.second_moment_mm4)
        return bool(np.ptp(i) <= 1e-9 * i.max())

    def second_moment_at(self, s_mm):
        """I (mm^4) at arc lengths s (mm) from the clamped end, linearly interpolated."""
        return np.interp(s_mm, self.s_mm, self.second_moment_mm4)

    def diameter_at(self, s_mm):
        """Outer diameter (mm) at arc lengths s (mm) from the clamped end."""
        return np.interp(s_mm, self.s_mm, self.outer_diameter_mm)

    def free_part(self, clamp_mm: float) -> "Tube":
        """The part beyond a clamp that grips the first ``clamp_mm`` of the tube, re-based to s = 0."""
        if not 0 <= clamp_mm < self.length_mm:
            raise ValueError(f"clamp length {clamp_mm} mm must lie in [0, {self.length_mm}) mm")
        s_free = np.unique(np.concatenate([[clamp_mm], self.s_mm[self.s_mm > clamp_mm]]))
        thick = None if self.thickness_mm is None else np.interp(s_free, self.s_mm, self.thickness_mm)
        return Tube(
            float(self.length_mm - clamp_mm), s_free - clamp_mm, self.diameter_at(s_free),
            self.second_moment_at(s_free), thick,
        )
