"""Campaign files (HDF5, NeXus-flavoured), the calibration plan, import/export and integrity checks.

A campaign is a file the user names (``campaigns/tpu-a.h5``: metadata, samples table, links to every
test) and a folder beside it (``campaigns/tpu-a.tests/``: one immutable HDF5 file per test).  See
:mod:`dataset.store` for why it is crash-safe and docs/dataset.md for the layout.  This package stores
plain arrays, numbers and dicts; it never imports ``rig`` or ``vision``.

Damaged files (stable API, used by the data service)
----------------------------------------------------
Readers keep serving the rest of a campaign when one of its files is damaged, and name that file:

* ``DamagedFileError(CampaignError)`` -- raised by ``load_test`` (and ``read_test``) for a test file that
  does not read, fails a checksum or whose size differs from the index's record.  ``str(exc)`` starts
  with the file name (``"S02.1.h5: cannot be read (...)"``); ``exc.file`` is that name, ``exc.reason``
  the rest.  A ``ValueError``, like every ``CampaignError``.
* ``damaged_files(path, *, verify=False) -> list[tuple[str, str]]`` -- (file name, reason) of each damaged
  test file, sorted.  ``verify=False`` costs about what ``list_tests`` does (opens each file, reads its
  scalars, compares its size with the index's record); ``verify=True`` also hashes every file against the
  index's sha256 and reads every dataset (fletcher32): what ``check`` does.
* ``scan_report(path) -> ScanReport`` -- ``.entries`` (the readable tests, scalars only) and ``.damaged``
  (as ``damaged_files(path)``) in one pass.
* ``load``, ``list_tests``, ``load_metadata`` and ``load_test`` of other tests keep working, leaving damaged
  test files out with a logged warning naming each; a damaged ``campaign.json`` is replaced by the copy the
  index keeps (warning), and only when there is none either do they raise ``CampaignError``.
* ``writer_active(tests_dir(path)) -> bool`` -- a writer holds the campaign's lock right now (the index may
  then lag the folder by a test; that is normal, not damage).
* ``check(path)`` -> ``CheckReport`` (``.damaged`` too) and ``repair(path)`` -> ``RepairReport``
  (``.quarantined``: (file name, reason, new path)); damaged files go to ``<campaign>.tests/quarantine/``
  with a ``<name>.why.json`` note, never deleted.
"""

from dataset.check import CheckReport, RepairReport, check, plausibility, repair
from dataset.csvio import CsvError, RowError
from dataset.exchange import export_samples, import_csv, read_import_csv
from dataset.plan import PlannedSample, make_plan, read_plan_csv, write_plan_csv
from dataset.record import TestEntry, read_test, write_test
from dataset.schema import SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS
from dataset.errors import CampaignError, DamagedFileError
from dataset.integrity import QUARANTINE_NAME, writer_active
from dataset.store import (CampaignWriter, ScanReport, damaged_files, list_tests, load, load_metadata, load_test,
                           rebuild_index, scan_report, tests_dir)
from dataset.verification import load_verifications, store_verification

__all__ = [
    "CampaignError", "CampaignWriter", "CheckReport", "CsvError", "DamagedFileError", "PlannedSample",
    "QUARANTINE_NAME", "RepairReport", "RowError", "SAMPLE_COLUMNS", "SCHEMA_VERSION", "SIM_COLUMNS", "ScanReport",
    "TestEntry", "check", "damaged_files", "export_samples", "import_csv", "list_tests", "load", "load_metadata",
    "load_test", "load_verifications", "store_verification", "make_plan", "plausibility", "read_import_csv",
    "read_plan_csv", "read_test", "rebuild_index", "repair", "scan_report", "tests_dir", "write_plan_csv",
    "write_test", "writer_active",
]
