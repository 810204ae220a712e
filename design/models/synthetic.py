"""Simulated calibration campaigns straight from the physics, in the table format of ``dataset.load``.

For tests and benchmarks (and until a rig-simulated campaign file is at hand): the paper's 45 tubes
(25 spread evenly over the feasible D x t region, 20 at random), each held at F on the free length, the
photographed tip angle the elastica at the creep modulus of the photo time (convention of
:mod:`design.models.oracle`), plus measurement noise: tip angle ~0.2 deg, deflection ~0.05 mm, arc length
~0.1 mm, hold-mean force ~2 mN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

import mechanics
from design.models.base import ALPHA_MAX
from design.models.oracle import DEFAULT_PHOTO_TIME_S, ElasticaOracle, creep_modulus_mpa


@dataclass(frozen=True)
class SimulatedCampaign:
    """A simulated campaign: the samples table, its metadata and the true material as an oracle."""

    frame: pd.DataFrame
    metadata: dict
    oracle: ElasticaOracle


def feasible_plan(*, seed=0, n_grid=25, n_random=20, diameter_range_mm=(6.0, 14.0), thickness_range_mm=(1.0, 6.0),
                  min_bore_mm=1.0):
    """(D, t) of the campaign tubes (mm), grid first then random: the campaign plan's own layout
    (:func:`dataset.plan.grid_points` and :func:`dataset.plan.random_points`, seeded)."""
    from dataset.plan import grid_points, random_points

    k = int(round(np.sqrt(n_grid)))
    ranges = {"d_range_mm": diameter_range_mm, "t_range_mm": thickness_range_mm, "min_bore_mm": min_bore_mm}
    grid = grid_points(n_d=k, n_t=k, **ranges)
    rand = random_points(n_random, rng=np.random.default_rng(seed), avoid=grid, **ranges)
    pts = np.vstack([grid, rand])
    return pts[:, 0], pts[:, 1]


def simulate_campaign(*, seed=0, n_grid=25, n_random=20, n_aborted=0, diameter_range_mm=(6.0, 14.0),
                      thickness_range_mm=(1.0, 6.0), min_bore_mm=1.0, length_mm=100.0, free_length_mm=90.0,
                      force_n=0.373, instant_modulus_mpa=15.0, relaxed_modulus_mpa=10.0, tau_s=4.0,
                      photo_time_s=DEFAULT_PHOTO_TIME_S, phi_noise_deg=0.2, deflection_noise_mm=0.05,
                      arc_length_noise_mm=0.1, force_noise_n=0.002) -> SimulatedCampaign:
    """A seeded simulated campaign.

    Parameters
    ----------
    seed : int
        Seeds the random tubes and the noise.
    n_aborted : int
        Extra tubes stored with status "aborted" and no measurement (must be ignored by training).
    Others : see the module docstring; units in the names.

    Returns
    -------
    SimulatedCampaign
    """
    rng = np.random.default_rng(seed)
    d, t = feasible_plan(seed=seed, n_grid=n_grid, n_random=n_random, diameter_range_mm=diameter_range_mm,
                         thickness_range_mm=thickness_range_mm, min_bore_mm=min_bore_mm)
    n = d.size
    e_eff = float(creep_modulus_mpa(instant_modulus_mpa=instant_modulus_mpa, relaxed_modulus_mpa=relaxed_modulus_mpa,
                                    tau_s=tau_s, time_s=photo_time_s))
    f = force_n + rng.normal(0.0, force_noise_n, n)
    alpha = f * free_length_mm**2 / (e_eff * mechanics.second_moment_mm4(d, t))
    phi, y, _ = mechanics.tip_state_for_alpha(np.minimum(alpha, ALPHA_MAX))
    phi_meas = phi + rng.normal(0.0, np.deg2rad(phi_noise_deg), n)
    defl = y * free_length_mm + rng.normal(0.0, deflection_noise_mm, n)
    arc = free_length_mm + rng.normal(0.0, arc_length_noise_mm, n)
    frame = pd.DataFrame({
        "sample_id": [f"T{i + 1:03d}" for i in range(n)],
        "diameter_mm": d, "thickness_mm": t, "length_mm": length_mm, "free_length_mm": free_length_mm,
        "status": "ok", "reason": "", "force_n": f, "hold_max_error_n": np.abs(rng.normal(0, 0.004, n)),
        "deflection_mm": defl, "phi_rad": phi_meas, "arc_length_mm": arc, "metric_per_mm": phi_meas / arc,
        "photo_ref": "", "started_at": "", "finished_at": "",
        "sim_modulus_mpa": instant_modulus_mpa, "sim_relaxed_modulus_mpa": relaxed_modulus_mpa, "sim_tau_s": tau_s,
    })
    if n_aborted:
        bad = frame.iloc[:n_aborted].copy()
        bad["sample_id"] = [f"X{i + 1:03d}" for i in range(n_aborted)]
        bad["status"] = "aborted"
        bad["reason"] = "force ceiling"
        for c in ("force_n", "deflection_mm", "phi_rad", "arc_length_mm", "metric_per_mm"):
            bad[c] = np.nan
        frame = pd.concat([frame, bad], ignore_index=True)
    metadata = {"material": "sim-sls", "printer": "simulated", "operator": "synthetic", "schema_version": 1,
                "software_version": "", "created_at": "", "updated_at": "", "force_target_n": force_n,
                "free_length_mm": free_length_mm, "simulated": True, "photo_time_s": photo_time_s}
    oracle = ElasticaOracle(e_eff, force_n, free_length_mm)
    return SimulatedCampaign(frame, metadata, oracle)
