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

Leave-one-out (``leave_one_out``, what ``cross_validate`` uses unless asked to refit) gives what refitting each
fold gives, without the parts of a refit that do not change:

- ``esn-fixed``: a fold's readout is refitted as ``fit`` does (its own input normalisation, its own ridge by
  GCV, its own intercept; a closed-form hat-matrix leave-one-out would freeze the ridge and the normalisation,
  and the refit costs about 2 ms a fold anyway), on the rows of the campaign's feature matrix where the fold's
  normalisation is the campaign's; the features of the forward's search line are shared by folds that leave
  out tubes of one diameter.  Equal to the refits to rounding (seen: to the bit).
- ``paper-esn``: a fold's sequence, states and normalisation are its own (the state of every tube after the
  left-out one changes); its bounded least squares is solved from the campaign's solution (warm start: the same
  BVLS steps, from the campaign's active set) instead of from the unconstrained solution.  Where the fold's
  optimum is unique (strict complementarity and independent free columns, both checked) this is the same
  optimum the cold solve finds; otherwise the fold is solved cold as ``fit`` does.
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


def _first_crossing(g, tt, t):
    """M where each row of t(D, M) along the log-M line ``g`` crosses the asked t: the first downward
    crossing, linearly interpolated in log M, else the nearest point.

    Parameters
    ----------
    g : (k,) float, log(rad/mm)
    tt : (n, k) float, mm
        The model's t at each tube's diameter along ``g``.
    t : (n,) float, mm

    Returns
    -------
    (n,) float, rad/mm
    """
    diff = tt - t[:, None]
    cross = (diff[:, :-1] >= 0) & (diff[:, 1:] < 0)
    has = cross.any(axis=1)
    j = np.where(has, cross.argmax(axis=1), np.abs(diff).argmin(axis=1))
    j1 = np.minimum(j + 1, g.size - 1)
    rows = np.arange(t.size)
    d0, d1 = diff[rows, j], diff[rows, j1]
    frac = np.where(has, d0 / np.where(d0 - d1 == 0, 1.0, d0 - d1), 0.0)
    return np.exp(g[j] + frac * (g[j1] - g[j]))


