"""The "truth" a model is judged against: the metric M a tube (D, t) really gets under the rig's load.

An oracle is any object with ``metric_per_mm(diameter_mm, thickness_mm) -> ndarray`` (:class:`Oracle`).  For a
simulated campaign the truth is the simulator's material (the ``sim_*`` columns) through the physics of
``mechanics``; the lead can swap in the rig simulator itself (bend a tube, photograph, measure) behind the same
protocol.

Effective-modulus convention (shared with :mod:`design.models.synthetic`): the rig holds the force F for a few
seconds before the photo, and the material is a standard linear solid (one Prony term: E0, E_inf, tau).  Under
quasi-linear viscoelasticity (``mechanics.QLVForce``) a constant force F from t = 0 gives an elastic response
f(delta(t)) = F J(t) exactly, J the creep compliance; so the photographed shape is the elastica at the creep
modulus E_eff = 1 / J(t_photo), with

    J(t) = 1/E_inf - (1/E_inf - 1/E0) exp(-t / tau_c),   tau_c = tau E0 / E_inf   (retardation time).

The real rig ramps the force up first, so its effective modulus lies slightly below this step-load value;
the convention is stated so the sim and this oracle agree, not claimed to be the rig's exact history.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pandas as pd

from design.models.base import elastica_metric_per_mm

#: Time under the held load when the photo is taken (s), unless the campaign says otherwise.
DEFAULT_PHOTO_TIME_S = 3.0


class Oracle(Protocol):
    def metric_per_mm(self, diameter_mm, thickness_mm) -> np.ndarray:
        """The metric M (rad/mm) that tube really gets under the load case."""


def creep_modulus_mpa(*, instant_modulus_mpa, relaxed_modulus_mpa, tau_s, time_s):
    """1 / J(t) (MPa) of a standard linear solid held at constant stress for ``time_s`` (s).

    Examples
    --------
    >>> round(float(creep_modulus_mpa(instant_modulus_mpa=15, relaxed_modulus_mpa=10, tau_s=4, time_s=0)), 6)
    15.0
    >>> round(float(creep_modulus_mpa(instant_modulus_mpa=15, relaxed_modulus_mpa=10, tau_s=4, time_s=3)), 3)
    12.534
    """
    e0, einf = float(instant_modulus_mpa), float(relaxed_modulus_mpa)
    tau_c = float(tau_s) * e0 / einf
    j = 1 / einf - (1 / einf - 1 / e0) * np.exp(-np.asarray(time_s, float) / tau_c)
    return 1.0 / j


@dataclass(frozen=True)
class ElasticaOracle:
    """Truth of an elastic material of a known effective modulus (MPa) under the load case (N, mm)."""

    modulus_mpa: float
    force_n: float
    free_length_mm: float

    def metric_per_mm(self, diameter_mm, thickness_mm):
        return elastica_metric_per_mm(np.asarray(diameter_mm, float), np.asarray(thickness_mm, float),
                                      modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                      free_length_mm=self.free_length_mm)

    @classmethod
    def from_material(cls, *, instant_modulus_mpa, relaxed_modulus_mpa, tau_s, force_n, free_length_mm,
                      photo_time_s=DEFAULT_PHOTO_TIME_S) -> "ElasticaOracle":
        e = creep_modulus_mpa(instant_modulus_mpa=instant_modulus_mpa, relaxed_modulus_mpa=relaxed_modulus_mpa,
                              tau_s=tau_s, time_s=photo_time_s)
        return cls(float(e), float(force_n), float(free_length_mm))


def oracle_from_campaign(frame: pd.DataFrame, metadata: dict, *, photo_time_s=None) -> ElasticaOracle | None:
    """The simulator's true material as an oracle, or None for a campaign without ``sim_*`` columns.

    When the campaign records the simulator's effective modulus at each photo (``sim_effective_modulus_mpa``:
    the modulus whose elastica gives the true deflection at the true force, i.e. what the hold protocol
    really produced), the oracle is the elastica at the median of it.  Otherwise it falls back to the creep
    modulus of the Prony material (median of ``sim_modulus_mpa``, ``sim_relaxed_modulus_mpa``, ``sim_tau_s``)
    at ``metadata["photo_time_s"]``.  Both use the campaign's nominal load case.
    """
    cols = ("sim_modulus_mpa", "sim_relaxed_modulus_mpa", "sim_tau_s")
    if not all(c in frame.columns for c in cols):
        return None
    ok = frame[frame["status"].astype(str) == "ok"]
    if ok.empty:
        return None
    force = metadata.get("force_target_n") or float(np.median(ok["force_n"].to_numpy(dtype=float)))
    free = metadata.get("free_length_mm") or float(np.median(ok["free_length_mm"].to_numpy(dtype=float)))
    if "sim_effective_modulus_mpa" in ok.columns and photo_time_s is None:
        e_eff = ok["sim_effective_modulus_mpa"].to_numpy(dtype=float)
        if e_eff.size and np.all(np.isfinite(e_eff)):
            return ElasticaOracle(float(np.median(e_eff)), float(force), float(free))
    vals = [ok[c].to_numpy(dtype=float) for c in cols]
    if any(v.size == 0 or not np.all(np.isfinite(v)) for v in vals):
        return None
    e0, einf, tau = (float(np.median(v)) for v in vals)
    t_photo = photo_time_s if photo_time_s is not None else metadata.get("photo_time_s", DEFAULT_PHOTO_TIME_S)
    return ElasticaOracle.from_material(instant_modulus_mpa=e0, relaxed_modulus_mpa=einf, tau_s=tau,
                                        force_n=float(force), free_length_mm=float(free),
                                        photo_time_s=float(t_photo))
