"""Judging the methods: leave-one-out and held-out figures in the metric that matters.

Error in t misleads: near the solid limit a whole millimetre of wall changes M by a few percent.  The figure
that matters is the **achieved-M error**: take the predicted t, compute the M that tube really gets (the
oracle: the simulator's true material for simulated campaigns), and compare it with the M asked for.

Per method (:class:`CVResult`):

- LOO: for each ok tube i, fit on the others, ask t_hat = t(D_i, M_i measured); achieved-M error
  oracle(D_i, t_hat) / M_i - 1 (RMS, max %); t error t_hat - t_i (RMS, max mm); the forward error
  M_model(D_i, t_i) / M_i - 1 (always available, also for real campaigns without an oracle: to first order
  it is the achieved-M error with the oracle replaced by the measurement).
- Held out: 200 random (D, t) over the campaign's D range and the printable walls, asked M = oracle(D, t),
  achieved error oracle(D, t_hat) / asked - 1, and the t error: the error against the true material.
- The noise floor: RMS of M_measured / oracle(D_i, t_i) - 1 over the campaign; a LOO achieved-M error near
  it means the method is as good as the data allow.
- Training time (full campaign), query time for 10,000 design queries (reachable (D, M), see
  ``design_queries``; after one warm-up call that builds any table).
- ``prediction_spread``: std of the LOO t_hat over std of the true t (1 = follows the data; the paper ESN's
  narrow band shows as a small value).

How the folds are fitted (``loo``):

- ``"fast"`` (the default): each method's own :meth:`~design.models.base.ThicknessModel.leave_one_out`, which
  skips what a refit would redo for nothing.  It gives the refits' figures (to rounding) for every method but
  ``elastica-gp``, whose folds keep the full campaign's GP hyper-parameters instead of re-maximising the
  marginal likelihood per fold (see :mod:`design.models.gp`; the figures move by thousandths of a percent).
- ``"refit"``: every fold is fitted from scratch with the method's ``fit``, as the definitions above say; kept
  as the reference (and the benchmark's baseline).

Parallel work (``executor``): any :class:`concurrent.futures.Executor` (a process pool, or a Dask
``distributed.Client(...).get_executor()``).  Jobs are module-level functions of picklable values (the training
data, envelope, load case, oracle, seed, fold numbers); results are gathered in a fixed order, so the figures
are the serial run's.  None runs everything in this process.
"""

from __future__ import annotations

import time
import warnings
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from design.models.base import Envelope, LoadCase
from design.models.data import TrainingData
from design.models.registry import METHODS, fit_method

HOLDOUT_N = 200
QUERY_N = 10_000
LOO_MODES = ("fast", "refit")
#: Folds that must be refitted go to an executor in this many jobs: several per worker of a small pool
#: (load balance), few enough that sending the campaign to each costs nothing.
FOLD_JOBS = 16


@dataclass(frozen=True)
class CVResult:
    """Cross-validated figures of one method on one campaign (NaN where there is no oracle).

    Attributes
    ----------
    method : str
    n_samples : int
    truth : str
        "oracle" when an oracle judged achieved M, else "measured".
    loo_achieved_rms_pct, loo_achieved_max_pct : float, %
    loo_metric_rms_pct, loo_metric_max_pct : float, %  (forward M vs measured)
    t_rms_mm, t_max_mm : float, mm  (LOO)
    holdout_achieved_rms_pct, holdout_achieved_max_pct : float, %
    holdout_t_rms_mm, holdout_t_max_mm : float, mm
    noise_floor_pct : float, %
    prediction_spread : float
    train_time_s : float, s
    query_time_ms : float, ms per 10,000 queries
    modulus_mpa : float, MPa
        Effective modulus of the full model at the campaign's median tube.
    loo : str
        How the folds were fitted: "fast" (the method's own leave-one-out) or "refit" (module docstring).
    loo_thickness_mm, loo_metric_per_mm : (m,) float
        LOO predictions (t_hat and the forward M at the true t), for plots.
    """

    method: str
    n_samples: int
    truth: str
    loo_achieved_rms_pct: float
    loo_achieved_max_pct: float
    loo_metric_rms_pct: float
    loo_metric_max_pct: float
    t_rms_mm: float
    t_max_mm: float
    holdout_achieved_rms_pct: float
    holdout_achieved_max_pct: float
    holdout_t_rms_mm: float
    holdout_t_max_mm: float
    noise_floor_pct: float
    prediction_spread: float
    train_time_s: float
    query_time_ms: float
    modulus_mpa: float
    loo: str
    loo_thickness_mm: np.ndarray = field(repr=False, compare=False)
    loo_metric_per_mm: np.ndarray = field(repr=False, compare=False)

    @property
    def score_pct(self) -> float:
        """What ``auto`` minimises: LOO achieved-M RMS with an oracle, else the LOO forward-M RMS."""
        return self.loo_achieved_rms_pct if self.truth == "oracle" else self.loo_metric_rms_pct

    def summary(self) -> dict:
        """The scalar figures as a JSON-able dict (non-finite values as None)."""
        out = {}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            if isinstance(v, np.ndarray):
                continue
            if isinstance(v, float) and not np.isfinite(v):
                v = None
            out[k] = v
        return out


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x)))) if np.size(x) else float("nan")


