"""Training entry: a campaign table in, a cross-validated :class:`ThicknessModel` with provenance out."""

from __future__ import annotations

import logging
from concurrent.futures import Executor
from dataclasses import dataclass

import pandas as pd

from design.models.base import ThicknessModel
from design.models.data import TrainingData, envelope_from, load_case_from
from design.models.oracle import oracle_from_campaign
from design.models.registry import METHODS, fit_method, method_class
from design.models.validation import CVResult, compare_data, cross_validate, pick_best
from recordkit import software_version, utc_now

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainingResult:
    """A trained model with the cross-validation results behind it (empty when not cross-validated)."""

    model: ThicknessModel
    results: tuple[CVResult, ...]
    data: TrainingData


def train(samples_df: pd.DataFrame, metadata: dict, *, method: str = "auto", seed: int = 0, **options) -> ThicknessModel:
    """Fit a thickness model t(D, M) to a campaign; see :func:`train_with_results` for the options."""
    return train_with_results(samples_df, metadata, method=method, seed=seed, **options).model


def train_with_results(samples_df: pd.DataFrame, metadata: dict, *, method: str = "auto", seed: int = 0,
                       campaign: dict | None = None, t_min_mm: float | None = None, t_max_mm: float | None = None,
                       min_bore_mm: float | None = None, oracle="campaign", cross_validated: bool = True,
                       candidates=None, progress=None, loo: str = "fast",
                       executor: Executor | None = None) -> TrainingResult:
    """Fit a thickness model t(D, M) to a campaign.

    Parameters
    ----------
    samples_df : pandas.DataFrame
        ``dataset.load(path)``; only rows with status "ok" are used.
    metadata : dict
        ``dataset.load_metadata(path)``; ``force_target_n`` and ``free_length_mm`` give the load case.
    method : str
        "auto" (cross-validate ``candidates``, keep the best, see ``pick_best``) or a name in ``METHODS``.
    seed : int
        Seeds every random choice (ESN reservoirs, GP restarts, held-out draws).
    campaign : dict, optional
        Provenance to store: ``path``, ``sha256`` (and anything else JSON-able).
    t_min_mm, t_max_mm, min_bore_mm : float, optional, mm
        The printable range; defaults: what the campaign tested (see ``envelope_from``).
    oracle : "campaign", None or an Oracle
        The truth for achieved-M figures; "campaign" takes the simulator's material from the ``sim_*``
        columns when there are any.
    cross_validated : bool
        Compute and store the CV figures (always done for "auto").
    candidates : sequence of str, optional
        Methods "auto" chooses from (default: all).
    progress : callable(str), optional
        Called with each method name as its cross-validation starts (with an executor: as the wait for its
        result starts, in ``candidates`` order).
    loo : {"fast", "refit"}
        How the leave-one-out folds are fitted (see :mod:`design.models.validation`).
    executor : concurrent.futures.Executor, optional
        Runs the candidates' cross-validations side by side ("auto"; see ``compare_data``), or a single
        method's folds that must be refitted; None: all in this process.  The figures are the same.

    Returns
    -------
    TrainingResult
        ``model`` with ``cv`` (the chosen method's figures, and for auto every candidate's) and
        ``provenance``; ``results`` the CVResult of each method cross-validated.
    """
    data = TrainingData.from_frame(samples_df)
    envelope = envelope_from(data, t_min_mm=t_min_mm, t_max_mm=t_max_mm, min_bore_mm=min_bore_mm)
    load_case = load_case_from(metadata, data)
    if isinstance(oracle, str):
        if oracle != "campaign":
            raise ValueError(f"oracle must be 'campaign', None or an Oracle object, got {oracle!r}")
        oracle = oracle_from_campaign(samples_df, metadata)
    cv: dict = {}
    results: list[CVResult] = []
    if method == "auto":
        results = compare_data(data, envelope=envelope, load_case=load_case, methods=candidates or list(METHODS),
                               seed=seed, oracle=oracle, progress=progress, loo=loo, executor=executor)
        chosen = pick_best(results)
        name = chosen.method
        cv = {"selected_by": "auto", **chosen.summary(), "candidates": [r.summary() for r in results]}
        log.info("auto picked %s (score %.3f %%)", name, chosen.score_pct)
    else:
        method_class(method)
        name = method
        if cross_validated:
            if progress is not None:
                progress(name)
            results = [cross_validate(data, name, envelope=envelope, load_case=load_case, seed=seed,
                                      oracle=oracle, loo=loo, executor=executor)]
            cv = results[0].summary()
    model = fit_method(name, data, envelope=envelope, load_case=load_case, seed=seed)
    model.cv = cv
    model.provenance = {
        "campaign": {**(campaign or {}), "sample_ids": [str(s) for s in data.sample_id],
                     "material": metadata.get("material"), "simulated": bool(metadata.get("simulated", False))},
        "seed": int(seed),
        "software_version": software_version(),
        "trained_at": utc_now(),
        "n_samples": len(data),
        "excluded_samples": int((samples_df["status"].astype(str) != "ok").sum()),
    }
    return TrainingResult(model, tuple(results), data)
