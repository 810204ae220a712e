"""Plane curves clamp to tip: resampling by arc length and a smooth tangent-angle fit.

A centerline is an (N, 2) array of [x, y] in mm in the clamp frame (origin at the clamp point, x along the
clamped direction, y toward the deflection).  Curvature is taken from a least-squares fit of the tangent
angle as a low-order polynomial in arc length (not from splines with natural end conditions, which force
zero curvature at the ends).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SmoothCurve:
    """A centerline fitted by its tangent angle theta(s) = sum_k c_k (s/L)^k, clamp to tip.

    Attributes
    ----------
    s_mm : (N,) float, mm
        Arc length of the input points.
    points_mm : (N, 2) float, mm
        The input points.
    coeffs : (K,) float
        Chebyshev coefficients of theta over s/L mapped to [-1, 1] (lowest order first), rad.
    length_mm : float, mm
        Arc length of the polyline.
    """

    s_mm: np.ndarray
    points_mm: np.ndarray
    coeffs: np.ndarray
    length_mm: float

    def theta_rad(self, s_mm):
        """Tangent angle (rad) below the x axis at arc lengths s (mm)."""
        return np.polynomial.chebyshev.chebval(2 * np.asarray(s_mm) / self.length_mm - 1, self.coeffs)

    def curvature_per_mm(self, s_mm):
        """d theta / d s (1/mm)."""
        d = np.polynomial.chebyshev.chebder(self.coeffs)
        return np.polynomial.chebyshev.chebval(2 * np.asarray(s_mm) / self.length_mm - 1, d) * 2 / self.length_mm

    def xy_mm(self, s_mm, *, n_quad: int = 2001):
        """Points (M, 2) mm of the fitted curve at arc lengths s (integrating cos/sin theta from the clamp)."""
        grid = np.linspace(0.0, self.length_mm, n_quad)
        th = self.theta_rad(grid)
        ds = np.diff(grid)
        x = np.concatenate([[0.0], np.cumsum(ds * (np.cos(th[1:]) + np.cos(th[:-1])) / 2)])
        y = np.concatenate([[0.0], np.cumsum(ds * (np.sin(th[1:]) + np.sin(th[:-1])) / 2)])
        s = np.asarray(s_mm, dtype=float)
        return np.column_stack([np.interp(s, grid, x), np.interp(s, grid, y)])


def arc_length_mm(points_mm):
    """Cumulative arc length (N,) mm of an (N, 2) polyline, 0 at the first point."""
    p = np.asarray(points_mm, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])


def fit_curve(points_mm, *, order: int | None = None) -> SmoothCurve:
    """Fit the tangent angle of a centerline by a polynomial in arc length.

    Parameters
    ----------
    points_mm : (N, 2) float, mm
        Clamp to tip, starting at (0, 0) and leaving along +x (the clamp frame).
    order : int, optional
        Order of the Chebyshev series of theta(s), constrained to theta(0) = 0 (clamped direction);
        default min(12, N // 5): enough for designed bends, few enough to smooth digitised curves.

    Returns
    -------
    SmoothCurve
    """
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 4:
        raise ValueError("a centerline needs at least 4 points as an (N, 2) array of [x, y] in mm")
    if not np.all(np.isfinite(p)):
        raise ValueError("the centerline has non-finite coordinates")
    s = arc_length_mm(p)
    if np.any(np.diff(s) <= 0):
        raise ValueError("the centerline has repeated points")
    length = float(s[-1])
    # theta at segment midpoints from the chords; fit with theta(0) = 0 (clamped).
    th_mid = np.unwrap(np.arctan2(np.diff(p[:, 1]), np.diff(p[:, 0])))
    u = (s[1:] + s[:-1]) / length - 1.0  # segment midpoints on [-1, 1]
    k = order if order is not None else min(12, max(2, len(p) // 5))
    k = min(k, len(th_mid) - 1)
    # T_j(-1) = (-1)^j: subtracting it from each basis column pins theta(0) = 0 exactly.
    basis = np.polynomial.chebyshev.chebvander(u, k)
    a = basis[:, 1:] - basis[:, :1] * np.array([(-1.0) ** j for j in range(1, k + 1)])
    c, *_ = np.linalg.lstsq(a, th_mid, rcond=None)
    c0 = -np.sum(c * np.array([(-1.0) ** j for j in range(1, k + 1)]))
    return SmoothCurve(s_mm=s, points_mm=p, coeffs=np.concatenate([[c0], c]), length_mm=length)


def y_deviation_mm(measured_mm, designed_mm):
    """Deviation in y of a measured centerline from a designed one, compared at the same x.

    Both curves are in the clamp frame (aligned at the clamp).  The comparison runs over the x range the
    two share.

    Parameters
    ----------
    measured_mm, designed_mm : (N, 2), (M, 2) float, mm

    Returns
    -------
    x_mm : (K,) float, mm
        Where the deviation is evaluated (the measured points inside the shared x range).
    dy_mm : (K,) float, mm
        measured y - designed y at those x.
    """
    m = np.asarray(measured_mm, dtype=float)
    d = np.asarray(designed_mm, dtype=float)
    if np.any(np.diff(d[:, 0]) <= 0) or np.any(np.diff(m[:, 0]) <= 0):
        raise ValueError("curves must advance monotonically along x (tip rotations below 90 degrees)")
    lo, hi = max(m[0, 0], d[0, 0]), min(m[-1, 0], d[-1, 0])
    keep = (m[:, 0] >= lo) & (m[:, 0] <= hi)
    x = m[keep, 0]
    return x, m[keep, 1] - np.interp(x, d[:, 0], d[:, 1])
