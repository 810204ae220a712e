"""Damaged campaign files through ``bendlab dataset check|show`` and the Python API (issue 12).

A flipped byte in each kind of dataset (a test file's results scalar, a trace, the photo, the index's
samples column), a truncated test file, a truncated ``campaign.json``, an implausible "ok" test, an index
that disagrees with its test file, and a reader running beside a writer.  Every case asserts the clear
message, the exit code, what ``--repair`` moves to quarantine (moved, not deleted), and that nothing
already recorded changed.
"""

import hashlib
import json
import logging
import math
import os
from dataclasses import replace

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import dataset
from bendlab.cli import app
from dataset.store import index_stamps, write_index
from tests.dataset.synth import make_entry

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _campaign(tmp_path, n=3, planned=4):
    path = tmp_path / "c.h5"
    with dataset.CampaignWriter.create(path, material="tpu-a", simulated=True,
                                       plan=[f"S0{i}" for i in range(1, planned + 1)]) as w:
        for i in range(1, n + 1):
            w.add_test(make_entry(f"S0{i}", seed=i))
    return path


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _snapshot(path):
    """Bytes of every test file and the samples table: what must not change for the undamaged ones."""
    folder = dataset.tests_dir(path)
    return ({p.name: _sha(p) for p in folder.glob("*.h5")},
            dataset.load(path).set_index("sample_id").to_dict(orient="index"))


def _flip(path, name, n=8):
    """Invert ``n`` bytes of dataset ``name``'s stored data (the middle of its first chunk), in place."""
    with h5py.File(path, "r") as f:
        ds = f[name]
        if ds.chunks:
            info = ds.id.get_chunk_info(0)
            offset, size = info.byte_offset, info.size
        else:
            offset, size = ds.id.get_offset(), ds.id.get_storage_size()
    start = offset + max(0, size // 2 - n // 2)
    raw = bytearray(path.read_bytes())
    for i in range(start, min(start + n, offset + size)):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))


def _assert_quarantined(path, name, content_sha):
    folder = dataset.tests_dir(path)
    moved = folder / dataset.QUARANTINE_NAME / name
    assert not (folder / name).exists()
    assert moved.is_file() and _sha(moved) == content_sha  # moved as it was, not rewritten, not deleted
    note = json.loads((moved.parent / f"{name}.why.json").read_text())
    assert note["file"] == name and note["reason"] and note["quarantined_at"]
    return note


def _assert_others_unchanged(before, after, gone_sample):
    files_before, rows_before = before
    files_after, rows_after = after
    for name, sha in files_before.items():
        if not name.startswith(gone_sample + "."):
            assert files_after[name] == sha, name
    for sid, row in rows_before.items():
        if sid != gone_sample:
            _same_row(rows_after[sid], row)


def _same_row(a, b):
    for k in b:
        x, y = a[k], b[k]
        if isinstance(y, float) and math.isnan(y):
            assert isinstance(x, float) and math.isnan(x), k
        else:
            assert x == y, k
    return True


# ---- a flipped byte, one test per kind of dataset ---------------------------------------------------------

@pytest.mark.parametrize("dataset_name", ["entry/results/force_n", "entry/traces/force_n", "entry/photo/data"])
def test_a_flipped_byte_in_a_test_file_is_found_and_repair_quarantines_the_file(tmp_path, dataset_name):
    path = _campaign(tmp_path)
    before = _snapshot(path)
    victim = dataset.tests_dir(path) / "S02.1.h5"
    recorded = before[1]["S02"]["force_n"]
    _flip(victim, dataset_name)
    if dataset_name == "entry/results/force_n":  # the case: 0.373 N read back as a different number
        with h5py.File(victim, "r") as f:
            assert f[dataset_name][()] != recorded
    damaged_sha = _sha(victim)

    r = _run("dataset", "check", path)
    assert r.exit_code == 1, r.output
    problem = next(line for line in r.output.splitlines() if line.startswith("problem: S02.1.h5"))
    if dataset_name == "entry/results/force_n":  # a scalar carries no fletcher32: the index's sha256 tells
        assert "sha256 mismatch" in problem
    else:
        assert f"dataset {dataset_name} fails its checksum" in problem
    assert "not tested yet (S04)" in r.output and "S02" not in r.output.split("not tested yet")[1]
    assert dataset.damaged_files(path, verify=True)[0][0] == "S02.1.h5"

    r = _run("dataset", "check", path, "--repair")
    assert f"moved S02.1.h5 to {dataset.tests_dir(path) / 'quarantine' / 'S02.1.h5'}" in r.output
    assert r.exit_code == 0, r.output  # whole again: S02 is back to "to be tested"
    assert "not tested yet (S02, S04)" in r.output and "quarantine" in r.output
    _assert_quarantined(path, "S02.1.h5", damaged_sha)
    table = dataset.load(path)
    assert table["sample_id"].tolist() == ["S01", "S03"]  # no value of the damaged file went into the index
    _assert_others_unchanged(before, _snapshot(path), "S02")
    with dataset.CampaignWriter.open(path) as w:  # the retest gets a new test id, never the quarantined one
        assert w.next_attempt("S02") == 2


