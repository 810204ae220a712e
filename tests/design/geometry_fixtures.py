"""Shared helpers of the geometry tests: test meshes, a physics thickness model, a bent-limb target."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import mechanics

MESHES = Path(__file__).resolve().parents[1] / "data" / "meshes"


class ElasticaThickness:
    """t(D, M) of a TPU-like tube (E fixed) under the rig's load case, straight from ``mechanics``.

    M = phi / L with phi the elastica tip angle of a cantilever of free length L under a tip force F;
    the wall that gives it is clipped to the printable range [t_lo, min(t_hi, (D - bore) / 2)].
    """

    def __init__(self, *, modulus_mpa=25.0, force_n=0.373, free_length_mm=90.0, t_lo=1.0, t_hi=6.0, bore_mm=1.0):
        self.e, self.f, self.length = modulus_mpa, force_n, free_length_mm
        self.t_lo, self.t_hi, self.bore = t_lo, t_hi, bore_mm

    def thickness_mm(self, D, M):
        d, m = np.broadcast_arrays(np.asarray(D, float), np.asarray(M, float))
        phi = np.clip(m * self.length, 1e-9, np.radians(89.0))
        alpha = np.array([mechanics.alpha_for_tip_angle(p) for p in phi.ravel()]).reshape(phi.shape)
        i = self.f * self.length**2 / (self.e * alpha)
        t = mechanics.thickness_for_second_moment(d, i)
        hi = np.maximum(np.minimum(self.t_hi, (d - self.bore) / 2), 0.05)
        lo = np.minimum(self.t_lo, hi)
        return np.clip(np.where(np.isnan(t), hi, t), lo, hi)


def bent(points_mm, kappa_per_mm, axis=None):
    """The polyline bent into constant curvature kappa (rad/mm) about ``axis``, first point fixed."""
    from scipy.spatial.transform import Rotation

    p = np.asarray(points_mm, float)
    chord = p[-1] - p[0]
    a = np.cross(chord, [0.0, 0.0, 1.0]) if axis is None else np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    q = [p[0]]
    for k in range(1, len(p)):
        q.append(q[-1] + Rotation.from_rotvec(a * kappa_per_mm * s[k]).apply(p[k] - p[k - 1]))
    return np.array(q)
