"""The paper's echo state network (Sec. 4.2), done as literally as the paper allows, and a fixed variant.

``paper-esn``: n = 1000 sigmoid units, connectivity p = 0.01, output feedback, the samples (D/Dmax, M/Mmax)
fed one per time step (Eq. 11), the readout W_out over z = [x; u] fitted by bounded least squares with
0 <= w <= r / (k + n) (Eq. 12, scipy ``lsq_linear``), so t = t_min + W_out z lies in [t_min, t_max].

The paper leaves these open; our choices, all seeded by ``seed``:

- reservoir W: p n^2 nonzeros at random places, values uniform in [-1, 1], rescaled to spectral radius 0.9
  (the usual echo-state condition; the paper gives none);
- input weights W_in (n x k, k = 2) uniform in [-1, 1] (scaling 1); feedback weights W_fb (n,) uniform in
  [-1, 1], fed the output normalised by r (y / r in [0, 1], like the inputs), so no scaling is unit-laden;
- no bias input (the paper's z = [x; u] has none);
- Dmax, Mmax: the largest D and M in the campaign ("maximal diameter and flexibility allowed");
- initial state x(0) = 0, y(0) = 0, no wash-out (the paper feeds the m samples as m time steps, nothing else);
- sample order: the campaign table's order (the order the tubes were tested in);
- teacher forcing: during training the fed-back output y(z) is the measured t_z - t_min (Jaeger's recipe);
- bounds closed (0 <= w <= r/(k+n)); the paper's strict inequalities make no numerical difference;
- **a new query**: the state depends on the whole sequence, so a query is evaluated as *one more time step
  after the last training sample*, from the stored end state x(m) with feedback y(m) = t_m - t_min, each
  query independently (order-independent and deterministic: this is the paper's "explicit function").

What the literal bound does: every z component lies in (0, 1) and every weight in [0, r/(k+n)], so
y <= r mean(z); with sigmoid states near one half the output cannot reach the top of the range, and because
all weights are positive the output averages 1000 features and hardly varies with the input.  The
predictions cluster in a narrow band (``prediction_spread`` in the cross-validation figures measures it).
We report that as it is.

``esn-fixed`` keeps the 1000 random sigmoid units but fixes the two broken parts: (1) no sequence
dependence: a query's state is the reservoir's response to that query alone from a clean state,
x = sigmoid(W_in u + b) (with one step from x = 0 the recurrent W drops out, so this is in effect an extreme
learning machine, and we say so); the input is log M (the physics is a power law in M), scaled to [0, 1];
(2) an unbounded ridge readout with an intercept, the ridge chosen by generalised cross-validation; the
printable range is then enforced by clipping, as for every method.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear
from scipy.sparse.linalg import ArpackNoConvergence, eigs
from scipy.special import expit

from design.models.base import ThicknessModel
from design.models.data import TrainingData

log = logging.getLogger(__name__)

N_UNITS = 1000
CONNECTIVITY = 0.01
SPECTRAL_RADIUS = 0.9
INPUT_SCALING = 1.0
FEEDBACK_SCALING = 1.0
N_INPUTS = 2


@functools.lru_cache(maxsize=4)
def reservoir(seed: int, n: int = N_UNITS, p: float = CONNECTIVITY, spectral_radius: float = SPECTRAL_RADIUS):
    """The seeded random reservoir: (W (n, n) CSR, W_in (n, 2), W_fb (n,)).  Cached: callers must not mutate."""
    rng = np.random.default_rng(seed)
    w = sp.random(n, n, density=p, format="csr", random_state=rng, data_rvs=lambda k: rng.uniform(-1.0, 1.0, k))
    try:
        rho = float(np.abs(eigs(w, k=1, which="LM", v0=rng.uniform(0.5, 1.0, n), tol=1e-8, maxiter=20 * n,
                                return_eigenvectors=False)).max())
    except ArpackNoConvergence:
        rho = float(np.abs(np.linalg.eigvals(w.toarray())).max())
    w = (w * (spectral_radius / rho)).tocsr()
    w_in = rng.uniform(-1.0, 1.0, (n, N_INPUTS)) * INPUT_SCALING
    w_fb = rng.uniform(-1.0, 1.0, n) * FEEDBACK_SCALING
    return w, w_in, w_fb


class _DirectInverse(ThicknessModel):
    """Methods that give t(D, M) directly; the forward M(D, t) is found by searching M."""

    _TABLE_SHAPE = (81, 257)  # direct evaluation costs n = 1000 units per point; the map is smooth
    _TABLE_KIND = "thickness"
    _verify_clips = False  # the direct answer is the model's; its forward is a costly search

    def _table_rows(self, d_grid, log_m_grid):
        dd, mm = np.meshgrid(d_grid, np.exp(log_m_grid), indexing="ij")
        return self._raw_inverse(dd.ravel(), mm.ravel()).reshape(dd.shape)

    def _forward(self, d, t):
        """M where the model's t(D, M) crosses the asked t along a log-M line (first crossing, else nearest)."""
        m0, m1 = self.envelope.metric_range_per_mm
        g = np.linspace(np.log(m0 / 4), np.log(m1 * 4), 513)
        dd, mm = np.repeat(d, g.size), np.tile(np.exp(g), d.size)
        # a few tubes: evaluate exactly; many: through the (once built) table
        tt = (self._raw_inverse(dd, mm) if d.size < 16 else self._inverse(dd, mm)[0]).reshape(d.size, g.size)
        diff = tt - t[:, None]
        cross = (diff[:, :-1] >= 0) & (diff[:, 1:] < 0)
        has = cross.any(axis=1)
        j = np.where(has, cross.argmax(axis=1), np.abs(diff).argmin(axis=1))
        j1 = np.minimum(j + 1, g.size - 1)
        rows = np.arange(d.size)
        d0, d1 = diff[rows, j], diff[rows, j1]
        frac = np.where(has, d0 / np.where(d0 - d1 == 0, 1.0, d0 - d1), 0.0)
        return np.exp(g[j] + frac * (g[j1] - g[j]))