class _DirectInverse(ThicknessModel):
    """Methods that give t(D, M) directly; the forward M(D, t) is found by searching M."""

    _TABLE_SHAPE = (81, 257)  # direct evaluation costs n = 1000 units per point; the map is smooth
    _TABLE_KIND = "thickness"
    _verify_clips = False  # the direct answer is the model's; its forward is a costly search
    _FORWARD_POINTS = 513  # the log-M search line: the table's 257 metric nodes and the midpoints between them
    _EXACT_FORWARD_BELOW = 16  # fewer tubes than this: the search line is evaluated exactly, else the table
    _BLOCK = 4096  # points (table rows) or tubes (forward) per block; see _table_rows

    def _table_rows(self, d_grid, log_m_grid):
        dd, mm = np.meshgrid(d_grid, np.exp(log_m_grid), indexing="ij")
        dd, mm = dd.ravel(), mm.ravel()
        # in blocks: 20,000 points x 1000 units in one go means 160 MB temporaries, whose first touch costs more
        # than the arithmetic; the blocks change a table entry by at most a rounding (BLAS splits differ)
        rows = [self._raw_inverse(dd[k:k + self._BLOCK], mm[k:k + self._BLOCK]) for k in range(0, dd.size, self._BLOCK)]
        return np.concatenate(rows).reshape(d_grid.size, log_m_grid.size)

    def _search_line(self):
        """The log-M points (log rad/mm) the forward searches: 4x beyond the campaign's metric range each way."""
        m0, m1 = self.envelope.metric_range_per_mm
        return np.linspace(np.log(m0 / 4), np.log(m1 * 4), self._FORWARD_POINTS)

    def _forward(self, d, t):
        """M where the model's t(D, M) crosses the asked t along a log-M line (first crossing, else nearest)."""
        g = self._search_line()
        if d.size < self._EXACT_FORWARD_BELOW or not self._tabulate:  # a few tubes: evaluate exactly
            dd, mm = np.repeat(d, g.size), np.tile(np.exp(g), d.size)
            return _first_crossing(g, self._raw_inverse(dd, mm).reshape(d.size, g.size), t)
        return self._forward_tabulated(d, t, g)

    def _forward_tabulated(self, d, t, g):
        """The forward of many tubes through the (once built) table.

        The answer of ``self._inverse`` for every (D_k, exp(g_j)) point, computed without forming the
        n x 513 points: the table's bilinear weights split into a per-metric and a per-diameter part, and each
        product below is the floating-point operation ``InverseTable.__call__`` does per point, so the result is
        the same to the bit; points outside the table are evaluated exactly, in one batch, as ``_inverse`` does.
        """
        table = self._inverse_table()
        gd, gm, v = table.d_grid, table.log_m_grid, table.values
        lm = np.log(np.exp(g))  # what the table sees of the metric exp(g)
        fm = (lm - gm[0]) / (gm[1] - gm[0])
        j = np.clip(fm.astype(int), 0, gm.size - 2)
        wm = fm - j
        along_m = (1 - wm) * v[:, j] + wm * v[:, j + 1]  # (table rows, 513)
        fd = (d - gd[0]) / (gd[1] - gd[0])
        i = np.clip(fd.astype(int), 0, gd.size - 2)
        wd = (fd - i)[:, None]
        outside = ~(((d >= gd[0]) & (d <= gd[-1]))[:, None] & ((lm >= gm[0]) & (lm <= gm[-1]))[None, :])
        rows, cols = np.nonzero(outside)
        exact = self._raw_inverse(d[rows], np.exp(g)[cols]) if rows.size else None
        out = np.empty(d.size)
        for k in range(0, d.size, self._BLOCK):
            s = slice(k, k + self._BLOCK)
            tt = (1 - wd[s]) * along_m[i[s]] + wd[s] * along_m[i[s] + 1]
            if exact is not None:
                here = (rows >= k) & (rows < k + self._BLOCK)
                tt[rows[here] - k, cols[here]] = exact[here]
            out[s] = _first_crossing(g, tt, t[s])
        return out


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
    def _design(cls, data: TrainingData, *, envelope, seed):
        """Everything of a fit but the readout: (z (m, n + 2), targets b (m,) mm, upper bound r / (k + n) mm,
        constructor arguments but ``w_out``)."""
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
        c = w @ x + w_fb * (y_prev / max(r, 1e-12))
        return zmat, b, upper, {"seed": seed, "d_max": d_max, "m_max": m_max, "w_in": w_in, "c": c}

    @classmethod
    def fit(cls, data: TrainingData, *, envelope, load_case, seed=0):
        zmat, b, upper, args = cls._design(data, envelope=envelope, seed=seed)
        res = lsq_linear(zmat, b, bounds=(0.0, upper), method="bvls")
        w_out = np.clip(res.x, 0.0, upper)  # bvls may step past a bound by round-off (1e-19)
        log.debug("paper-esn readout: %d of %d weights at the upper bound", int(np.sum(w_out > 0.999 * upper)),
                  w_out.size)
        return cls(**args, w_out=w_out, envelope=envelope, load_case=load_case)

    @classmethod
    def leave_one_out(cls, data, *, full, seed=0):
        """Every fold refitted, its bounded least squares started from the campaign's solution (module
        docstring); a fold whose warm solve does not reach a unique optimum is solved cold, as ``fit`` does."""
        n = len(data)
        t_hat, m_fwd = np.empty(n), np.empty(n)
        cold = 0
        for i in range(n):
            sub = data.subset(np.arange(n) != i)
            zmat, b, upper, args = cls._design(sub, envelope=full.envelope, seed=seed)
            w_out = _bvls_unique(zmat, b, upper, start=full.w_out)
            if w_out is None:
                cold += 1
                w_out = lsq_linear(zmat, b, bounds=(0.0, upper), method="bvls").x
            fold = cls(**args, w_out=np.clip(w_out, 0.0, upper), envelope=full.envelope, load_case=full.load_case)
            t_hat[i] = fold.thickness_mm(data.diameter_mm[i], data.metric_per_mm[i])
            m_fwd[i] = fold.metric_per_mm(data.diameter_mm[i], data.thickness_mm[i])
        log.debug("paper-esn leave-one-out: %d of %d folds solved cold", cold, n)
        return t_hat, m_fwd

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


