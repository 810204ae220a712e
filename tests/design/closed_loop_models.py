"""A thickness model with a known modulus, straight from the physics, for closed-loop design tests."""

import numpy as np

import mechanics as m


class PhysicsModel:
    """t(D, M) of an elastic material of modulus E under the rig's load case (no learning involved)."""

    method = "physics-test"

    def __init__(self, modulus_mpa=12.0, force_n=0.373, free_length_mm=90.0, t_min=1.0, t_max=6.0, bore=1.0):
        self.e, self.force_n, self.free_length_mm = modulus_mpa, force_n, free_length_mm
        self.t_min, self.t_max, self.bore = t_min, t_max, bore

    def thickness_bounds_mm(self, diameter_mm):
        d = np.asarray(diameter_mm, dtype=float)
        return np.full_like(d, self.t_min), np.minimum(self.t_max, d / 2 - self.bore / 2)

    def metric_per_mm(self, diameter_mm, thickness_mm):
        alpha = self.force_n * self.free_length_mm**2 / (self.e * m.second_moment_mm4(diameter_mm, thickness_mm))
        return m.tip_angle_for_alpha(alpha) / self.free_length_mm

    def effective_modulus_mpa(self, diameter_mm, thickness_mm):
        return np.full(np.broadcast(diameter_mm, thickness_mm).shape, self.e)

    def thickness_mm(self, diameter_mm, metric_per_mm):
        d, mm = np.broadcast_arrays(np.asarray(diameter_mm, float), np.asarray(metric_per_mm, float))
        lo, hi = self.thickness_bounds_mm(d)
        phi = np.clip(mm * self.free_length_mm, 1e-9, np.deg2rad(89))
        i = self.force_n * self.free_length_mm**2 / (self.e * m.alpha_for_tip_angle(phi))
        t = m.thickness_for_second_moment(d, i)
        return np.clip(np.where(np.isnan(t), hi, t), lo, hi)
