"""Elastica of an end-loaded cantilever whose bending stiffness varies along its length.

Same load case as :mod:`mechanics.elastica` (vertical tip force, frictionless platform):

    x' = cos theta,  y' = sin theta,  theta' = F (x_tip - x(s)) / EI(s),  theta(0) = 0

with the unknown tip abscissa x_tip found by shooting (x(L) must equal the x_tip the moment assumed; the
residual is monotone in x_tip, so a bracketing root-finder is safe).  With a constant EI it reproduces the
closed form to ~1e-9 L.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from mechanics.elastica import ElasticaShape


def _stiffness_function(ei_nmm2, length_mm: float) -> Callable[[float], float]:
    if callable(ei_nmm2):
        return ei_nmm2
    s_grid, ei_grid = (np.asarray(a, dtype=float) for a in ei_nmm2)
    if s_grid.ndim != 1 or s_grid.shape != ei_grid.shape or s_grid.size < 2:
        raise ValueError("ei_nmm2 must be a callable or a pair (s_mm, ei_nmm2) of equal 1-D arrays")
    if np.any(ei_grid <= 0):
        raise ValueError("bending stiffness EI must be > 0 everywhere")
    if s_grid[0] > 1e-9 or s_grid[-1] < length_mm - 1e-9:
        raise ValueError(f"the stiffness profile must cover s = 0 .. {length_mm} mm")
    return lambda s: float(np.interp(s, s_grid, ei_grid))


def shape_varying_section(
    ei_nmm2,
    *,
    length_mm: float,
    force_n: float,
    n_points: int = 201,
    rtol: float = 1e-10,
) -> ElasticaShape:
    """Deformed centerline of a cantilever of varying stiffness under a vertical tip force.

    Parameters
    ----------
    ei_nmm2 : callable s_mm -> EI, or tuple (s_mm (K,), ei (K,))
        Bending stiffness E I(s) in N mm^2 along the arc length from the clamp (s = 0) to the tip.
    length_mm : float, mm
        Free length.
    force_n : float, N
        Vertical tip force.
    n_points : int
        Samples of the returned shape, uniform in s.
    rtol : float
        Relative tolerance of the integration.

    Returns
    -------
    ElasticaShape
    """
    ei = _stiffness_function(ei_nmm2, length_mm)
    f = float(force_n)
    s_eval = np.linspace(0.0, length_mm, int(n_points))

    def integrate(x_tip: float, dense: bool = False):
        def rhs(s, z):
            return [np.cos(z[2]), np.sin(z[2]), f * (x_tip - z[0]) / ei(s)]

        return solve_ivp(
            rhs, (0.0, length_mm), [0.0, 0.0, 0.0], rtol=rtol, atol=rtol * length_mm,
            t_eval=s_eval if dense else None, method="DOP853",
        )

    if f == 0.0:
        x_tip = length_mm
    else:
        x_tip = brentq(lambda xt: integrate(xt).y[0, -1] - xt, 0.0, length_mm, xtol=1e-12 * length_mm)
    sol = integrate(x_tip, dense=True)
    return ElasticaShape(
        s_mm=s_eval, x_mm=sol.y[0], y_mm=sol.y[1], theta_rad=sol.y[2], force_n=f, length_mm=float(length_mm)
    )