def _maxabs(x):
    return float(np.max(np.abs(x))) if np.size(x) else float("nan")


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # clipping is part of what is judged
        return fn(*args, **kwargs)


def design_queries(model, n: int, rng):
    """n queries (D, M) a designer would ask: D uniform over the campaign's range, M what a printable wall
    (uniform between the bounds) gives by the model's own forward map."""
    d0, d1 = model.envelope.diameter_range_mm
    d = rng.uniform(d0, d1, n)
    lo, hi = model.thickness_bounds_mm(d)
    m = _quiet(model.metric_per_mm, d, lo + (hi - lo) * rng.uniform(0, 1, n))
    return d, m


def refit_predictions(method: str, data: TrainingData, folds, envelope: Envelope, load_case: LoadCase,
                      seed: int):
    """The reference leave-one-out: refit ``method`` from scratch without each tube in ``folds``.

    Module-level, of picklable arguments: an executor's job (``loo="refit"``), and what tests compare each
    method's own :meth:`~design.models.base.ThicknessModel.leave_one_out` with.

    Parameters
    ----------
    method : str
    data : TrainingData
    folds : sequence of int
        The tubes left out, one fold each.
    envelope, load_case, seed :
        As for :func:`cross_validate`.

    Returns
    -------
    (t_hat, m_fwd) : ((k,) float mm, (k,) float rad/mm)
        t(D_i, M_i) and M(D_i, t_i) of each fold's model, for i in ``folds``.
    """
    n = len(data)
    t_hat, m_fwd = np.empty(len(folds)), np.empty(len(folds))
    for k, i in enumerate(folds):
        fold = fit_method(method, data.subset(np.arange(n) != i), envelope=envelope, load_case=load_case, seed=seed)
        t_hat[k] = _quiet(fold.thickness_mm, data.diameter_mm[i], data.metric_per_mm[i])
        m_fwd[k] = _quiet(fold.metric_per_mm, data.diameter_mm[i], data.thickness_mm[i])
    return t_hat, m_fwd


def _gather(futures, before=None):
    """The futures' results in their order (``before(k)`` called as the wait for the k-th starts); on any
    error (or Ctrl-C) what has not started is cancelled."""
    out = []
    try:
        for k, f in enumerate(futures):
            if before is not None:
                before(k)
            out.append(f.result())
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    return out


def _loo_predictions(data, method, full, *, envelope, load_case, seed, loo, executor):
    """(t_hat (m,) mm, m_fwd (m,) rad/mm) of the leave-one-out folds, and which way they were fitted."""
    if loo == "fast":
        fast = _quiet(type(full).leave_one_out, data, full=full, seed=seed)
        if fast is not None:
            return fast[0], fast[1], "fast"
    n = len(data)
    if executor is None:
        t_hat, m_fwd = refit_predictions(method, data, tuple(range(n)), envelope, load_case, seed)
        return t_hat, m_fwd, "refit"
    jobs = [tuple(int(i) for i in part) for part in np.array_split(np.arange(n), min(n, FOLD_JOBS))]
    parts = _gather([executor.submit(refit_predictions, method, data, part, envelope, load_case, seed)
                     for part in jobs])
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), "refit"


