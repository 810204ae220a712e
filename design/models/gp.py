"""Physics plus a learned correction: the elastica with a fitted modulus, times exp(g(D, t)) where g is a
Gaussian-process regression of the residual of the log tip angle over (D, t).

log phi_measured - log phi_elastica(D, t; F_i, L_i, E) = g(D, t) + noise.

Choices (numpy/scipy only; scikit-learn is not a dependency):

- inputs scaled to the campaign's D and t ranges, so the length scales are fractions of the tested range;
- squared-exponential kernel with one length scale per input and a signal variance, zero prior mean (far from
  the data the model falls back to the plain elastica, which is the right extrapolation);
- noise variance sn^2 (phi_ref / phi_i)^2: the photo's error in phi is roughly constant, so in log phi it
  grows as 1 / phi; one fitted level sn^2 scales that known shape;
- hyper-parameters by maximum marginal likelihood (L-BFGS-B from three seeded starts).

Leave-one-out (:meth:`ElasticaGPModel.leave_one_out`, what ``cross_validate`` uses unless asked to refit):
every fold refits the elastica modulus, the input scaling, the noise weights and the GP posterior on its 44
tubes as a refit does, but keeps the **hyper-parameters of the full campaign** (length scales, signal and noise
variance) instead of re-maximising the marginal likelihood per fold (the usual practice, Rasmussen & Williams
2006, Sec. 5.4.2).  Re-optimising them was 90 % of the cost.  On simulated 45-tube campaigns (seeds 0-4)
the LOO achieved-M RMS moves by at most 0.002 %-points and the forward-M RMS by 0.005, one tube's t_hat by
up to 0.09 mm (``benchmarks/learn.py --auto`` prints it; ``tests/design/test_models_loo.py`` bounds it).
The closed form of their Eq. 5.12 is not used: it would also freeze the modulus and the residuals it
defines, so a tube would inform its own prediction through E; one 44 x 44 Cholesky per fold costs nothing.

On a campaign the elastica explains exactly (the simulator's own physics) the GP learns a near-zero signal
and the method reduces to ``elastica``; it earns its keep where the real material departs from one modulus
(e.g. a load-history dependence of the effective modulus across stiff and soft tubes).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from design.models.base import PHI_MAX, ThicknessModel, bisect_thickness_mm, clip_to_bounds, elastica_metric_per_mm
from design.models.data import TrainingData
from design.models.physics import elastica_tip_angle_rad, fit_elastica_modulus_mpa, loo_moduli_mpa


def _kernel(a, b, length, signal_var):
    """Squared-exponential kernel between inputs a (p, k) and b (q, k): (p, q)."""
    # summed one input at a time, the same additions as .sum(-1) over k < 8 terms, without the (p, q, k)
    # temporaries (a table's 64,000 points x 45 tubes x 2 is 46 MB each, and their page faults cost more)
    d2 = ((a[:, None, 0] - b[None, :, 0]) / length[0]) ** 2
    for c in range(1, a.shape[1]):
        d2 = d2 + ((a[:, None, c] - b[None, :, c]) / length[c]) ** 2
    return signal_var * np.exp(-0.5 * d2)


def _neg_log_marginal(theta, x, y, w):
    length, s2, n2 = np.exp(theta[:2]), np.exp(theta[2]), np.exp(theta[3])
    k = _kernel(x, x, length, s2) + np.diag(n2 * w + 1e-10)
    try:
        c = cho_factor(k, lower=True)
    except np.linalg.LinAlgError:
        return 1e10
    a = cho_solve(c, y)
    return float(0.5 * y @ a + np.log(np.diag(c[0])).sum() + 0.5 * y.size * np.log(2 * np.pi))


def fit_gp(x, y, w, *, seed=0):
    """Maximum-marginal-likelihood GP on inputs x (m, 2), targets y (m,), relative noise weights w (m,).

    Returns
    -------
    dict with length (2,), signal_var, noise_var, alpha (m,) = K^-1 y
    """
    rng = np.random.default_rng(seed)
    v = max(float(np.var(y)), 1e-8)
    starts = [np.array([np.log(0.3), np.log(0.3), np.log(v), np.log(0.5 * v)])]
    starts += [np.array([*rng.uniform(np.log(0.1), np.log(2.0), 2), np.log(v) + rng.normal(0, 1),
                         np.log(v) + rng.normal(-1, 1)]) for _ in range(2)]
    bounds = [(np.log(0.05), np.log(20.0))] * 2 + [(np.log(1e-10), np.log(1.0)), (np.log(1e-10), np.log(1.0))]
    best = None
    for s in starts:
        s = np.clip(s, [b[0] for b in bounds], [b[1] for b in bounds])
        res = minimize(_neg_log_marginal, s, args=(x, y, w), method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    length, s2, n2 = np.exp(best.x[:2]), float(np.exp(best.x[2])), float(np.exp(best.x[3]))
    return {"length": length, "signal_var": s2, "noise_var": n2, "alpha": posterior_weights(x, y, w, length, s2, n2)}


def posterior_weights(x, y, w, length, signal_var, noise_var):
    """alpha = K^-1 y of the GP with fixed hyper-parameters, K = k(x, x) + diag(noise_var w + 1e-10).

    Parameters
    ----------
    x : (m, 2) float, scaled inputs
    y : (m,) float, targets
    w : (m,) float, relative noise weights
    length : (2,) float, in units of x
    signal_var, noise_var : float, in units of y^2

    Returns
    -------
    (m,) float
    """
    k = _kernel(x, x, length, signal_var) + np.diag(noise_var * w + 1e-10)
    return cho_solve(cho_factor(k, lower=True), y)


def _gp_inputs(data: TrainingData, modulus_mpa: float):
    """What the GP is fitted to for one modulus: (targets (m,), x_offset (2,), x_scale (2,), x (m, 2),
    noise weights (m,)); the log tip-angle residual of the elastica over (D, t) scaled to the tested ranges."""
    resid = np.log(data.phi_rad) - np.log(elastica_tip_angle_rad(data, modulus_mpa))
    offset = np.array([data.diameter_mm.min(), data.thickness_mm.min()])
    scale = np.maximum(np.array([np.ptp(data.diameter_mm), np.ptp(data.thickness_mm)]), 1e-6)
    x = (np.column_stack([data.diameter_mm, data.thickness_mm]) - offset) / scale
    w = (np.median(data.phi_rad) / data.phi_rad) ** 2
    return resid, offset, scale, x, w


class ElasticaGPModel(ThicknessModel):
    """Elastica with a fitted modulus times a GP correction of the tip angle; inverted numerically."""

    method = "elastica-gp"

    def __init__(self, *, modulus_mpa, x_offset, x_scale, train_x, alpha, length, signal_var, noise_var, **kwargs):
        super().__init__(**kwargs)
        self.modulus_mpa = float(modulus_mpa)
        self.x_offset = np.asarray(x_offset, float)
        self.x_scale = np.asarray(x_scale, float)
        self.train_x = np.asarray(train_x, float).reshape(-1, 2)
        self.alpha = np.asarray(alpha, float)
        self.length = np.asarray(length, float)
        self.signal_var = float(signal_var)
        self.noise_var = float(noise_var)

    @classmethod
    def fit(cls, data: TrainingData, *, envelope, load_case, seed=0):
        e = fit_elastica_modulus_mpa(data)
        resid, offset, scale, x, w = _gp_inputs(data, e)
        gp = fit_gp(x, resid, w, seed=seed)
        return cls(modulus_mpa=e, x_offset=offset, x_scale=scale, train_x=x, alpha=gp["alpha"], length=gp["length"],
                   signal_var=gp["signal_var"], noise_var=gp["noise_var"], envelope=envelope, load_case=load_case)

    @classmethod
    def leave_one_out(cls, data, *, full, seed=0):
        """Every fold refitted with the full campaign's hyper-parameters (see the module docstring).

        Each fold's modulus (:func:`loo_moduli_mpa`, shared with ``elastica``), residuals, scaling, noise weights
        and posterior weights are its own; all folds are then inverted at once, by the same bisection a fold
        model's ``thickness_mm`` runs, with element i of every array belonging to fold i.
        """
        n = len(data)
        moduli = loo_moduli_mpa(data)
        offsets, scales = np.empty((n, 2)), np.empty((n, 2))
        train_x, alphas = np.empty((n, n - 1, 2)), np.empty((n, n - 1))
        for i in range(n):
            sub = data.subset(np.arange(n) != i)
            resid, offsets[i], scales[i], train_x[i], w = _gp_inputs(sub, moduli[i])
            alphas[i] = posterior_weights(train_x[i], resid, w, full.length, full.signal_var, full.noise_var)

        def forward(d, t):  # element i: fold i's _forward
            m = elastica_metric_per_mm(d, t, modulus_mpa=moduli, force_n=full.force_n,
                                       free_length_mm=full.free_length_mm)
            x = (np.column_stack([d, t]) - offsets) / scales
            k = full.signal_var * np.exp(-0.5 * (((x[:, None, :] - train_x) / full.length) ** 2).sum(-1))
            return np.minimum(m * np.exp((k * alphas).sum(1)), PHI_MAX / full.free_length_mm)

        d, m, t = data.diameter_mm, data.metric_per_mm, data.thickness_mm
        lo, hi = full.thickness_bounds_mm(d)
        a, b = full._search_range(d)
        t_hat = clip_to_bounds(bisect_thickness_mm(forward, d, m, a, b), lo, hi)
        return t_hat, forward(d, t)

    def correction(self, d, t):
        """g(D, t): the GP's mean log tip-angle correction (dimensionless), arrays broadcast."""
        d, t = np.broadcast_arrays(np.asarray(d, float), np.asarray(t, float))
        x = (np.column_stack([d.ravel(), t.ravel()]) - self.x_offset) / self.x_scale
        return (_kernel(x, self.train_x, self.length, self.signal_var) @ self.alpha).reshape(d.shape)

    def _forward(self, d, t):
        m = elastica_metric_per_mm(d, t, modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                   free_length_mm=self.free_length_mm)
        return np.minimum(m * np.exp(self.correction(d, t)), PHI_MAX / self.free_length_mm)

    def parameters(self):
        return {"modulus_mpa": self.modulus_mpa, "x_offset": self.x_offset.tolist(), "x_scale": self.x_scale.tolist(),
                "train_x": self.train_x.tolist(), "alpha": self.alpha.tolist(), "length": self.length.tolist(),
                "signal_var": self.signal_var, "noise_var": self.noise_var}

    @classmethod
    def from_parameters(cls, params, *, envelope, load_case, **kwargs):
        keys = ("modulus_mpa", "x_offset", "x_scale", "train_x", "alpha", "length", "signal_var", "noise_var")
        return cls(**{k: params[k] for k in keys}, envelope=envelope, load_case=load_case, **kwargs)
