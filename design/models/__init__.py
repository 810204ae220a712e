"""Thickness models t(D, M) learned from a bend-test campaign, all behind one interface.

Methods: ``elastica`` (closed-form large-deflection elastica with a fitted effective modulus),
``euler-bernoulli`` (small-deflection theory, for comparison), ``elastica-gp`` (elastica times a Gaussian-process
correction of the tip angle over (D, t)), ``paper-esn`` (the paper's echo state network, literally),
``esn-fixed`` (its reservoir features with a working readout), and ``auto`` (cross-validation picks).

Examples
--------
>>> from design.models import simulate_campaign, train
>>> sim = simulate_campaign(seed=1)
>>> model = train(sim.frame, sim.metadata, method="elastica", cross_validated=False)
>>> t = model.thickness_mm([8.0, 12.0], [0.007, 0.002])     # D (mm), M (rad/mm) -> t (mm)
>>> bool(((t >= 1.0) & (t <= 6.0)).all())
True
>>> model.metric_per_mm([8.0, 12.0], t).round(4)               # and back
array([0.007, 0.002])
>>> bool(abs(model.effective_modulus_mpa(10.0, 2.0) / sim.oracle.modulus_mpa - 1) < 0.03)
True
"""

from design.models.base import Envelope, ExtrapolationWarning, LoadCase, ThicknessModel
from design.models.campaign import Campaign, load_campaign
from design.models.data import TrainingData, envelope_from, load_case_from
from design.models.modelfile import ModelFileError, load_model, save_model
from design.models.oracle import ElasticaOracle, Oracle, creep_modulus_mpa, oracle_from_campaign
from design.models.registry import METHODS, fit_method
from design.models.synthetic import SimulatedCampaign, simulate_campaign
from design.models.training import TrainingResult, train, train_with_results
from design.models.validation import CVResult, compare_data, cross_validate, format_table, pick_best


def compare(samples_df, metadata, *, methods=None, seed=0, oracle="campaign", progress=None, loo="fast",
            executor=None) -> list:
    """Cross-validated figures (:class:`CVResult`) of every method (or ``methods``) on a campaign table; the
    options as for :func:`compare_data`."""
    data = TrainingData.from_frame(samples_df)
    if isinstance(oracle, str):
        oracle = oracle_from_campaign(samples_df, metadata)
    return compare_data(data, envelope=envelope_from(data), load_case=load_case_from(metadata, data),
                        methods=methods, seed=seed, oracle=oracle, progress=progress, loo=loo, executor=executor)


__all__ = [
    "CVResult", "Campaign", "ElasticaOracle", "Envelope", "ExtrapolationWarning", "LoadCase", "METHODS",
    "ModelFileError", "Oracle", "SimulatedCampaign", "ThicknessModel", "TrainingData", "compare", "compare_data",
    "creep_modulus_mpa", "cross_validate", "fit_method", "format_table", "load_campaign", "load_model",
    "oracle_from_campaign", "pick_best", "save_model", "simulate_campaign", "train", "TrainingResult",
    "train_with_results",
]
