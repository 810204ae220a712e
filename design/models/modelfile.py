"""Model files: :func:`save_model` writes a :class:`ThicknessModel`, :func:`load_model` reads it back.

The format itself (schema, hash, atomic write, the checks on read) lives in the leaf module
:mod:`design.models.fileformat`; this module adds what needs the model classes: turning a checked document
back into the registered method's model.  Dependencies run one way: modelfile -> registry -> models -> base
-> fileformat.
"""

from __future__ import annotations

from pathlib import Path

from design.models.base import Envelope, LoadCase, ThicknessModel
from design.models.fileformat import SCHEMA, SCHEMA_VERSION, ModelFileError, document, read_document, write_document
from design.models.registry import METHODS

__all__ = ["SCHEMA", "SCHEMA_VERSION", "ModelFileError", "load_model", "model_document", "save_model"]


def model_document(model: ThicknessModel) -> dict:
    """The JSON document of a model (with its hash)."""
    return document(model.to_dict())


def save_model(model: ThicknessModel, path) -> Path:
    """Write the model file atomically (temporary file, then rename); returns the path."""
    return write_document(model.to_dict(), path)


def load_model(path) -> ThicknessModel:
    """Read a model file written by :func:`save_model` (or ``ThicknessModel.save``).

    Raises
    ------
    ModelFileError
        Missing file, not JSON, wrong or newer schema, hash mismatch, missing fields, unknown method.
    """
    path = Path(path)
    doc = read_document(path)
    method = doc.get("method")
    if method not in METHODS:
        raise ModelFileError(f"model file {path} names the unknown method {method!r} (known: {', '.join(METHODS)})")
    try:
        env = doc["envelope"]
        envelope = Envelope(t_min_mm=float(env["t_min_mm"]), t_max_mm=float(env["t_max_mm"]),
                            min_bore_mm=float(env["min_bore_mm"]),
                            diameter_range_mm=tuple(float(v) for v in env["diameter_range_mm"]),
                            metric_range_per_mm=tuple(float(v) for v in env["metric_range_per_mm"]))
        lc = doc["load_case"]
        load_case = LoadCase(force_n=float(lc["force_n"]), free_length_mm=float(lc["free_length_mm"]))
        return METHODS[method].from_parameters(doc["parameters"], envelope=envelope, load_case=load_case,
                                               provenance=doc.get("provenance"), cv=doc.get("cv"))
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"model file {path} is missing or has a bad field ({exc!r}); retrain it") from None
