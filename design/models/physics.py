"""Physics methods: the rig's load case through the large-deflection elastica (and Euler-Bernoulli, to show
how far off small-deflection theory is), with one fitted effective modulus.

The tubes are viscoelastic, so the modulus that explains a photo taken during a force hold lies between the
relaxed and the instantaneous one.  Under a held force it is the creep modulus 1 / J(t_photo); with the same
hold for every test it is one number for the material, which is what we fit.  One parameter is all the
campaign needs: the rig applies one load, so the geometry alone (through I(D, t)) must explain the spread.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from scipy.optimize import minimize_scalar

import mechanics
from design.models.base import (ALPHA_MAX, Envelope, LoadCase, ThicknessModel, elastica_metric_per_mm,
                                elastica_thickness_mm)
from design.models.data import TrainingData


def elastica_tip_angle_rad(data: TrainingData, modulus_mpa: float) -> np.ndarray:
    """Tip angle (rad) the elastica predicts for each measured tube under the force it really carried."""
    i = mechanics.second_moment_mm4(data.diameter_mm, data.thickness_mm)
    alpha = data.force_n * data.free_length_mm**2 / (modulus_mpa * i)
    return mechanics.tip_angle_for_alpha(np.minimum(alpha, ALPHA_MAX))


#: The modulus fit's numbers, shared with its lock-step leave-one-out (which must take the same steps):
#: phi is floored at this (rad) so that alpha_for_tip_angle stays finite for a tube that did not bend,
_PHI_FLOOR_RAD = 1e-9
#: the search spans e0 * exp(+-2) around the small-angle start e0 (a factor 7.4 each way, MPa),
_LOG_E_HALF_WIDTH = 2.0
#: and stops at this width in log E (1e-10 relative in E: far below what 45 tubes resolve).
_LOG_E_XATOL = 1e-10


def fit_elastica_modulus_mpa(data: TrainingData) -> float:
    """Least-squares effective modulus (MPa) of the elastica in the measured tip angles.

    The residual is in phi itself (not log phi or M) because the photo measures the angle with a roughly
    constant absolute error; that weighs the soft, well-resolved tubes most, as maximum likelihood should.
    """
    i = mechanics.second_moment_mm4(data.diameter_mm, data.thickness_mm)
    alpha = mechanics.alpha_for_tip_angle(np.clip(data.phi_rad, _PHI_FLOOR_RAD, mechanics.elastica.PHI_MAX))
    e0 = float(np.median(data.force_n * data.free_length_mm**2 / (alpha * i)))

    def cost(log_e):
        return float(np.sum((elastica_tip_angle_rad(data, np.exp(log_e)) - data.phi_rad) ** 2))

    res = minimize_scalar(cost, bounds=(np.log(e0) - _LOG_E_HALF_WIDTH, np.log(e0) + _LOG_E_HALF_WIDTH),
                          method="bounded", options={"xatol": _LOG_E_XATOL})
    return float(np.exp(res.x))


def _bounded_minimum_many(cost, lo, hi, *, xatol, maxfun=500):
    """Brent's bounded scalar minimisation of k independent problems in lock-step.

    A transcription of scipy's ``minimize_scalar(method="bounded")`` (``_minimize_scalar_bounded``, 1.17)
    with every scalar of its state an array over the problems: each problem takes the same steps, on the same
    floating-point numbers, as scipy takes on it alone, and stops when scipy would; only the cost is
    evaluated for all the problems still running at once.

    Parameters
    ----------
    cost : callable(x (j,), which (j,) int) -> (j,)
        The cost of problem ``which[r]`` at ``x[r]``.
    lo, hi : (k,) float
        The bounds of each problem.
    xatol : float
        scipy's ``xatol``.

    Returns
    -------
    (k,) float
        scipy's ``res.x`` of each problem.
    """
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = np.array(lo, float), np.array(hi, float)
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc.copy(), fulc.copy()
    rat, e = np.zeros_like(a), np.zeros_like(a)
    fx = cost(xf, np.arange(a.size))
    ffulc, fnfc = fx.copy(), fx.copy()
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * np.abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    num = 1
    run = np.abs(xf - xm) > (tol2 - 0.5 * (b - a))
    while np.any(run):
        with np.errstate(divide="ignore", invalid="ignore"):  # a rejected parabola's step is never used
            parabolic = np.abs(e) > tol1
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            p = np.where(q > 0.0, -p, p)
            q = np.abs(q)
            accept = (parabolic & (np.abs(p) < np.abs(0.5 * q * e)) & (p > q * (a - xf))
                      & (p < q * (b - xf)))
            step = (p + 0.0) / q
        near = ((xf + step - a) < tol2) | ((b - (xf + step)) < tol2)
        step = np.where(near, tol1 * (np.sign(xm - xf) + ((xm - xf) == 0)), step)
        e_golden = np.where(xf >= xm, a - xf, b - xf)
        e = np.where(accept, rat, e_golden)
        rat = np.where(accept, step, golden_mean * e_golden)
        x = xf + (np.sign(rat) + (rat == 0)) * np.maximum(np.abs(rat), tol1)
        which = np.flatnonzero(run)
        fu = np.full_like(a, np.inf)
        fu[which] = cost(x[which], which)
        num += 1
        better = run & (fu <= fx)
        worse = run & ~(fu <= fx)
        to_nfc = worse & ((fu <= fnfc) | (nfc == xf))
        to_fulc = worse & ~to_nfc & ((fu <= ffulc) | (fulc == xf) | (fulc == nfc))
        a = np.where(better & (x >= xf), xf, np.where(worse & (x < xf), x, a))
        b = np.where(better & (x < xf), xf, np.where(worse & (x >= xf), x, b))
        fulc, ffulc = (np.where(better | to_nfc, nfc, np.where(to_fulc, x, fulc)),
                       np.where(better | to_nfc, fnfc, np.where(to_fulc, fu, ffulc)))
        nfc, fnfc = np.where(better, xf, np.where(to_nfc, x, nfc)), np.where(better, fx, np.where(to_nfc, fu, fnfc))
        xf, fx = np.where(better, x, xf), np.where(better, fu, fx)
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * np.abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxfun:
            break
        run = run & (np.abs(xf - xm) > (tol2 - 0.5 * (b - a)))
    return xf


_LAST_MODULI: list = []  # [(digest of the campaign's arrays, its fold moduli)]: elastica and elastica-gp share


def loo_moduli_mpa(data: TrainingData) -> np.ndarray:
    """The elastica modulus of every leave-one-out fold: entry i is ``fit_elastica_modulus_mpa`` on the campaign
    without tube i, to the bit (the same start, the same bounded search, the same costs), all folds at once.

    The last campaign's are remembered (by a digest of the arrays the fit reads): the ``elastica`` and the
    ``elastica-gp`` folds both need them.

    Returns
    -------
    (m,) float, MPa, read-only
    """
    h = hashlib.sha256()
    for a in (data.diameter_mm, data.thickness_mm, data.force_n, data.free_length_mm, data.phi_rad):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    if not (_LAST_MODULI and _LAST_MODULI[0][0] == h.digest()):
        e = _loo_moduli_mpa(data)
        e.flags.writeable = False
        _LAST_MODULI[:] = [(h.digest(), e)]
    return _LAST_MODULI[0][1]


def _loo_moduli_mpa(data):
    n = len(data)
    keep = np.array([np.flatnonzero(np.arange(n) != i) for i in range(n)])  # (m, m - 1): fold i's tubes
    d, t, f, free, phi = (a[keep] for a in (data.diameter_mm, data.thickness_mm, data.force_n,
                                             data.free_length_mm, data.phi_rad))
    i = mechanics.second_moment_mm4(d, t)
    alpha = mechanics.alpha_for_tip_angle(np.clip(phi, _PHI_FLOOR_RAD, mechanics.elastica.PHI_MAX))
    e0 = np.array([float(np.median(row)) for row in f * free**2 / (alpha * i)])
    load = f * free**2

    def cost(log_e, which):  # fit_elastica_modulus_mpa's cost of each fold in ``which``
        alpha = load[which] / (np.exp(log_e)[:, None] * i[which])
        angle = mechanics.tip_angle_for_alpha(np.minimum(alpha, ALPHA_MAX))
        return np.sum((angle - phi[which]) ** 2, axis=1)

    return np.exp(_bounded_minimum_many(cost, np.log(e0) - _LOG_E_HALF_WIDTH, np.log(e0) + _LOG_E_HALF_WIDTH,
                                        xatol=_LOG_E_XATOL))


class _OneModulusModel(ThicknessModel):
    """A physics model whose only fitted parameter is an effective modulus (MPa)."""

    def __init__(self, *, modulus_mpa: float, **kwargs):
        super().__init__(**kwargs)
        self.modulus_mpa = float(modulus_mpa)

    def parameters(self):
        return {"modulus_mpa": self.modulus_mpa}

    @classmethod
    def from_parameters(cls, params, *, envelope, load_case, **kwargs):
        return cls(modulus_mpa=float(params["modulus_mpa"]), envelope=envelope, load_case=load_case, **kwargs)


class ElasticaModel(_OneModulusModel):
    """Closed-form end-loaded elastica with one fitted effective modulus; exact inverse (no table).

    Forward: alpha = F L^2 / (E I(D, t)), phi = elastica tip angle, M = phi / L.
    Inverse: phi = M L -> alpha (closed form) -> I = F L^2 / (alpha E) -> t from I(D, t).
    """

    method = "elastica"
    _tabulate = False
    _verify_clips = False  # the inverse is exact, so a raw t past a bound is an unreachable ask

    @classmethod
    def fit(cls, data: TrainingData, *, envelope: Envelope, load_case: LoadCase, seed: int = 0) -> "ElasticaModel":
        return cls(modulus_mpa=fit_elastica_modulus_mpa(data), envelope=envelope, load_case=load_case)

    @classmethod
    def leave_one_out(cls, data, *, full, seed=0):
        """The refit of every fold, exactly: each fold's modulus (:func:`loo_moduli_mpa`), then that fold's
        closed-form inverse and forward."""
        t_hat, m_fwd = np.empty(len(data)), np.empty(len(data))
        for i, e in enumerate(loo_moduli_mpa(data)):
            fold = cls(modulus_mpa=e, envelope=full.envelope, load_case=full.load_case)
            t_hat[i] = fold.thickness_mm(data.diameter_mm[i], data.metric_per_mm[i])
            m_fwd[i] = fold.metric_per_mm(data.diameter_mm[i], data.thickness_mm[i])
        return t_hat, m_fwd

    def _forward(self, d, t):
        return elastica_metric_per_mm(d, t, modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                      free_length_mm=self.free_length_mm)

    def _raw_inverse(self, d, m):
        t = elastica_thickness_mm(d, m, modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                  free_length_mm=self.free_length_mm)
        return np.where(np.isnan(t), np.nan, np.maximum(t, 0.0))


class EulerBernoulliModel(_OneModulusModel):
    """Small-deflection theory, phi = F L^2 / (2 E I), with one least-squares modulus; shown for comparison.

    At the rig's 5-70 degree tip angles the linear slope overstates the rotation of soft tubes (the elastica
    stiffens as the tip turns and the moment arm shortens), so no single E fits both ends of the campaign.
    """

    method = "euler-bernoulli"
    _tabulate = False
    _verify_clips = False

    @classmethod
    def fit(cls, data, *, envelope, load_case, seed=0):
        # phi = c / E with c = F L^2 / (2 I): linear least squares in 1/E, closed form
        c = data.force_n * data.free_length_mm**2 / (2 * mechanics.second_moment_mm4(data.diameter_mm,
                                                                                     data.thickness_mm))
        inv_e = float(np.sum(c * data.phi_rad) / np.sum(c * c))
        return cls(modulus_mpa=1.0 / inv_e, envelope=envelope, load_case=load_case)

    @classmethod
    def leave_one_out(cls, data, *, full, seed=0):
        """Every fold refitted, in this process: a fold's fit is one closed-form sum, cheaper than a job."""
        n = len(data)
        t_hat, m_fwd = np.empty(n), np.empty(n)
        for i in range(n):
            fold = cls.fit(data.subset(np.arange(n) != i), envelope=full.envelope, load_case=full.load_case)
            t_hat[i] = fold.thickness_mm(data.diameter_mm[i], data.metric_per_mm[i])
            m_fwd[i] = fold.metric_per_mm(data.diameter_mm[i], data.thickness_mm[i])
        return t_hat, m_fwd

    def _forward(self, d, t):
        i = mechanics.second_moment_mm4(d, np.minimum(t, d / 2))
        return self.force_n * self.free_length_mm / (2 * self.modulus_mpa * i)

    def _raw_inverse(self, d, m):
        i = self.force_n * self.free_length_mm / (2 * self.modulus_mpa * m)
        return mechanics.thickness_for_second_moment(d, i)
