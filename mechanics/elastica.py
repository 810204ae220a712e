"""Large-deflection elastica of a cantilever with a vertical point load at its free end.

The load case of the bend rig: the tube is clamped horizontally at s = 0, its free end at s = L rests on a
frictionless platform, so the contact force F stays vertical while the tip slides.  With theta(s) the
tangent angle below the clamped direction, equilibrium of an inextensible Kirchhoff rod is

    EI theta'(s) = F (x_tip - x(s)),    theta(0) = 0,    theta'(L) = 0,

i.e. EI theta'' = -F cos(theta).  Everything depends on the one load number alpha = F L^2 / (EI).  The
first integral theta'^2 = 2 alpha (sin phi - sin theta) (phi = theta(L), L = 1) and the substitution
1 + sin theta = 2 m sin^2 psi, m = (1 + sin phi) / 2, give the closed form in elliptic integrals

    sqrt(alpha) = K(m) - F(psi0 | m),              sin psi0 = 1 / sqrt(1 + sin phi)
    x_tip / L  = 2 sqrt(m) cos(psi0) / sqrt(alpha)
    y_tip / L  = 1 - 2 (E(m) - E(psi0 | m)) / sqrt(alpha)

and the whole shape through the Jacobi amplitude (psi = am(F(psi0|m) + sqrt(alpha) s / L | m)).  It is
valid for tip angles below 90 degrees, which covers the rig (5-70 degrees).

Euler-Bernoulli is given for comparison.  Note the paper's Eq. 3 writes the slope as F x / (2 E I); the
slope of an end-loaded cantilever is F x^2 / (2 E I) (x the loaded length); we use the correct form.
Self-weight of the tube is neglected (the rig tares the sensor with the tube resting free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ellipj, elliprd, elliprf

#: Largest tip angle the closed form is evaluated at (rad); beyond, the tip would turn past vertical.
PHI_MAX = np.deg2rad(89.5)
_PHI_SMALL = 1e-7  # below this, Euler-Bernoulli is exact to double precision


def ellipkinc(psi, m):
    """Incomplete elliptic integral of the first kind F(psi | m), 0 <= psi <= pi/2, by Carlson's R_F.

    scipy's ``ellipeinc`` (1.17.1) jumps at some arguments: at psi = 1.2536707137601235, m = 0.7499999999999997
    (exact doubles; a 30 degree tip sampled at 801 points) it returns 1.1207, the integral is 1.0450.  Printed
    rounded, (1.25367, 0.75), the arguments do not reproduce it; tests/mechanics/repro_scipy_ellipeinc.py does,
    in a clean process (upstream: scipy/scipy#19498, the same kind of jump).  Carlson's symmetric forms are
    evaluated here for both kinds instead.
    """
    s, c = np.sin(psi), np.cos(psi)
    return s * elliprf(c * c, 1.0 - m * s * s, 1.0)


def ellipeinc(psi, m):
    """Incomplete elliptic integral of the second kind E(psi | m), 0 <= psi <= pi/2 (Carlson's R_F, R_D)."""
    s, c = np.sin(psi), np.cos(psi)
    q = 1.0 - m * s * s
    return s * elliprf(c * c, q, 1.0) - m / 3.0 * s**3 * elliprd(c * c, q, 1.0)


def _closed_form(phi):
    """(alpha, y/L, x/L, m, psi0) for tip angles phi (rad), 0 < phi < pi/2."""
    phi = np.asarray(phi, dtype=float)
    sphi = np.sin(phi)
    m = (1.0 + sphi) / 2.0
    psi0 = np.arcsin(1.0 / np.sqrt(1.0 + sphi))
    root_alpha = ellipkinc(np.pi / 2, m) - ellipkinc(psi0, m)
    alpha = root_alpha**2
    y = 1.0 - 2.0 * (ellipeinc(np.pi / 2, m) - ellipeinc(psi0, m)) / root_alpha
    x = 2.0 * np.sqrt(m) * np.cos(psi0) / root_alpha
    return alpha, y, x, m, psi0


# A dense table in phi; inversions interpolate in it and then polish with Newton steps on the closed form.
_PHI_TABLE = np.concatenate([np.geomspace(_PHI_SMALL, 1e-2, 200, endpoint=False), np.linspace(1e-2, PHI_MAX, 4000)])
_ALPHA_TABLE, _Y_TABLE, _X_TABLE, _, _ = _closed_form(_PHI_TABLE)


def _invert(target, table, which):
    """phi where the closed-form quantity `which` (0 alpha, 1 y/L) equals target (same shape)."""
    target = np.asarray(target, dtype=float)
    phi = np.interp(np.log(np.maximum(target, 1e-300)), np.log(table), _PHI_TABLE)
    for _ in range(3):  # Newton on the closed form; converges to ~1e-14 from the table guess
        h = 1e-4 * phi  # the derivative only steers Newton; a wide step avoids round-off in y
        f0 = _closed_form(phi)[which] - target
        fp = (_closed_form(phi + h)[which] - _closed_form(phi - h)[which]) / (2 * h)
        phi = np.clip(phi - f0 / fp, _PHI_SMALL, PHI_MAX)
    return phi


def alpha_for_tip_angle(phi_rad):
    """Load number alpha = F L^2 / EI that turns the tip by phi (rad). Array in, array out."""
    phi = np.asarray(phi_rad, dtype=float)
    if np.any((phi < 0) | (phi > PHI_MAX)):
        raise ValueError(f"tip angle must lie in [0, {np.rad2deg(PHI_MAX):.1f}] degrees")
    small = phi < _PHI_SMALL
    alpha = _closed_form(np.where(small, _PHI_SMALL, phi))[0]
    return np.where(small, 2.0 * phi, alpha)


def tip_angle_for_alpha(alpha):
    """Tip angle phi (rad) for load numbers alpha = F L^2 / EI >= 0."""
    return tip_state_for_alpha(alpha)[0]


def tip_state_for_alpha(alpha):
    """Tip angle and tip position for load numbers alpha = F L^2 / EI.

    Parameters
    ----------
    alpha : array_like, dimensionless, >= 0

    Returns
    -------
    phi : ndarray, rad
        Tip tangent angle below the clamped direction.
    y_over_l : ndarray
        Tip deflection (perpendicular to the clamped direction) over the length.
    x_over_l : ndarray
        Tip position along the clamped direction over the length.
    """
    alpha = np.asarray(alpha, dtype=float)
    if np.any(alpha < 0):
        raise ValueError("load number alpha = F L^2 / EI must be >= 0")
    if np.any(alpha > _ALPHA_TABLE[-1]):
        raise ValueError(
            f"load number alpha = F L^2 / EI = {float(np.max(alpha)):.3g} turns the tip past "
            f"{np.rad2deg(PHI_MAX):.1f} degrees; the end-loaded elastica has no such state on the platform"
        )
    small = alpha < 2 * _PHI_SMALL
    phi = _invert(np.where(small, 2 * _PHI_SMALL, alpha), _ALPHA_TABLE, 0)
    _, y, x, _, _ = _closed_form(phi)
    phi = np.where(small, alpha / 2.0, phi)
    y = np.where(small, alpha / 3.0, y)
    x = np.where(small, 1.0 - 2.0 * alpha**2 / 15.0, x)
    return phi, y, x


def deflection_for_force(force_n, *, length_mm, ei_nmm2):
    """Tip deflection (mm) of the elastica under a vertical tip force.

    Parameters
    ----------
    force_n : array_like, N
    length_mm : float or array_like, mm
        Free (loaded) length.
    ei_nmm2 : float or array_like, N mm^2
        Bending stiffness E I.
    """
    length = np.asarray(length_mm, dtype=float)
    alpha = np.asarray(force_n, dtype=float) * length**2 / np.asarray(ei_nmm2, dtype=float)
    return tip_state_for_alpha(alpha)[1] * length


def force_for_deflection(deflection_mm, *, length_mm, ei_nmm2):
    """Vertical tip force (N) that holds the elastica at a tip deflection (mm); 0 for deflection <= 0.

    Raises ValueError for a deflection the tip cannot reach before turning vertical.
    """
    length = np.asarray(length_mm, dtype=float)
    ratio = np.asarray(deflection_mm, dtype=float) / length
    if np.any(ratio >= _Y_TABLE[-1]):
        raise ValueError(
            f"deflection {float(np.max(ratio * length)):.2f} mm is beyond what the elastica of length "
            f"{float(np.max(length)):.1f} mm reaches with the tip on the platform"
        )
    positive = ratio > 0
    safe = np.where(positive, np.maximum(ratio, _Y_TABLE[0]), _Y_TABLE[0])
    phi = _invert(safe, _Y_TABLE, 1)
    alpha = _closed_form(phi)[0]
    alpha = np.where(ratio < _Y_TABLE[0], 3.0 * ratio, alpha)  # linear range
    return np.where(positive, alpha, 0.0) * np.asarray(ei_nmm2, dtype=float) / length**2


def euler_bernoulli_tip_angle(force_n, *, length_mm, ei_nmm2):
    """Small-deflection slope at the loaded end, F L^2 / (2 E I) (rad).  Not the paper's F L / (2EI)."""
    return np.asarray(force_n, dtype=float) * np.asarray(length_mm, dtype=float) ** 2 / (2.0 * np.asarray(ei_nmm2))


def euler_bernoulli_deflection(force_n, *, length_mm, ei_nmm2):
    """Small-deflection tip deflection F L^3 / (3 E I) (mm)."""
    return np.asarray(force_n, dtype=float) * np.asarray(length_mm, dtype=float) ** 3 / (3.0 * np.asarray(ei_nmm2))


@dataclass(frozen=True)
class ElasticaShape:
    """A deformed centerline, clamp at the origin, x along the clamped direction, y toward the deflection.

    Attributes
    ----------
    s_mm, x_mm, y_mm : (N,) float, mm
        Arc length and position along the centerline, clamp to tip.
    theta_rad : (N,) float, rad
        Tangent angle below the clamped direction.
    force_n : float, N
    length_mm : float, mm
    """

    s_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    theta_rad: np.ndarray
    force_n: float
    length_mm: float

    @property
    def tip_angle_rad(self) -> float:
        return float(self.theta_rad[-1])

    @property
    def deflection_mm(self) -> float:
        return float(self.y_mm[-1])

    @property
    def tip_x_mm(self) -> float:
        return float(self.x_mm[-1])

    @property
    def metric_per_mm(self) -> float:
        """The paper's bending metric M = phi / s with s the arc length (rad/mm)."""
        return self.tip_angle_rad / self.length_mm

    def points_mm(self) -> np.ndarray:
        """(N, 2) float, mm: the centerline as [x, y] rows."""
        return np.column_stack([self.x_mm, self.y_mm])


def shape_for_force(force_n: float, *, length_mm: float, ei_nmm2: float, n_points: int = 201) -> ElasticaShape:
    """The deformed centerline of the uniform elastica under a vertical tip force, sampled uniformly in s.

    Parameters
    ----------
    force_n : float, N
    length_mm : float, mm
    ei_nmm2 : float, N mm^2
    n_points : int
        Number of samples clamp to tip, inclusive.
    """
    alpha = float(force_n) * length_mm**2 / float(ei_nmm2)
    s = np.linspace(0.0, 1.0, int(n_points))
    if alpha < 2e-6:  # linear theory is exact to ~1e-12 here; the elliptic form cancels badly
        theta = alpha * (s - s**2 / 2)
        y = alpha * (s**2 / 2 - s**3 / 6)
        x = s - alpha**2 * (s**3 / 6 - s**4 / 8 + s**5 / 40)
    else:
        phi = float(tip_angle_for_alpha(alpha))
        _, _, _, m, psi0 = _closed_form(phi)
        ra = np.sqrt(alpha)
        u = ellipkinc(psi0, m) + ra * s
        psi = ellipj(u, m)[3]
        x = 2.0 * np.sqrt(m) * (np.cos(psi0) - np.cos(psi)) / ra
        y = s - 2.0 * (ellipeinc(psi, m) - ellipeinc(psi0, m)) / ra
        theta = np.arcsin(np.clip(2.0 * m * np.sin(psi) ** 2 - 1.0, -1.0, 1.0))
    return ElasticaShape(
        s_mm=s * length_mm,
        x_mm=x * length_mm,
        y_mm=y * length_mm,
        theta_rad=theta,
        force_n=float(force_n),
        length_mm=float(length_mm),
    )
