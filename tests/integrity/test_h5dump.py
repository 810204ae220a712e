"""Campaign files read by the HDF5 tools labs have (Debian's ``hdf5-tools``: h5dump 1.10), not only by h5py.

Files in the newest HDF5 format (``libver="latest"`` under the HDF5 2.0 that h5py bundles) make h5dump 1.10
fail with "internal error" on every dataset; :data:`dataset.schema.HDF5_LIBVER` pins the format.  CI
installs ``hdf5-tools`` (.ci/run), so there this test runs.
"""

import re
import shutil
import subprocess

import h5py
import pytest

import dataset
from dataset.integrity import file_sha256
from dataset.schema import HDF5_LIBVER
from tests.dataset.synth import make_entry

H5DUMP = shutil.which("h5dump")


@pytest.fixture(autouse=True)
def _h5dump_installed():
    # a failure, not a skip: a skipped check would pass CI on a machine that never ran it (the README's
    # first command and .ci/run install it, as they do mbpoll)
    assert H5DUMP, "h5dump is needed (apt-get install hdf5-tools; .ci/run installs it)"


#: What h5dump prints when it cannot read something ("h5dump error: ...", "internal error", "*ERROR*");
#: plain "error" would match our own names (hold_max_error_n).
_FAILURE = re.compile(r"h5dump error|internal error|\*ERROR\*|unable to|HDF5-DIAG", re.IGNORECASE)


def _dump(*args):
    r = subprocess.run([H5DUMP, *map(str, args)], capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout + r.stderr


def test_h5dump_reads_a_campaign_index_and_a_test_file_photo_included(tmp_path):
    path = tmp_path / "c.h5"
    with dataset.CampaignWriter.create(path, material="tpu-a", simulated=True, plan=["S01", "S02"]) as w:
        w.add_test(make_entry("S01", seed=1))
        w.add_test(make_entry("S02", status="failed", reason="vision: no tube found", seed=2))
    test_file = dataset.tests_dir(path) / "S01.1.h5"
    for target in (path, test_file):
        rc, out = _dump(target)
        assert rc == 0 and not _FAILURE.search(out), out[-2000:]
    rc, out = _dump("-d", "/entry/photo/data", test_file)
    assert rc == 0 and not _FAILURE.search(out) and "H5T_STD_U16LE" in out and "( 1, 120, 160 )" in out, out[-2000:]
    rc, out = _dump("-p", "-H", "-d", "/entry/traces/force_n", test_file)
    assert rc == 0 and "CHECKSUM FLETCHER32" in out, out[-2000:]
    rc, out = _dump("-d", "/entry/attempts/sha256", path)
    assert rc == 0 and file_sha256(test_file) in out, out[-2000:]


def test_the_pinned_format_is_what_makes_h5dump_read_the_photo(tmp_path):
    """The control: the same photo in the newest format, as written before the pin, does not dump with the
    installed tools (if a future Debian's h5dump reads it, the pin can be relaxed; this says so)."""
    e = make_entry("S01")
    pinned, latest = tmp_path / "pinned.h5", tmp_path / "latest.h5"
    for p, libver in ((pinned, HDF5_LIBVER), (latest, "latest")):
        with h5py.File(p, "w", libver=libver) as f:
            f.create_dataset("photo", data=e.photo[None], chunks=(1, *e.photo.shape), compression="gzip",
                             fletcher32=True)
    rc, out = _dump(pinned)
    assert rc == 0 and not _FAILURE.search(out), out[-2000:]
    # the control itself: without the pin, these tools cannot read the photo.  If this starts to fail, the
    # HDF5 that h5py bundles or the h5dump installed has changed; re-check which format the pin needs.
    rc, out = _dump(latest)
    assert rc != 0 or _FAILURE.search(out), (
        f"h5dump now reads the 'latest' format of h5py's HDF5 {h5py.version.hdf5_version}: the pin "
        "(dataset.schema.HDF5_LIBVER) may no longer be needed for these tools")