class PaperESNModel(_DirectInverse):
    """The paper's ESN (see the module docstring for every open choice)."""

    method = "paper-esn"

    def __init__(self, *, seed, d_max, m_max, w_in, c, w_out, **kwargs):
        super().__init__(**kwargs)
        self.seed = int(seed)
        self.d_max, self.m_max = float(d_max), float(m_max)
        self.w_in = np.asarray(w_in, float).reshape(-1, N_INPUTS)
        self.c = np.asarray(c, float)
        self.w_out = np.asarray(w_out, float)

    @classmethod
    def fit(cls, data: TrainingData, *, envelope, load_case, seed=0):
        n = N_UNITS
        w, w_in, w_fb = reservoir(int(seed))
        d_max, m_max = float(data.diameter_mm.max()), float(data.metric_per_mm.max())
        u = np.column_stack([data.diameter_mm / d_max, data.metric_per_mm / m_max])
        r = envelope.t_max_mm - envelope.t_min_mm
        b = data.thickness_mm - envelope.t_min_mm
        x = np.zeros(n)
        y_prev = 0.0
        states = np.empty((len(data), n))
        for z in range(len(data)):  # Eq. 11, teacher-forced feedback
            x = expit(w @ x + w_in @ u[z] + w_fb * (y_prev / max(r, 1e-12)))
            states[z] = x
            y_prev = b[z]
        zmat = np.hstack([states, u])
        upper = max(r, 1e-12) / (N_INPUTS + n)
        res = lsq_linear(zmat, b, bounds=(0.0, upper), method="bvls")
        w_out = np.clip(res.x, 0.0, upper)  # bvls may step past a bound by round-off (1e-19)
        c = w @ x + w_fb * (y_prev / max(r, 1e-12))
        log.debug("paper-esn readout: %d of %d weights at the upper bound", int(np.sum(w_out > 0.999 * upper)),
                  w_out.size)
        return cls(seed=seed, d_max=d_max, m_max=m_max, w_in=w_in, c=c, w_out=w_out, envelope=envelope,
                   load_case=load_case)

    def _raw_inverse(self, d, m):
        u = np.column_stack([d / self.d_max, m / self.m_max])
        x = expit(u @ self.w_in.T + self.c)
        n = self.c.size
        return self.envelope.t_min_mm + x @ self.w_out[:n] + u @ self.w_out[n:]

    def parameters(self):
        return {"seed": self.seed, "n_units": N_UNITS, "connectivity": CONNECTIVITY,
                "spectral_radius": SPECTRAL_RADIUS, "d_max": self.d_max, "m_max": self.m_max,
                "w_in": self.w_in.tolist(), "c": self.c.tolist(), "w_out": self.w_out.tolist(),
                "weights_at_bounds": self.weights_at_bounds()}

    def weights_at_bounds(self) -> dict:
        """How many readout weights sit at 0 and at the upper bound r/(k+n) (informative, stored)."""
        upper = (self.envelope.t_max_mm - self.envelope.t_min_mm) / self.w_out.size
        return {"zero": int(np.sum(self.w_out <= 1e-12 * max(upper, 1e-300))),
                "upper": int(np.sum(self.w_out >= upper * (1 - 1e-9))), "total": int(self.w_out.size)}

    @classmethod
    def from_parameters(cls, params, *, envelope, load_case, **kwargs):
        keys = ("seed", "d_max", "m_max", "w_in", "c", "w_out")
        return cls(**{k: params[k] for k in keys}, envelope=envelope, load_case=load_case, **kwargs)


