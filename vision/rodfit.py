"""A smooth rod model fitted to centerline points: the tangent angle as a low-order series in arc length.

    theta(v) = sum_k a_k T_k(2 v - 1),   c(v L) = c0 + L int_0^v (cos theta, sin theta) dv',   v in [0, 1]

(T_k Chebyshev polynomials, v = s / L), with the curve's ends constrained onto the two measured end-face
lines.  The tip tangent theta(1) is the model's own, not a derivative of a smoothing spline: natural end
conditions force zero curvature at the ends and bias the tip angle (the clamp end of a cantilever carries
the largest curvature).

The fit minimizes orthogonal distances by Levenberg-Marquardt with an analytic Jacobian: every evaluation
re-projects each point onto the curve (its foot v_i and the normal there) and the step solves the linearized
point-to-line problem.  Huber weights keep a few stray points from pulling the curve.  The series order is chosen by
BIC between ``min_degree`` and ``max_degree``: a slight bend needs few terms, and fewer terms make the end
tangents far less noisy; a large-deflection elastica needs 6 to 8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as C

from vision.constants import MAD_TO_SIGMA
from vision.errors import FitError

_GRID = 1025  # integration nodes along the curve
_NEFF = 2.0  # points per independent edge error (see fit_rod)
#: Newton steps re-projecting the points' feet at each evaluation: the feet move little between LM steps, so
#: a few settle them to far below the points' scatter.
FOOT_NEWTON_STEPS = 3
#: Feet may lie a little beyond the ends (fractions of the length), where the curve goes on straight along
#: the end tangent: points just past an end face still pull on its tangent, not on a clipped foot.
FOOT_V_MIN, FOOT_V_MAX = -0.02, 1.02
#: Levenberg-Marquardt stops after this many steps (a cap, not a tolerance: chosen on the benches in tests/vision) ...
LM_MAX_ITERATIONS = 40
#: ... starting from this damping, divided by this on a step that lowers the cost (down to the floor) and
#: multiplied by this on one that does not; past the ceiling no step helps and it stops ...
LM_LAMBDA_START = 1e-4
LM_LAMBDA_DOWN = 4
LM_LAMBDA_MIN = 1e-9
LM_LAMBDA_UP = 8
LM_LAMBDA_MAX = 1e8
#: ... as it does when a step moves the start point and length by less than this fraction of the length and
#: the coefficients by less than this (rad): far below what the points resolve.
LM_STEP_TOL_LENGTH = 1e-7
LM_STEP_TOL_COEF = 1e-9
#: The damping's diagonal gets this fraction of its trace, so that a parameter the points do not see (a
#: coefficient on a short tube) is still damped.
LM_DIAG_FLOOR = 1e-12
#: Each end-face constraint weighs this times sqrt(N) (like many points): the curve must end on the faces.
END_CONSTRAINT_WEIGHT = 10.0
#: The Huber scale is at least this many robust sigmas of the first residuals (on top of ``huber``): a noisy
#: photo's points are not all strays.
HUBER_SIGMAS = 2.5
#: The correlation length sums the residuals' autocorrelation up to this many lags, and up to a quarter
#: (length over this) of the sequence: beyond, too few pairs estimate it ...
MAX_LAG = 60
LAG_DIVISOR = 4
#: ... stopping where it falls below this (noise about 0 beyond the correlated stretch) ...
RHO_CUTOFF = 0.05
#: ... and needs at least this many residuals.
MIN_RESIDUALS = 8
#: See fit_rod's ``face_tolerance_rad``: an order whose end tangents leave a face this far off square is
#: passed over when another fits square (the faces are cut and held square; a high order can swing its end).
FACE_TOLERANCE_RAD = np.deg2rad(0.5)
#: A fit needs this many times (max_degree + 3) points: fewer leave the highest order tried unconstrained.
MIN_POINTS_PER_PARAM = 3
#: The default Huber scale, as a fraction of the tube's length.
HUBER_FRACTION = 1e-3
#: The first guess of the tangent angle takes chords over this fraction (1 / this) of the points either side:
#: midpoints are too noisy point to point ...
CHORD_DIVISOR = 20
#: ... fitted by a series of at most this order (a first guess only; the fit raises the order).
MAX_INIT_DEGREE = 3
#: A residual counts in the order's BIC at most this many Huber scales: a few strays must not pick the order.
RSS_CLIP_HUBERS = 3
#: The BIC's effective point count is at least this many per parameter, so that a heavily correlated photo
#: still weighs its fit against its parameters.
MIN_NEFF_PER_PARAM = 4.0


@dataclass(frozen=True)
class RodFit:
    """The fitted curve.

    Attributes
    ----------
    length : float
        Arc length L between the two end faces (units of the input points).
    c0 : (2,) float
        Start point (on the start face line).
    coef : (K + 1,) float
        Chebyshev coefficients of theta (rad) over v = s / L in [0, 1].
    residuals : (N,) float
        Signed orthogonal distances of the input points to the curve.
    s_points : (N,) float
        Arc length of each input point's foot on the curve.
    """

    length: float
    c0: np.ndarray
    coef: np.ndarray
    residuals: np.ndarray
    s_points: np.ndarray

    @property
    def degree(self) -> int:
        return len(self.coef) - 1

    def theta(self, s):
        """Tangent angle (rad, in the input frame's x -> y sense) at arc lengths s."""
        return C.chebval(2.0 * np.asarray(s, float) / self.length - 1.0, self.coef)

    def curve(self, n: int = _GRID):
        """(s (n,), points (n, 2), theta (n,)) sampled evenly from 0 to L."""
        v = np.linspace(0.0, 1.0, n)
        th = C.chebval(2 * v - 1, self.coef)
        g = _cumtrapz(np.column_stack([np.cos(th), np.sin(th)]), 1.0 / (n - 1))
        return v * self.length, self.c0 + self.length * g, th

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2)))


