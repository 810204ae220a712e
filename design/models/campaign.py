"""Reading a campaign for training: ``dataset.load`` for campaign files, or a CSV of measurements.

CSV files are accepted in two forms: the export of ``bendlab dataset export --format csv`` (the columns of
``dataset.load``), and the manual-measurement import format (``sample_id, diameter_mm, thickness_mm,
length_mm, free_length_mm, force_n, deflection_mm, phi_deg`` and optionally ``arc_length_mm``, taken as the
free length when absent), so bench data can be modelled before it is imported.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

IMPORT_COLUMNS = ("sample_id", "diameter_mm", "thickness_mm", "length_mm", "free_length_mm", "force_n",
                  "deflection_mm", "phi_deg")


@dataclass(frozen=True)
class Campaign:
    """A campaign as the trainer sees it: the samples table, the metadata, where it came from."""

    frame: pd.DataFrame
    metadata: dict
    path: str
    sha256: str

    def provenance(self) -> dict:
        return {"path": self.path, "sha256": self.sha256}


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def frame_from_csv(path) -> tuple[pd.DataFrame, dict]:
    """The samples table and metadata from a CSV (dataset export or manual import format).

    Raises
    ------
    ValueError
        For a CSV with neither set of columns.
    """
    raw = pd.read_csv(path, dtype={"sample_id": str})
    cols = set(raw.columns)
    if {"phi_rad", "metric_per_mm", "status"} <= cols:
        frame = raw.copy()
        frame["status"] = frame["status"].fillna("").astype(str)
    elif set(IMPORT_COLUMNS) <= cols:
        frame = raw.copy()
        frame["phi_rad"] = np.deg2rad(raw["phi_deg"].astype(float))
        arc = raw["arc_length_mm"].astype(float) if "arc_length_mm" in cols else raw["free_length_mm"].astype(float)
        frame["arc_length_mm"] = arc.fillna(raw["free_length_mm"].astype(float))
        frame["metric_per_mm"] = frame["phi_rad"] / frame["arc_length_mm"]
        frame["status"] = raw["status"].astype(str) if "status" in cols else "ok"
    else:
        missing = sorted(set(IMPORT_COLUMNS) - cols)
        raise ValueError(f"{path}: not a campaign CSV; it lacks {', '.join(missing)} (the import format) and "
                         "phi_rad/metric_per_mm/status (the dataset export format)")
    force = frame.loc[frame["status"] == "ok", "force_n"].astype(float)
    free = frame.loc[frame["status"] == "ok", "free_length_mm"].astype(float)
    metadata = {"material": Path(path).stem, "simulated": False,
                "force_target_n": float(force.median()) if len(force) else None,
                "free_length_mm": float(free.median()) if len(free) else None}
    return frame, metadata


def load_campaign(path) -> Campaign:
    """Load a campaign file (through ``dataset.load``) or a CSV (see the module docstring).

    Raises
    ------
    FileNotFoundError, ValueError
        With a message naming the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no campaign file at {path}")
    if path.suffix.lower() == ".csv":
        frame, metadata = frame_from_csv(path)
    else:
        try:
            from dataset import load, load_metadata
        except ImportError:
            try:  # a stale editable install maps dataset as a namespace package, skipping its __init__
                from dataset.store import load, load_metadata
            except ImportError as exc:
                raise ValueError(f"cannot read {path}: the dataset package is not available ({exc}); "
                                 "pass a CSV export, or reinstall with `pip install -e .`") from None
        frame, metadata = load(path), dict(load_metadata(path))
    return Campaign(frame, metadata, str(path), file_sha256(path))
