import json
import math

import h5py
import numpy as np
import pytest

import dataset
from dataset import CampaignError, CampaignWriter
from dataset.schema import SAMPLE_COLUMNS, SIM_COLUMNS
from tests.dataset.synth import make_entry


def _campaign(tmp_path, entries, **kw):
    path = tmp_path / "c.h5"
    with CampaignWriter.create(path, material="tpu-a", simulated=True, plan=[e.sample_id for e in entries],
                               **kw) as w:
        for e in entries:
            w.add_test(e)
    return path


def test_round_trip_of_one_test_keeps_every_array(tmp_path):
    e = make_entry("S01", n_trace=1000, photo_shape=(50, 60, 3))
    e = dataset.TestEntry(**{**e.__dict__, "photo": e.photo[..., 0].astype(np.uint8)})
    path = _campaign(tmp_path, [e])
    back = dataset.load_test(path, "S01.1")
    assert back == e
    for k in e.traces:
        np.testing.assert_array_equal(back.traces[k], e.traces[k])
    assert back.photo.dtype == np.uint8 and back.photo.shape == (50, 60)
    np.testing.assert_array_equal(back.photo, e.photo)
    np.testing.assert_array_equal(back.vision["centerline_mm"], e.vision["centerline_mm"])
    assert back.config == e.config and back.sim == e.sim and back.photo_info == e.photo_info
    assert dataset.load_test(path, "S01") == e  # a sample id picks its representative test


def test_load_has_exactly_the_documented_columns_with_units(tmp_path):
    path = _campaign(tmp_path, [make_entry("S01"), make_entry("S02", thickness_mm=3.0)])
    df = dataset.load(path)
    assert list(df.columns) == [c for c, _, _ in SAMPLE_COLUMNS + SIM_COLUMNS]
    assert df["sample_id"].tolist() == ["S01", "S02"]
    assert df["thickness_mm"].tolist() == [2.0, 3.0]
    assert df["photo_ref"].tolist() == ["S01.1/photo", "S02.1/photo"]
    assert df["sim_modulus_mpa"].tolist() == [26.0, 26.0]
    with h5py.File(path) as f:
        assert f["entry"].attrs["NX_class"] == "NXentry"
        for name, unit, _ in SAMPLE_COLUMNS:
            assert f["entry/samples"][name].attrs["units"] == unit
        # the external link makes the campaign file show the whole test
        assert f["entry/tests/S02.1/traces/force_n"].attrs["units"] == "N"


def test_metadata(tmp_path):
    path = _campaign(tmp_path, [make_entry("S01")], printer="prusa-mk4", operator="ana")
    meta = dataset.load_metadata(path)
    for key in dataset.schema.METADATA_KEYS:
        assert key in meta
    assert meta["material"] == "tpu-a" and meta["printer"] == "prusa-mk4" and meta["simulated"] is True
    assert meta["force_target_n"] == pytest.approx(0.373) and meta["free_length_mm"] == 80.0
    assert meta["updated_at"] >= meta["created_at"]


def test_failed_attempts_are_kept_and_the_ok_one_represents_the_sample(tmp_path):
    entries = [make_entry("S01", 1, status="aborted", reason="force ceiling reached"),
               make_entry("S01", 2), make_entry("S02", 1, status="failed", reason="vision: no tube found")]
    path = _campaign(tmp_path, entries)
    df = dataset.load(path).set_index("sample_id")
    assert df.loc["S01", "status"] == "ok" and df.loc["S01", "photo_ref"] == "S01.2/photo"
    assert df.loc["S02", "status"] == "failed" and df.loc["S02", "reason"] == "vision: no tube found"
    assert math.isnan(df.loc["S02", "metric_per_mm"])
    tests = dataset.list_tests(path)
    assert tests["test_id"].tolist() == ["S01.1", "S01.2", "S02.1"]
    assert tests["status"].tolist() == ["aborted", "ok", "failed"]


def test_writer_refuses_duplicates_overwrite_and_a_second_writer(tmp_path):
    path = _campaign(tmp_path, [make_entry("S01")])
    with pytest.raises(CampaignError, match="already exists"):
        CampaignWriter.create(path, material="x")
    with CampaignWriter.open(path) as w:
        with pytest.raises(CampaignError, match="already stored; use attempt 2"):
            w.add_test(make_entry("S01"))
        with pytest.raises(CampaignError, match="another process is writing"):
            CampaignWriter.open(path)
    with pytest.raises(CampaignError, match="must end in .h5"):
        CampaignWriter.create(tmp_path / "c.hdf", material="x")


def test_stale_index_is_read_through_and_repaired(tmp_path):
    path = _campaign(tmp_path, [make_entry("S01")])
    folder = dataset.tests_dir(path)
    # what a kill between the test's rename and the index's rename leaves: a test the index does not list
    dataset.write_test(folder / "S02.1.h5", make_entry("S02"))
    (folder / ".tmp-0123-S03.1.h5").write_bytes(b"\x89HDF half written")
    assert dataset.load(path)["sample_id"].tolist() == ["S01", "S02"]
    report = dataset.check(path)
    assert report.ok, report.problems
    assert any("behind its folder" in w for w in report.warnings)
    assert any("leftover" in w for w in report.warnings)
    dataset.repair(path)
    report = dataset.check(path)
    assert report.ok and not any("behind" in w or "leftover" in w for w in report.warnings)
    with h5py.File(path) as f:
        assert json.loads(f["entry"].attrs["bendlab_metadata"])["material"] == "tpu-a"


def test_bad_entries_are_refused():
    with pytest.raises(ValueError, match="sample id '../x' is not usable"):
        make_entry("../x")
    with pytest.raises(ValueError, match="status 'done'"):
        make_entry("S01", status="done")
