"""The training set a method sees: the ``ok`` rows of a campaign as arrays, with their load case."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from design.models.base import Envelope, LoadCase

#: Columns of ``dataset.load`` a model needs.
REQUIRED_COLUMNS = ("sample_id", "diameter_mm", "thickness_mm", "free_length_mm", "status", "force_n",
                    "phi_rad", "metric_per_mm")


@dataclass(frozen=True)
class TrainingData:
    """The usable samples of a campaign, one entry per tube (all arrays (m,), float unless stated).

    Attributes
    ----------
    sample_id : (m,) object, str
    diameter_mm, thickness_mm : mm
    force_n : N, the hold mean of each test (the force the tube really carried)
    free_length_mm : mm
    phi_rad : rad, measured tip angle
    arc_length_mm : mm, measured arc length s (the free length where not measured)
    metric_per_mm : rad/mm, measured M = phi / s
    """

    sample_id: np.ndarray
    diameter_mm: np.ndarray
    thickness_mm: np.ndarray
    force_n: np.ndarray
    free_length_mm: np.ndarray
    phi_rad: np.ndarray
    arc_length_mm: np.ndarray
    metric_per_mm: np.ndarray

    def __len__(self) -> int:
        return int(self.diameter_mm.size)

    def subset(self, index) -> "TrainingData":
        """The samples at ``index`` (an int array or boolean mask)."""
        return TrainingData(**{k: getattr(self, k)[index] for k in self.__dataclass_fields__})

    @classmethod
    def from_frame(cls, frame: pd.DataFrame) -> "TrainingData":
        """The ``status == "ok"`` rows of a ``dataset.load`` DataFrame, in table order.

        Raises
        ------
        ValueError
            When a required column is missing, fewer than 3 ok rows remain, or an ok row has a missing or
            non-positive measurement.
        """
        missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
        if missing:
            raise ValueError(f"campaign table lacks the column(s) {', '.join(missing)}; expected the columns of "
                             "dataset.load (see docs/interfaces.md)")
        ok = frame[frame["status"].astype(str) == "ok"]
        if len(ok) < 3:
            raise ValueError(f"campaign has {len(ok)} samples with status 'ok'; a model needs at least 3")

        def col(name):
            return ok[name].to_numpy(dtype=float)

        phi = col("phi_rad")
        metric = col("metric_per_mm")
        free = col("free_length_mm")
        arc = col("arc_length_mm") if "arc_length_mm" in ok.columns else np.full_like(phi, np.nan)
        arc = np.where(np.isfinite(arc) & (arc > 0), arc, free)
        phi = np.where(np.isfinite(phi), phi, metric * arc)
        data = cls(ok["sample_id"].astype(str).to_numpy(dtype=object), col("diameter_mm"), col("thickness_mm"),
                   col("force_n"), free, phi, arc, metric)
        for name in ("diameter_mm", "thickness_mm", "force_n", "free_length_mm", "phi_rad", "metric_per_mm"):
            v = getattr(data, name)
            bad = ~(np.isfinite(v) & (v > 0))
            if np.any(bad):
                ids = ", ".join(data.sample_id[bad][:5])
                raise ValueError(f"ok sample(s) {ids} have a missing or non-positive {name}; fix or mark them "
                                 "failed in the campaign")
        return data


def load_case_from(metadata: dict, data: TrainingData) -> LoadCase:
    """The nominal load case: the campaign's ``force_target_n`` and ``free_length_mm``, else the medians."""
    force = metadata.get("force_target_n")
    free = metadata.get("free_length_mm")
    force = float(force) if force is not None and np.isfinite(force) else float(np.median(data.force_n))
    free = float(free) if free is not None and np.isfinite(free) else float(np.median(data.free_length_mm))
    return LoadCase(force_n=force, free_length_mm=free)


def envelope_from(data: TrainingData, *, t_min_mm=None, t_max_mm=None, min_bore_mm=None) -> Envelope:
    """The printable range and the campaign domain.

    Defaults are what the campaign demonstrates printable: t_min / t_max the thinnest / thickest wall tested,
    and the minimum bore the smallest bore diameter D - 2t among the tested tubes.
    """
    bores = data.diameter_mm - 2 * data.thickness_mm
    return Envelope(
        t_min_mm=float(np.min(data.thickness_mm) if t_min_mm is None else t_min_mm),
        t_max_mm=float(np.max(data.thickness_mm) if t_max_mm is None else t_max_mm),
        min_bore_mm=float(max(0.0, np.min(bores)) if min_bore_mm is None else min_bore_mm),
        diameter_range_mm=(float(np.min(data.diameter_mm)), float(np.max(data.diameter_mm))),
        metric_range_per_mm=(float(np.min(data.metric_per_mm)), float(np.max(data.metric_per_mm))),
    )
