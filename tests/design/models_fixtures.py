"""Campaigns for the thickness-model tests, generated from the physics (see design.models.synthetic):
F = 0.373 N on L = 90 mm of a standard linear solid (E0 15 MPa, E_inf 10 MPa, tau 4 s) photographed 3 s into
the hold, i.e. the elastica at the creep modulus 1/J(3 s) = 12.53 MPa, with phi noise 0.2 deg, deflection
0.05 mm, arc length 0.1 mm, force 2 mN."""

import functools

import numpy as np
import pandas as pd
import pytest

from design.models import simulate_campaign


@functools.lru_cache(maxsize=None)
def simulated(seed=0, n_grid=25, n_random=20, n_aborted=2):
    return simulate_campaign(seed=seed, n_grid=n_grid, n_random=n_random, n_aborted=n_aborted)


def write_import_csv(path, seed=11):
    """A bench-measurement CSV in the dataset import format (phi in degrees, no status, no sim columns)."""
    sim = simulate_campaign(seed=seed)
    f = sim.frame
    out = pd.DataFrame({
        "sample_id": f["sample_id"], "diameter_mm": f["diameter_mm"], "thickness_mm": f["thickness_mm"],
        "length_mm": f["length_mm"], "free_length_mm": f["free_length_mm"], "force_n": f["force_n"].round(4),
        "deflection_mm": f["deflection_mm"].round(3), "phi_deg": np.rad2deg(f["phi_rad"]).round(3),
        "arc_length_mm": f["arc_length_mm"].round(2), "notes": "bench",
    })
    out.to_csv(path, index=False)
    return sim


@pytest.fixture(scope="module")
def sim_campaign():
    return simulated()


@pytest.fixture(scope="module")
def csv_campaign(tmp_path_factory):
    """(Campaign imported by ``dataset.import_csv`` from a bench CSV and read back through ``dataset.load``,
    the SimulatedCampaign the CSV was written from)."""
    import dataset
    from design.models import load_campaign

    root = tmp_path_factory.mktemp("models_csv")
    sim = write_import_csv(root / "bench.csv")
    dataset.import_csv(root / "bench.csv", material="tpu-bench", out=root / "bench.h5")
    return load_campaign(root / "bench.h5"), sim
