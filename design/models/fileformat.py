"""The model file's format: one self-describing JSON document, hashed, written atomically, checked on read.

A leaf module (trimesh's serializers are the example): it works on plain dicts and knows no model class, so
:class:`~design.models.base.ThicknessModel` can write itself through it and :mod:`design.models.modelfile`
can turn what it reads back into a model, without either importing the other.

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

from recordkit import json_safe, software_version

SCHEMA = "bendlab.thickness-model"
SCHEMA_VERSION = 1


class ModelFileError(ValueError):
    """A model file that cannot be used (missing, corrupted, newer schema, unknown method)."""


def digest(body: dict) -> str:
    """The hash a document stores as ``sha256``: SHA-256 of ``body`` (the document less that field) as
    canonical JSON (sorted keys, no spaces, no NaN)."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def document(body: dict) -> dict:
    """The JSON document of a model's ``to_dict()`` body: schema header, software version and hash added."""
    doc = json_safe({"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **body,
                     "software_version": software_version()})
    return {**doc, "sha256": digest(doc)}


def write_document(body: dict, path) -> Path:
    """Write the document of ``body`` (a model's ``to_dict()``) atomically: temporary file, then rename.

    Returns the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(document(body), indent=1, allow_nan=False)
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


def read_document(path) -> dict:
    """Read and check a model file; returns its document without the ``sha256`` field.

    Raises
    ------
    ModelFileError
        Missing file, not JSON, wrong or newer schema, hash mismatch.  (The fields inside are checked by
        :func:`design.models.modelfile.load_model`.)
    """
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
    if stored != digest(doc):
        raise ModelFileError(f"model file {path} does not match its checksum: it was edited or corrupted; "
                             "retrain it with `bendlab train`")
    return doc