def _cumtrapz(f, h):
    """Cumulative trapezoid integral along axis 0, starting at 0."""
    out = np.zeros_like(f)
    out[1:] = np.cumsum(0.5 * (f[1:] + f[:-1]), axis=0) * h
    return out


_V = np.linspace(0.0, 1.0, _GRID)
_H = 1.0 / (_GRID - 1)


def _basis(k):
    return C.chebvander(2 * _V - 1, k)  # (GRID, k + 1)


def _interp_rows(table, v):
    """Linear interpolation of rows of ``table`` (GRID, ...) at fractions v (N,)."""
    f = np.clip(v, 0.0, 1.0) * (_GRID - 1)
    i = np.clip(f.astype(int), 0, _GRID - 2)
    w = f - i
    shape = (-1,) + (1,) * (table.ndim - 1)
    return table[i] * (1 - w).reshape(shape) + table[i + 1] * w.reshape(shape)


def _feet(points, c0, length, g, th, v):
    """Re-project points onto the curve: Newton steps on v from the previous feet."""
    for _ in range(FOOT_NEWTON_STEPS):
        p = c0 + length * _interp_rows(g, v)
        a = _interp_rows(th, v)
        t = np.column_stack([np.cos(a), np.sin(a)])
        v = np.clip(v + np.sum((points - p) * t, axis=1) / length, FOOT_V_MIN, FOOT_V_MAX)
    return v


def _evaluate(points, v, c0, length, coef, basis, q0, n0, q1, n1):
    """Residuals (with feet re-projected from v) and their Jacobian at one parameter set."""
    k = basis.shape[1] - 1
    th = basis @ coef
    g = _cumtrapz(np.column_stack([np.cos(th), np.sin(th)]), _H)
    v = _feet(points, c0, length, g, th, v)
    vc = np.clip(v, 0.0, 1.0)
    a = _interp_rows(th, vc)
    # beyond the ends (v outside [0, 1]) the curve continues straight along the end tangent
    p = c0 + length * _interp_rows(g, vc) + length * (v - vc)[:, None] * np.column_stack([np.cos(a), np.sin(a)])
    nrm = np.column_stack([-np.sin(a), np.cos(a)])
    r = np.sum((points - p) * nrm, axis=1)
    # d c(v) / d a_j = L int_0^v (-sin th, cos th) T_j dv'
    nb = _cumtrapz(np.stack([-np.sin(th), np.cos(th)], 1)[:, :, None] * basis[:, None, :], _H)  # (GRID, 2, k+1)
    j_a = -np.einsum("ni,nik->nk", nrm, length * _interp_rows(nb, vc))
    jac = np.hstack([-nrm, -np.sum(nrm * _interp_rows(g, vc), axis=1)[:, None], j_a])
    # end constraints: (c(0) - q0) . n0 = 0 and (c(1) - q1) . n1 = 0
    e = np.array([(c0 - q0) @ n0, (c0 + length * g[-1] - q1) @ n1])
    j_e = np.vstack([np.concatenate([n0, [0.0], np.zeros(k + 1)]),
                     np.concatenate([n1, [n1 @ g[-1]], length * n1 @ nb[-1]])])
    return v, r, jac, e, j_e


def _huber_cost(r, e, cut, wc):
    a = np.abs(r)
    return float(np.sum(np.where(a <= cut, a * a, 2 * cut * a - cut * cut)) + wc * wc * np.sum(e * e))


