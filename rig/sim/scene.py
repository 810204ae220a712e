"""What a camera sees of the rig at one instant: the contract between the simulated rig and its camera.

All lengths in mm, in the *clamp frame*: origin at the clamp point (where the tube leaves the vise jaws,
on the tube axis), x along the clamped direction (toward the tip), y perpendicular in the bending
plane, positive toward the side the tip moves (downward on the rig).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TubeScene:
    """The deformed tube, the vise and the platform, in the clamp frame.

    Attributes
    ----------
    s_mm : (N,) float, mm
        Arc length from the clamp point to the tip along the free part.
    centerline_mm : (N, 2) float, mm
        The deformed axis [x, y], clamp (0, 0) to tip.
    theta_rad : (N,) float, rad
        Tangent angle below the clamped direction.
    outer_diameter_mm : (N,) float, mm
        True outer diameter along the free part.
    clamp_length_mm : float, mm
        Length of tube gripped in the vise jaws (drawn behind the clamp point, x < 0).
    jaw_height_mm : float, mm
        Jaw size across the tube (each jaw extends this far from the tube axis).
    platform_y_mm : float, mm
        Height (y) of the platform's top surface; the tip touches it.
    platform_x_mm : tuple[float, float], mm
        Extent of the platform along x.
    force_n : float, N
        Force on the platform at this instant.
    """

    s_mm: np.ndarray
    centerline_mm: np.ndarray
    theta_rad: np.ndarray
    outer_diameter_mm: np.ndarray
    clamp_length_mm: float
    jaw_height_mm: float
    platform_y_mm: float
    platform_x_mm: tuple[float, float]
    force_n: float

    @property
    def tip_angle_rad(self) -> float:
        return float(self.theta_rad[-1])

    @property
    def deflection_mm(self) -> float:
        return float(self.centerline_mm[-1, 1])

    @property
    def arc_length_mm(self) -> float:
        return float(self.s_mm[-1])