def _bvls_unique(a, b, upper, *, start, tol=1e-10):
    """min ||a x - b|| subject to 0 <= x <= upper, by bounded-variable least squares started from ``start``;
    the optimum only where it is provably the unique one, else None.

    The steps are scipy's BVLS (``lsq_linear(method="bvls")``, Stark & Parker 1995), but the active set starts
    from ``start`` (a solution of a neighbouring problem) instead of from the clipped unconstrained solution.
    At the end the KKT conditions are checked (violation < ``tol``, as scipy's own stop), with strict
    complementarity (every variable at a bound pushed there by its gradient, by more than 1e-8 of the largest)
    and independent free columns: then every minimiser has this active set and these free values, so the cold
    solve's optimum is this one.

    Parameters
    ----------
    a : (m, n) float
    b : (m,) float
    upper : float
    start : (n,) float, in [0, upper]

    Returns
    -------
    (n,) float or None
    """
    m, n = a.shape
    x = np.clip(start, 0.0, upper)
    on_bound = np.where(x <= 0.0, -1, np.where(x >= upper, 1, 0))  # -1 at 0, 1 at the upper bound, 0 free

    def solve_free():
        free = np.flatnonzero(on_bound == 0)
        fixed = np.where(on_bound == 0, 0.0, x)
        z = np.linalg.lstsq(a[:, free], b - a @ fixed, rcond=None)[0] if free.size else np.empty(0)
        return free, z

    # initialisation (scipy's): solve on the free set; pin what leaves the box; repeat until feasible
    while np.any(on_bound == 0):
        free, z = solve_free()
        low, high = z < 0.0, z > upper
        x[free[low]], on_bound[free[low]] = 0.0, -1
        x[free[high]], on_bound[free[high]] = upper, 1
        x[free[~(low | high)]] = z[~(low | high)]
        if not np.any(low | high):
            break
    for _ in range(2 * n):  # each pass frees the variable whose gradient most wants it off its bound
        g = a.T @ (a @ x - b)
        violation = np.where(on_bound == 0, np.abs(g), g * on_bound)
        if violation.max() < tol:
            break
        on_bound[int(np.argmax(g * on_bound))] = 0
        while True:  # step towards the free set's solution until a variable hits a bound
            free, z = solve_free()
            xf = x[free]
            low, high = np.flatnonzero(z < 0.0), np.flatnonzero(z > upper)
            hit = np.concatenate([low, high])
            if hit.size == 0:
                x[free] = z
                break
            steps = np.concatenate([(0.0 - xf[low]), (upper - xf[high])]) / (z[hit] - xf[hit])
            k = int(np.argmin(steps))
            x[free] = xf + steps[k] * (z - xf)
            var = free[hit[k]]
            x[var], on_bound[var] = (0.0, -1) if k < low.size else (upper, 1)
    else:
        return None
    g = a.T @ (a @ x - b)
    margin = 1e-8 * max(float(np.abs(g).max()), 1e-300)
    strict = np.all(g[on_bound == -1] > margin) and np.all(g[on_bound == 1] < -margin)
    free = on_bound == 0
    independent = (not free.any()) or (free.sum() <= m and np.linalg.matrix_rank(a[:, free]) == free.sum())
    return x if strict and independent else None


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

    RIDGES = np.logspace(-8, 2, 41)  # the ridge parameters GCV chooses among

    @staticmethod
    def _normalisation(data):
        """(d_max mm, (log M min, log M max)): what the inputs are scaled by, from the training set."""
        lm = np.log(data.metric_per_mm)
        return float(data.diameter_mm.max()), (float(lm.min()), float(lm.max()))

    @classmethod
    def fit(cls, data, *, envelope, load_case, seed=0):
        rng = np.random.default_rng(seed)
        w_in = rng.uniform(-1.0, 1.0, (N_UNITS, N_INPUTS)) * cls.INPUT_SCALE
        bias = rng.uniform(-1.0, 1.0, N_UNITS) * cls.INPUT_SCALE
        d_max, log_m_range = cls._normalisation(data)
        phi = cls._features(data.diameter_mm, data.metric_per_mm, d_max, log_m_range, w_in, bias)
        w, b0, lam = _ridge_gcv(phi, data.thickness_mm, cls.RIDGES)
        return cls(seed=seed, d_max=d_max, log_m_range=log_m_range, w_in=w_in, bias=bias, w_out=w, intercept=b0,
                   ridge=lam, envelope=envelope, load_case=load_case)

    @classmethod
    def leave_one_out(cls, data, *, full, seed=0):
        """Every fold's readout refitted as ``fit`` does (module docstring), on shared features."""
        n = len(data)
        d, m, t = data.diameter_mm, data.metric_per_mm, data.thickness_mm
        norm = (full.d_max, full.log_m_range)
        phi = cls._features(d, m, *norm, full.w_in, full.bias)
        t_hat, m_fwd = np.empty(n), np.empty(n)
        readouts = {}  # (D_i, fold normalisation) -> [(i, w, intercept)]: the folds whose search lines are alike
        for i in range(n):
            keep = np.arange(n) != i
            sub = data.subset(keep)
            fold_norm = cls._normalisation(sub)
            fold_phi = phi[keep] if fold_norm == norm else cls._features(
                sub.diameter_mm, sub.metric_per_mm, *fold_norm, full.w_in, full.bias)
            w, b0, lam = _ridge_gcv(fold_phi, sub.thickness_mm, cls.RIDGES)
            fold = cls(seed=seed, d_max=fold_norm[0], log_m_range=fold_norm[1], w_in=full.w_in, bias=full.bias,
                       w_out=w, intercept=b0, ridge=lam, envelope=full.envelope, load_case=full.load_case)
            t_hat[i] = fold.thickness_mm(d[i], m[i])
            readouts.setdefault((float(d[i]), fold_norm), []).append((i, w, b0))
        # fold.metric_per_mm(d[i], t[i]) (one tube: the search line evaluated exactly), with the line's features
        # (513 x 1000 sigmoids, most of the cost) computed once for all folds that share them
        line = full._search_line()
        for (d_i, fold_norm), folds in readouts.items():
            features = cls._features(np.repeat(d_i, line.size), np.exp(line), *fold_norm, full.w_in, full.bias)
            for i, w, b0 in folds:
                m_fwd[i] = _first_crossing(line, (features @ w + b0)[None, :], t[i:i + 1])[0]
        return t_hat, m_fwd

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
