"""The methods by name, simplest first (the order ``auto`` breaks near-ties in)."""

from __future__ import annotations

from design.models.base import Envelope, LoadCase, ThicknessModel
from design.models.data import TrainingData
from design.models.esn import FixedESNModel, PaperESNModel
from design.models.gp import ElasticaGPModel
from design.models.physics import ElasticaModel, EulerBernoulliModel

METHODS: dict[str, type[ThicknessModel]] = {
    "elastica": ElasticaModel,
    "euler-bernoulli": EulerBernoulliModel,
    "elastica-gp": ElasticaGPModel,
    "esn-fixed": FixedESNModel,
    "paper-esn": PaperESNModel,
}


def method_class(name: str) -> type[ThicknessModel]:
    """The model class registered under ``name``; ValueError naming the known ones otherwise."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of auto, {', '.join(METHODS)}") from None


def fit_method(name: str, data: TrainingData, *, envelope: Envelope, load_case: LoadCase,
               seed: int = 0) -> ThicknessModel:
    """Fit one method on a training set (no cross-validation, no provenance)."""
    return method_class(name).fit(data, envelope=envelope, load_case=load_case, seed=seed)
