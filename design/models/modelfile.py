"""The model file: one JSON document, self-describing and checked on load.

Layout (schema ``bendlab.thickness-model``, version 1)::

    {"schema": "bendlab.thickness-model", "schema_version": 1,
     "method": "elastica", "parameters": {...},
     "envelope": {"t_min_mm", "t_max_mm", "min_bore_mm", "diameter_range_mm", "metric_range_per_mm"},
     "load_case": {"force_n", "free_length_mm"},
     "provenance": {"campaign": {"path", "sha256", "sample_ids", ...}, "software_version", "seed", ...},
     "cv": {...cross-validation figures...},
     "software_version": "...",
     "sha256": "<hash of everything above, canonical JSON>"}

A file from a newer schema, one whose content does not match its hash (truncated, edited, bit-rotted) or one
missing a field is refused with :class:`ModelFileError` naming the file and what to do.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from design.models.base import Envelope, LoadCase, ThicknessModel
from recordkit import json_safe, software_version

SCHEMA = "bendlab.thickness-model"
SCHEMA_VERSION = 1


class ModelFileError(ValueError):
    """A model file that cannot be used (missing, corrupted, newer schema, unknown method)."""


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def model_document(model: ThicknessModel) -> dict:
    """The JSON document of a model (with its hash)."""
    body = json_safe({"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **model.to_dict(),
                   "software_version": software_version()})
    return {**body, "sha256": _digest(body)}


def save_model(model: ThicknessModel, path) -> Path:
    """Write the model file atomically (temporary file, then rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(model_document(model), indent=1, allow_nan=False)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a model file is meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_model(path) -> ThicknessModel:
    """Read a model file written by :func:`save_model`.

    Raises
    ------
    ModelFileError
        Missing file, not JSON, wrong or newer schema, hash mismatch, missing fields, unknown method.
    """
    from design.models.registry import METHODS

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ModelFileError(f"no model file at {path}; train one with `bendlab train CAMPAIGN --out {path}`") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"cannot read model file {path}: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"model file {path} is not valid JSON ({exc.msg} at line {exc.lineno}): it is "
                             "truncated or corrupted; retrain it with `bendlab train`") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ModelFileError(f"{path} is not a bendlab thickness-model file (schema {SCHEMA!r} expected)")
    version = doc.get("schema_version")
    if not isinstance(version, int):
        raise ModelFileError(f"model file {path} has no integer schema_version; it is corrupted")
    if version > SCHEMA_VERSION:
        raise ModelFileError(f"model file {path} has schema version {version}, newer than this bendlab reads "
                             f"({SCHEMA_VERSION}); upgrade bendlab (the file says it was written by "
                             f"{doc.get('software_version', 'an unknown version')})")
    stored = doc.pop("sha256", None)
    if stored != _digest(doc):
        raise ModelFileError(f"model file {path} does not match its checksum: it was edited or corrupted; "
                             "retrain it with `bendlab train`")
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