def _ridge_gcv(phi, y, lambdas):
    """Ridge with intercept on features phi (m, n), lambda by GCV; returns (w (n,), intercept, lambda)."""
    mu, ym = phi.mean(0), y.mean()
    a, yc = phi - mu, y - ym
    k = a @ a.T
    ev, q = np.linalg.eigh(k)
    ev = np.maximum(ev, 0.0)
    qy = q.T @ yc
    best = None
    for lam in lambdas:
        h = ev / (ev + lam)
        resid = yc - q @ (h * qy)
        gcv = float(resid @ resid) / max(y.size - h.sum() - 1, 1e-9) ** 2
        if best is None or gcv < best[0]:
            best = (gcv, lam)
    lam = best[1]
    beta = q @ (qy / (ev + lam))  # dual coefficients: w = A^T (K + lam I)^-1 yc
    w = a.T @ beta
    return w, float(ym - mu @ w), float(lam)


class FixedESNModel(_DirectInverse):
    """The reservoir's sigmoid features without sequence dependence and with a free ridge readout."""

    method = "esn-fixed"
    INPUT_SCALE = 4.0

    def __init__(self, *, seed, d_max, log_m_range, w_in, bias, w_out, intercept, ridge, **kwargs):
        super().__init__(**kwargs)
        self.seed = int(seed)
        self.d_max = float(d_max)
        self.log_m_range = tuple(float(v) for v in log_m_range)
        self.w_in = np.asarray(w_in, float).reshape(-1, N_INPUTS)
        self.bias = np.asarray(bias, float)
        self.w_out = np.asarray(w_out, float)
        self.intercept = float(intercept)
        self.ridge = float(ridge)

    @classmethod
    def _features(cls, d, m, d_max, log_m_range, w_in, bias):
        lm0, lm1 = log_m_range
        u = np.column_stack([d / d_max, (np.log(m) - lm0) / max(lm1 - lm0, 1e-12)])
        return expit(u @ w_in.T + bias)

    @classmethod
    def fit(cls, data, *, envelope, load_case, seed=0):
        rng = np.random.default_rng(seed)
        w_in = rng.uniform(-1.0, 1.0, (N_UNITS, N_INPUTS)) * cls.INPUT_SCALE
        bias = rng.uniform(-1.0, 1.0, N_UNITS) * cls.INPUT_SCALE
        d_max = float(data.diameter_mm.max())
        lm = np.log(data.metric_per_mm)
        log_m_range = (float(lm.min()), float(lm.max()))
        phi = cls._features(data.diameter_mm, data.metric_per_mm, d_max, log_m_range, w_in, bias)
        w, b0, lam = _ridge_gcv(phi, data.thickness_mm, np.logspace(-8, 2, 41))
        return cls(seed=seed, d_max=d_max, log_m_range=log_m_range, w_in=w_in, bias=bias, w_out=w, intercept=b0,
                   ridge=lam, envelope=envelope, load_case=load_case)

    def _raw_inverse(self, d, m):
        return self._features(d, m, self.d_max, self.log_m_range, self.w_in, self.bias) @ self.w_out + self.intercept

    def parameters(self):
        return {"seed": self.seed, "n_units": N_UNITS, "d_max": self.d_max, "log_m_range": list(self.log_m_range),
                "w_in": self.w_in.tolist(), "bias": self.bias.tolist(), "w_out": self.w_out.tolist(),
                "intercept": self.intercept, "ridge": self.ridge}

    @classmethod
    def from_parameters(cls, params, *, envelope, load_case, **kwargs):
        keys = ("seed", "d_max", "log_m_range", "w_in", "bias", "w_out", "intercept", "ridge")
        return cls(**{k: params[k] for k in keys}, envelope=envelope, load_case=load_case, **kwargs)