def test_a_flipped_byte_in_the_index_samples_table_is_found_and_repair_rebuilds_it(tmp_path):
    path = _campaign(tmp_path)
    files_before, rows_before = _snapshot(path)
    _flip(path, "entry/samples/force_n")
    r = _run("dataset", "check", path)
    assert r.exit_code == 1
    assert f"problem: {path}: dataset entry/samples/force_n fails its checksum" in r.output
    # readers are not fooled either: they fall back to the test files
    assert dataset.load(path).set_index("sample_id")["force_n"].to_dict() == {
        s: row["force_n"] for s, row in rows_before.items()}
    r = _run("dataset", "check", path, "--repair")
    assert r.exit_code == 0, r.output
    files_after, rows_after = _snapshot(path)
    assert files_after == files_before
    for sid, row in rows_before.items():
        _same_row(rows_after[sid], row)


def test_a_flipped_byte_in_the_index_attempts_is_named_and_readers_use_the_test_files(tmp_path):
    path = _campaign(tmp_path)
    _flip(path, "entry/attempts/sha256")
    report = dataset.check(path)
    assert any("dataset entry/attempts/sha256 fails its checksum" in p for p in report.problems), report.problems
    assert dataset.load(path)["sample_id"].tolist() == ["S01", "S02", "S03"]
    dataset.repair(path)
    assert dataset.check(path).ok


def test_an_index_that_disagrees_with_its_test_file_is_a_problem(tmp_path):
    path = _campaign(tmp_path)
    meta = dataset.load_metadata(path)
    entries = [dataset.read_test(p, arrays=False) for p in sorted(dataset.tests_dir(path).glob("*.h5"))]
    # an index whose checksums are all right but whose S02 row says -12.06 N (the number)
    entries[1] = replace(entries[1], force_n=-12.06)
    write_index(path, meta, entries, {k: v for k, v in index_stamps(path).items()})
    report = dataset.check(path)
    assert not report.ok
    assert any("sample S02: the index says force_n = -12.06 N, its test file says 0.37" in p
               for p in report.problems), report.problems
    dataset.repair(path)  # the file is whole, so its value is the one that goes back
    assert dataset.load(path).set_index("sample_id").at["S02", "force_n"] == pytest.approx(0.373, abs=0.01)
    assert dataset.check(path).ok


# ---- plausibility of ok tests ----------------------------------------------------------------------------

@pytest.mark.parametrize("change, words", [
    ({"force_n": -12.06}, "force_n -12.06 N is outside the hold band 0.373 N ± 1 % (the hold band of its rig config)"),
    ({"force_n": 0.5}, "outside the hold band 0.373 N ± 5 % (the fallback band"),
    ({"deflection_mm": -3.0}, "deflection_mm -3 mm is not positive"),
    ({"phi_rad": 2.0, "metric_per_mm": 2.0 / 80.0}, "phi_rad 2 rad is outside (0, pi/2)"),
    ({"arc_length_mm": 30.0, "metric_per_mm": 0.45 / 30.0, "phi_rad": 0.45}, "arc_length_mm 30 mm is not within 20 %"),
    ({"metric_per_mm": 1.0}, "metric_per_mm 1 != phi_rad / arc_length_mm"),
])
def test_an_implausible_ok_test_is_a_problem(tmp_path, change, words):
    e = make_entry("S01")
    config = {"hold": {"band_frac": 0.01}} if "rig config" in words else e.config
    path = tmp_path / "c.h5"
    with dataset.CampaignWriter.create(path, material="tpu-a", simulated=True, plan=["S01"]) as w:
        w.add_test(replace(e, config=config, **change))
    r = _run("dataset", "check", path)
    assert r.exit_code == 1, r.output
    assert "problem: S01.1: " in r.output and words in r.output, r.output


def test_a_plausible_ok_test_passes_with_the_recorded_band(tmp_path):
    e = make_entry("S01")
    path = tmp_path / "c.h5"
    with dataset.CampaignWriter.create(path, material="tpu-a", simulated=True, plan=["S01"]) as w:
        w.add_test(replace(e, config={"hold": {"band_frac": 0.01}}, force_n=0.373 * 1.009))
    assert dataset.check(path).ok
    assert dataset.plausibility(replace(e, config={"hold": {"band_frac": 0.01}}, force_n=0.373 * 1.011))


# ---- a truncated test file ----------------------------------------------------------------------------------