def _check_loo(loo):
    if loo not in LOO_MODES:
        raise ValueError(f"loo must be one of {', '.join(LOO_MODES)}, got {loo!r}")


def cross_validate(data: TrainingData, method: str, *, envelope: Envelope, load_case: LoadCase, seed: int = 0,
                   oracle=None, holdout_n: int = HOLDOUT_N, loo: str = "fast",
                   executor: Executor | None = None) -> CVResult:
    """All figures of one method on one campaign (see the module docstring).

    Parameters
    ----------
    data : TrainingData
    method : str
        A name in ``METHODS``.
    envelope, load_case :
        The printable range and the nominal load case (kept the same in every fold).
    seed : int
        Seeds the method and the held-out and query draws.
    oracle : Oracle or None
        The truth; None skips the achieved-M and held-out figures (NaN).
    holdout_n : int
        Held-out tubes drawn.
    loo : {"fast", "refit"}
        How the folds are fitted (module docstring).
    executor : concurrent.futures.Executor, optional
        Where folds that must be refitted run, in ``FOLD_JOBS`` jobs (None: here).  The full fit, the timings
        and a method's own fast leave-one-out always run in this process.
    """
    _check_loo(loo)
    t0 = time.perf_counter()
    full = fit_method(method, data, envelope=envelope, load_case=load_case, seed=seed)
    train_time = time.perf_counter() - t0

    rng = np.random.default_rng(seed + 7919)
    d0, d1 = envelope.diameter_range_mm
    dq, mq = design_queries(full, QUERY_N, rng)
    _quiet(full.thickness_mm, dq, mq)  # warm-up: builds a table once
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        _quiet(full.thickness_mm, dq, mq)
        best = min(best, time.perf_counter() - t0)

    n = len(data)
    t_hat, m_fwd, how = _loo_predictions(data, method, full, envelope=envelope, load_case=load_case, seed=seed,
                                         loo=loo, executor=executor)
    t_err = t_hat - data.thickness_mm
    fwd_err = 100 * (m_fwd / data.metric_per_mm - 1)
    spread = float(np.std(t_hat) / np.std(data.thickness_mm)) if np.std(data.thickness_mm) > 0 else float("nan")

    nan = float("nan")
    ach = hold_ach = hold_t = np.array([])
    floor = nan
    if oracle is not None:
        ach = 100 * (oracle.metric_per_mm(data.diameter_mm, t_hat) / data.metric_per_mm - 1)
        floor = _rms(100 * (data.metric_per_mm / oracle.metric_per_mm(data.diameter_mm, data.thickness_mm) - 1))
        dh = rng.uniform(d0, d1, holdout_n)
        lo, hi = full.thickness_bounds_mm(dh)
        th = lo + (hi - lo) * rng.uniform(0, 1, holdout_n)
        asked = oracle.metric_per_mm(dh, th)
        th_hat = _quiet(full.thickness_mm, dh, asked)
        hold_ach = 100 * (oracle.metric_per_mm(dh, th_hat) / asked - 1)
        hold_t = th_hat - th
    mid = int(np.argsort(data.diameter_mm)[n // 2])
    modulus = float(_quiet(full.effective_modulus_mpa, data.diameter_mm[mid], data.thickness_mm[mid]))
    return CVResult(
        method=method, n_samples=n, truth="oracle" if oracle is not None else "measured",
        loo_achieved_rms_pct=_rms(ach), loo_achieved_max_pct=_maxabs(ach),
        loo_metric_rms_pct=_rms(fwd_err), loo_metric_max_pct=_maxabs(fwd_err),
        t_rms_mm=_rms(t_err), t_max_mm=_maxabs(t_err),
        holdout_achieved_rms_pct=_rms(hold_ach), holdout_achieved_max_pct=_maxabs(hold_ach),
        holdout_t_rms_mm=_rms(hold_t), holdout_t_max_mm=_maxabs(hold_t),
        noise_floor_pct=floor, prediction_spread=spread, train_time_s=train_time, query_time_ms=1e3 * best,
        modulus_mpa=modulus, loo=how, loo_thickness_mm=t_hat, loo_metric_per_mm=m_fwd,
    )


def _cross_validate_job(data, method, envelope, load_case, seed, oracle, holdout_n, loo):
    """:func:`cross_validate` of one method in this process: an executor's job (module-level, picklable)."""
    return cross_validate(data, method, envelope=envelope, load_case=load_case, seed=seed, oracle=oracle,
                          holdout_n=holdout_n, loo=loo)


def compare_data(data: TrainingData, *, envelope: Envelope, load_case: LoadCase, methods=None, seed: int = 0,
                 oracle=None, holdout_n: int = HOLDOUT_N, progress=None, loo: str = "fast",
                 executor: Executor | None = None) -> list[CVResult]:
    """:func:`cross_validate` for each method (all registered ones by default), in registry order.

    Parameters
    ----------
    data, envelope, load_case, seed, oracle, holdout_n, loo :
        As for :func:`cross_validate`.
    methods : sequence of str, optional
        Names in ``METHODS``; default all, in registry order.  The results come in this order.
    progress : callable(str), optional
        Called with each method's name as its cross-validation starts (serial), or, with an executor, as
        the coordinator starts waiting for that method's result (in ``methods`` order).
    executor : concurrent.futures.Executor, optional
        Each method's whole cross-validation is one job (they run side by side); None: one after the other
        here.  The figures are the same either way; the timing figures are measured inside the job.
    """
    _check_loo(loo)
    names = list(methods or METHODS)
    if executor is None:
        out = []
        for name in names:
            if progress is not None:
                progress(name)
            out.append(cross_validate(data, name, envelope=envelope, load_case=load_case, seed=seed, oracle=oracle,
                                      holdout_n=holdout_n, loo=loo))
        return out
    futures = [executor.submit(_cross_validate_job, data, name, envelope, load_case, seed, oracle, holdout_n, loo)
               for name in names]
    return _gather(futures, None if progress is None else (lambda k: progress(names[k])))


def pick_best(results: list[CVResult], *, tolerance: float = 0.02) -> CVResult:
    """The simplest method (registry order) whose score is within ``tolerance`` (relative) of the best.

    A near-tie between a physics model and a learned one is noise; the simpler model then wins.
    """
    scored = [r for r in results if np.isfinite(r.score_pct)]
    if not scored:
        raise ValueError("no method produced a finite cross-validation score")
    best = min(r.score_pct for r in scored)
    order = list(METHODS)
    scored.sort(key=lambda r: order.index(r.method) if r.method in order else len(order))
    return next(r for r in scored if r.score_pct <= best * (1 + tolerance) + 1e-12)


TABLE_COLUMNS = (
    ("method", "method", "{}"),
    ("LOO ach. M RMS %", "loo_achieved_rms_pct", "{:.2f}"),
    ("LOO ach. M max %", "loo_achieved_max_pct", "{:.2f}"),
    ("LOO fwd M RMS %", "loo_metric_rms_pct", "{:.2f}"),
    ("t RMS mm", "t_rms_mm", "{:.3f}"),
    ("t max mm", "t_max_mm", "{:.3f}"),
    ("held-out ach. M RMS %", "holdout_achieved_rms_pct", "{:.2f}"),
    ("held-out ach. M max %", "holdout_achieved_max_pct", "{:.2f}"),
    ("held-out t RMS mm", "holdout_t_rms_mm", "{:.3f}"),
    ("spread", "prediction_spread", "{:.2f}"),
    ("E MPa", "modulus_mpa", "{:.2f}"),
    ("train s", "train_time_s", "{:.3f}"),
    ("10k queries ms", "query_time_ms", "{:.2f}"),
)


def table_rows(results: list[CVResult]) -> list[list[str]]:
    """The comparison table as strings, one row per method (columns of ``TABLE_COLUMNS``)."""
    rows = []
    for r in results:
        row = []
        for _, attr, fmt in TABLE_COLUMNS:
            v = getattr(r, attr)
            row.append("-" if isinstance(v, float) and not np.isfinite(v) else fmt.format(v))
        rows.append(row)
    return rows


def format_table(results: list[CVResult]) -> str:
    """A plain-text comparison table (for logs and benchmarks)."""
    head = [c[0] for c in TABLE_COLUMNS]
    rows = table_rows(results)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    if results and np.isfinite(results[0].noise_floor_pct):
        lines.append(f"measurement-noise floor of M: {results[0].noise_floor_pct:.2f} % RMS over "
                     f"{results[0].n_samples} tubes")
    return "\n".join(lines)