def _prior_rows(priors, k):
    """Jacobian rows (P, 3 + k + 1) and targets of end-angle priors [(v_end in {0, 1}, angle, weight)]."""
    rows, target = [], []
    for v_end, angle, weight in priors:
        t = np.ones(k + 1) if v_end == 1 else (-1.0) ** np.arange(k + 1)  # T_j(+-1)
        rows.append(np.concatenate([np.zeros(3), weight * t]))
        target.append(weight * angle)
    return np.array(rows).reshape(-1, k + 4), np.array(target)


def _solve(points, v, c0, length, coef, q0, n0, q1, n1, huber, iters=LM_MAX_ITERATIONS, priors=()):
    """Levenberg-Marquardt on (c0, L, coef), feet re-projected at every evaluation, Huber-weighted."""
    k = len(coef) - 1
    basis = _basis(k)
    n = len(points)
    wc = END_CONSTRAINT_WEIGHT * np.sqrt(n)
    x = np.concatenate([c0, [length], coef])
    j_p, t_p = _prior_rows(priors, k)
    v, r, jac, e, j_e = _evaluate(points, v, x[:2], x[2], x[3:], basis, q0, n0, q1, n1)
    cut = max(huber, HUBER_SIGMAS * MAD_TO_SIGMA * float(np.median(np.abs(r))))
    cost = _huber_cost(r, e, cut, wc) + float(np.sum((j_p @ x - t_p) ** 2))
    lam = LM_LAMBDA_START
    for _ in range(iters):
        w = np.where(np.abs(r) <= cut, 1.0, cut / np.maximum(np.abs(r), 1e-300))
        rp = j_p @ x - t_p
        jtj = (jac * w[:, None]).T @ jac + wc * wc * j_e.T @ j_e + j_p.T @ j_p
        grad = (jac * w[:, None]).T @ r + wc * wc * j_e.T @ e + j_p.T @ rp
        diag = np.diag(jtj).copy() + LM_DIAG_FLOOR * np.trace(jtj)
        while True:
            try:
                step = np.linalg.solve(jtj + lam * np.diag(diag), -grad)
            except np.linalg.LinAlgError:
                step = np.zeros_like(x)
            xn = x + step
            ok = xn[2] > 0
            if ok:
                vn, rn, jn, en, jen = _evaluate(points, v, xn[:2], xn[2], xn[3:], basis, q0, n0, q1, n1)
                cn = _huber_cost(rn, en, cut, wc) + float(np.sum((j_p @ xn - t_p) ** 2))
                ok = np.isfinite(cn) and cn <= cost
            if ok:
                x, v, r, jac, e, j_e, cost = xn, vn, rn, jn, en, jen, cn
                lam = max(lam / LM_LAMBDA_DOWN, LM_LAMBDA_MIN)
                break
            lam *= LM_LAMBDA_UP
            if lam > LM_LAMBDA_MAX:
                break
        if lam > LM_LAMBDA_MAX or (np.max(np.abs(step[:3])) < LM_STEP_TOL_LENGTH * x[2]
                                   and np.max(np.abs(step[3:])) < LM_STEP_TOL_COEF):
            break
    return x[:2], float(x[2]), x[3:], v, r