def test_a_truncated_test_file_is_named_the_rest_is_served_and_repair_quarantines_it(tmp_path, caplog):
    path = _campaign(tmp_path)
    before = _snapshot(path)
    victim = dataset.tests_dir(path) / "S01.1.h5"
    victim.write_bytes(victim.read_bytes()[:3000])
    truncated_sha = _sha(victim)

    with caplog.at_level(logging.WARNING, logger="dataset"):
        tests = dataset.list_tests(path)
        assert tests["test_id"].tolist() == ["S02.1", "S03.1"]
        assert dataset.load_test(path, "S02.1").photo is not None  # the others load, arrays and all
        assert dataset.load_test(path, "S03").sample_id == "S03"
        assert dataset.load(path)["sample_id"].tolist() == ["S01", "S02", "S03"]  # the index's record
        assert dataset.load_metadata(path)["material"] == "tpu-a"
    assert any("S01.1.h5 is damaged" in r.getMessage() for r in caplog.records)
    with pytest.raises(dataset.DamagedFileError, match=r"^S01\.1\.h5: cannot be read") as info:
        dataset.load_test(path, "S01.1")
    assert info.value.file == "S01.1.h5" and str(path) not in str(info.value)
    assert [name for name, _ in dataset.damaged_files(path)] == ["S01.1.h5"]
    assert dataset.scan_report(path).damaged[0][0] == "S01.1.h5"

    r = _run("dataset", "show", path)
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "warning: test file S01.1.h5 is damaged" in r.output
    r = _run("dataset", "check", path)
    assert r.exit_code == 1
    assert "problem: S01.1.h5: cannot be read" in r.output
    assert "sample S01: its only test file S01.1.h5 is damaged" in r.output
    assert "S01" not in r.output.split("not tested yet")[1]  # damaged, not "not tested yet"

    r = _run("dataset", "check", path, "--repair")
    assert "repaired: moved S01.1.h5" in r.output and r.exit_code == 0, r.output
    assert "not tested yet (S01, S04)" in r.output  # pending again
    _assert_quarantined(path, "S01.1.h5", truncated_sha)
    _assert_others_unchanged(before, _snapshot(path), "S01")


def test_a_writer_resuming_a_campaign_with_a_truncated_file_quarantines_it_and_retests_under_a_new_id(tmp_path):
    path = _campaign(tmp_path)
    victim = dataset.tests_dir(path) / "S01.1.h5"
    victim.write_bytes(victim.read_bytes()[:3000])
    with dataset.CampaignWriter.open(path) as w:
        assert [q[0] for q in w.quarantined] == ["S01.1.h5"]
        assert w.next_attempt("S01") == 2
        w.add_test(make_entry("S01", 2, seed=9))
    report = dataset.check(path)
    assert report.ok, report.problems
    assert "sample S01: attempts" not in " ".join(report.warnings)  # attempt 1 is in quarantine, not a gap


# ---- a truncated campaign.json -------------------------------------------------------------------------

def test_a_truncated_campaign_json_falls_back_to_the_index_copy_and_repair_restores_it(tmp_path, caplog):
    path = _campaign(tmp_path)
    meta_path = dataset.tests_dir(path) / "campaign.json"
    good = json.loads(meta_path.read_text())
    meta_path.write_text(meta_path.read_text()[:40])
    truncated = meta_path.read_bytes()
    before = _snapshot(path)

    with caplog.at_level(logging.WARNING, logger="dataset"):
        meta = dataset.load_metadata(path)
    assert meta["material"] == "tpu-a" and meta["plan"] == good["plan"]
    assert any("campaign.json is damaged" in r.getMessage() and "copy" in r.getMessage() for r in caplog.records)

    r = _run("dataset", "show", path)
    assert r.exit_code == 1 and "Traceback" not in r.output and "JSONDecodeError" in r.output
    assert "warning:" in r.output and "campaign.json is damaged" in r.output and "S03" in r.output
    r = _run("dataset", "check", path)
    assert r.exit_code == 1 and "campaign.json is damaged" in r.output and "--repair` restores it" in r.output

    r = _run("dataset", "check", path, "--repair")
    assert r.exit_code == 0, r.output
    assert "restored campaign.json" in r.output
    restored = json.loads(meta_path.read_text())
    assert {k: restored[k] for k in good} == good
    moved = dataset.tests_dir(path) / "quarantine" / "campaign.json"
    assert moved.read_bytes() == truncated
    files_after, rows_after = _snapshot(path)
    assert files_after == before[0]
    for sid, row in before[1].items():
        _same_row(rows_after[sid], row)


