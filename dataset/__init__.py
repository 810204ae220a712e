"""Campaign files (HDF5, NeXus-flavoured), the calibration plan, import/export and integrity checks.

A campaign is a file the user names (``campaigns/tpu-a.h5``: metadata, samples table, links to every
test) and a folder beside it (``campaigns/tpu-a.tests/``: one immutable HDF5 file per test).  See
:mod:`dataset.store` for why it is crash-safe and docs/dataset.md for the layout.  This package stores
plain arrays, numbers and dicts; it never imports ``rig`` or ``vision``.
"""

from dataset.check import CheckReport, check, repair
from dataset.csvio import CsvError, RowError
from dataset.exchange import export_samples, import_csv, read_import_csv
from dataset.plan import PlannedSample, make_plan, read_plan_csv, write_plan_csv
from dataset.record import TestEntry, read_test, write_test
from dataset.schema import SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS
from dataset.store import (CampaignError, CampaignWriter, list_tests, load, load_metadata, load_test,
                           rebuild_index, tests_dir)
from dataset.verification import load_verifications, store_verification

__all__ = [
    "CampaignError", "CampaignWriter", "CheckReport", "CsvError", "PlannedSample", "RowError",
    "SAMPLE_COLUMNS", "SCHEMA_VERSION", "SIM_COLUMNS", "TestEntry", "check", "export_samples", "import_csv",
    "list_tests", "load", "load_metadata", "load_test", "load_verifications", "store_verification", "make_plan", "read_import_csv", "read_plan_csv",
    "read_test", "rebuild_index", "repair", "tests_dir", "write_plan_csv", "write_test",
]