def correlation_length(residuals: np.ndarray, *, max_lag: int = MAX_LAG) -> float:
    """Points per independent error in a sequence of residuals: the integrated autocorrelation time.

    Clean edges err independently every couple of points (blur, the pixel grid); a printed grid's lines or
    a shadow along an edge make errors that last tens of points, and counting those points as independent
    would let the fit chase them.  Returns at least ``_NEFF``.
    """
    r = np.asarray(residuals, float)
    r = r - np.median(r)
    v = float(np.sum(r * r))
    if len(r) < MIN_RESIDUALS or v <= 0:
        return _NEFF
    tau = 1.0
    for k in range(1, min(max_lag, len(r) // LAG_DIVISOR)):
        rho = float(np.sum(r[:-k] * r[k:])) / v
        if rho < RHO_CUTOFF:
            break
        tau += 2.0 * rho
    return float(max(_NEFF, tau))


def _face_misfit(theta, normal):
    """Angle (rad) between the tangent at angle theta and the face normal line (either orientation)."""
    return float(np.arccos(min(1.0, abs(np.cos(theta) * normal[0] + np.sin(theta) * normal[1]))))


def fit_rod(points: np.ndarray, *, s_init: np.ndarray, length_init: float, start_line: tuple, end_line: tuple,
            min_degree: int = 2, max_degree: int = 8, huber: float | None = None,
            face_tolerance_rad: float = FACE_TOLERANCE_RAD, start_angle: tuple | None = None,
            end_angle: tuple | None = None, point_sigma: float | None = None,
            points_per_error: float = _NEFF) -> RodFit:
    """Fit the rod model to ordered centerline points between two end-face lines.

    Parameters
    ----------
    points : (N, 2) float
        Midpoints between the silhouette edges, ordered from the start (clamp) end.  Any length unit.
    s_init : (N,) float
        Initial arc length of each point from the start face.
    length_init : float
        Initial arc length between the faces.
    start_line, end_line : ((2,) point, (2,) unit normal)
        The end-face lines; the curve starts on one and ends on the other.
    min_degree, max_degree : int
        Range of the angle series' order; the order is chosen by BIC.
    huber : float, optional
        Residual size (points' unit) beyond which points are down-weighted; default ``HUBER_FRACTION`` of the length.
    face_tolerance_rad : float, rad
        An order whose end tangents leave either end face more than this off square is passed over when
        another order fits square: the faces are cut (tip) and held (jaws) square to the axis, while a
        high order that BIC likes can swing its last degrees where only one edge is visible (the tip
        pressing on the platform), putting the slope angle degrees off with a tiny position residual.
    start_angle, end_angle : (float, float), optional, rad
        Measured tangent angle at an end and its standard error: the tip face's normal (a square cut) or the
        clamped direction.  Each enters the fit as one more observation, so it decides the end tangent only
        where the edges leave it loose (one edge hidden by the platform along the last centimetres).
    point_sigma : float, optional
        Scatter of one input point (points' unit), which weighs the angles against the points; default
        ``huber``.
    points_per_error : float
        How many consecutive points share one independent error (see :func:`correlation_length`): the
        order's BIC and the end angles' weight count the points as that many times fewer.

    Raises
    ------
    FitError
        Too few points, or no convergence.
    """
    points = np.asarray(points, float)
    n = len(points)
    if n < MIN_POINTS_PER_PARAM * (max_degree + 3):
        raise FitError(f"only {n} edge points along the tube; the silhouette is too short or too broken to fit")
    q0, n0 = (np.asarray(v_, float) for v_ in start_line)
    q1, n1 = (np.asarray(v_, float) for v_ in end_line)
    length = float(length_init)
    hub = float(huber) if huber is not None else HUBER_FRACTION * length
    v = np.clip(np.asarray(s_init, float) / length, 0.0, 1.0)
    kk = max(1, n // CHORD_DIVISOR)
    i = np.arange(n)
    d = points[np.minimum(i + kk, n - 1)] - points[np.maximum(i - kk, 0)]
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    coef = C.chebfit(2 * v - 1, ang, min(min_degree, MAX_INIT_DEGREE))
    c0 = points[0] - (points[0] - q0) @ n0 * n0
    c0 = c0 - (c0 - q0) @ n0 * n0
    sig = float(point_sigma) if point_sigma is not None else hub
    priors = []
    for v_end, spec in ((0, start_angle), (1, end_angle)):
        if spec is None or not np.isfinite(spec[1]) or spec[1] <= 0:
            continue
        near = float(C.chebval(2.0 * v_end - 1.0, coef))
        a = near + float(np.angle(np.exp(1j * (float(spec[0]) - near))))  # the same turn as the data
        priors.append((v_end, a, sig * np.sqrt(points_per_error) / float(spec[1])))
    best = None
    best_square = None
    for k in range(min_degree, max_degree + 1):
        start = np.concatenate([coef, np.zeros(max(0, k + 1 - len(coef)))])[: k + 1]
        c0_k, len_k, coef_k, v_k, r_k = _solve(points, v, c0, length, start, q0, n0, q1, n1, hub, priors=priors)
        if not (np.isfinite(len_k) and len_k > 0 and np.all(np.isfinite(coef_k))):
            continue
        rss = float(np.sum(np.minimum(r_k**2, (RSS_CLIP_HUBERS * hub) ** 2)))
        # edge errors are correlated over several pixels (blur, pixel-grid phase), so the points carry far
        # less independent information than their number: BIC on an effective count keeps the order honest
        n_eff = max(n / points_per_error, MIN_NEFF_PER_PARAM * (k + 4))
        bic = n_eff * np.log(rss / n + 1e-300) + (k + 4) * np.log(n_eff)
        if best is None or bic < best[0]:
            best = (bic, c0_k, len_k, coef_k, v_k, r_k)
        off = max(_face_misfit(C.chebval(-1.0, coef_k), n0), _face_misfit(C.chebval(1.0, coef_k), n1))
        if off <= face_tolerance_rad and (best_square is None or bic < best_square[0]):
            best_square = (bic, c0_k, len_k, coef_k, v_k, r_k)
        # warm start the next order from this one
        c0, length, coef, v = c0_k, len_k, coef_k, v_k
    if best is None:
        raise FitError("the rod model fit did not converge; check the overlay for clutter touching the tube")
    _, c0, length, coef, v, r = best_square if best_square is not None else best
    return RodFit(float(length), np.asarray(c0, float), np.asarray(coef, float), r, v * length)