def test_a_missing_campaign_json_is_read_from_the_index_and_repair_restores_it(tmp_path, caplog):
    path = _campaign(tmp_path)
    meta_path = dataset.tests_dir(path) / "campaign.json"
    good = json.loads(meta_path.read_text())
    meta_path.unlink()
    with caplog.at_level(logging.WARNING, logger="dataset"):
        assert dataset.load_metadata(path)["plan"] == good["plan"]
    assert any("campaign.json is missing" in r.getMessage() for r in caplog.records)
    r = _run("dataset", "check", path, "--repair")
    assert r.exit_code == 0, r.output
    assert "restored campaign.json" in r.output and "is missing" in r.output
    restored = json.loads(meta_path.read_text())
    assert {k: restored[k] for k in good} == good
    # a campaign run on it resumes rather than refusing "already exists" or starting anew
    from bendlab.campaign import open_campaign
    from dataset import PlannedSample

    meta_path.unlink()
    plan = [PlannedSample(sid, "tpu-a", 10.0, 2.0, 100.0) for sid in good["plan"]]
    with open_campaign(path, plan, simulated=True) as w:
        assert len(w.entries()) == 3
    assert json.loads(meta_path.read_text())["plan"] == good["plan"]


def test_a_foreign_file_at_the_campaign_path_is_not_taken_for_a_campaign(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    before = path.read_bytes()
    with pytest.raises(dataset.CampaignError, match="exists and is not a bendlab campaign"):
        dataset.CampaignWriter.create(path, material="tpu-a")
    assert path.read_bytes() == before and not dataset.tests_dir(path).exists()


def test_a_truncated_campaign_json_without_an_index_is_a_clear_error(tmp_path):
    path = _campaign(tmp_path)
    meta_path = dataset.tests_dir(path) / "campaign.json"
    meta_path.write_text(meta_path.read_text()[:40])
    path.unlink()
    with pytest.raises(dataset.CampaignError, match="campaign.json is damaged .* holds no readable copy"):
        dataset.load_metadata(path)
    for args in (("dataset", "show", path), ("dataset", "check", path), ("dataset", "check", path, "--repair")):
        r = _run(*args)
        assert r.exit_code in (1, 2) and "holds no readable copy" in r.output and "Traceback" not in r.output, args


# ---- --repair reads only what it needs ---------------------------------------------------------------------

def test_repair_does_not_decode_photos_of_indexed_files(tmp_path, monkeypatch):
    path = _campaign(tmp_path)
    decoded = []
    real = h5py.Dataset.__getitem__

    def spy(self, key):
        if self.name.endswith("/photo/data"):
            decoded.append(self.file.filename)
        return real(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    dataset.repair(path)
    assert decoded == []
    dataset.load_test(path, "S01.1", arrays=False)
    assert decoded == []


# ---- a reader beside a running writer ------------------------------------------------------------------

def test_a_reader_beside_a_writer_says_the_campaign_is_being_written(tmp_path, caplog):
    path = _campaign(tmp_path)
    folder = dataset.tests_dir(path)
    assert not dataset.writer_active(folder)
    with dataset.CampaignWriter.open(path):
        assert dataset.writer_active(folder)
        # what a reader sees between the writer's rename of a test and its re-index
        dataset.write_test(folder / "S04.1.h5", make_entry("S04", seed=4))
        with caplog.at_level(logging.WARNING, logger="dataset"):
            assert dataset.load(path)["sample_id"].tolist() == ["S01", "S02", "S03", "S04"]
        messages = " ".join(r.getMessage() for r in caplog.records)
        assert "being written" in messages and "--repair" not in messages
        r = _run("dataset", "check", path)
        assert r.exit_code == 0, r.output
        assert "being written" in r.output and "--repair" not in r.output
    assert not dataset.writer_active(folder)
    r = _run("dataset", "check", path)
    assert "behind its folder" in r.output and "--repair" in r.output


def test_the_lock_probe_creates_no_lock_file(tmp_path):
    path = _campaign(tmp_path)
    lock = dataset.tests_dir(path) / ".lock"
    lock.unlink()
    assert not dataset.writer_active(dataset.tests_dir(path))
    assert not lock.exists()


# ---- what is written: checksums on every array, hashes in the index ----------------------------------------

def test_every_array_carries_a_checksum_and_the_index_records_each_files_hash(tmp_path):
    path = _campaign(tmp_path)
    folder = dataset.tests_dir(path)
    unprotected = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and obj.shape != () and not obj.fletcher32:
            unprotected.append(name)

    for p in [path, *folder.glob("*.h5")]:
        with h5py.File(p, "r") as f:
            f.visititems(visit)
    assert unprotected == []
    stamps = index_stamps(path)
    assert stamps == {p.name: (_sha(p), os.stat(p).st_size) for p in folder.glob("*.h5")}
    with h5py.File(path, "r") as f:
        assert f["entry/attempts/size_bytes"].attrs["units"] == "bytes"
        assert np.all(f["entry/samples/force_n"][()] > 0)
