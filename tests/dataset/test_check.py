import h5py

import dataset
from dataset import CampaignWriter
from tests.dataset.synth import make_entry


def _campaign(tmp_path, n=3):
    path = tmp_path / "c.h5"
    with CampaignWriter.create(path, material="tpu-a", simulated=True, plan=[f"S0{i}" for i in range(1, n + 2)]) as w:
        for i in range(1, n + 1):
            w.add_test(make_entry(f"S0{i}", seed=i))
    return path


def test_a_good_campaign_passes_and_says_what_is_left(tmp_path):
    report = dataset.check(_campaign(tmp_path))
    assert report.ok and report.n_tests == 3 and report.n_ok == 3 and report.n_planned == 4
    assert report.warnings == ("1 of 4 planned samples not tested yet (S04)",)


def test_a_truncated_test_file_is_a_problem(tmp_path):
    path = _campaign(tmp_path)
    f = dataset.tests_dir(path) / "S02.1.h5"
    f.write_bytes(f.read_bytes()[:2000])
    report = dataset.check(path)
    assert not report.ok
    assert any(p.startswith("S02.1.h5: cannot be read") for p in report.problems), report.problems


def test_a_damaged_index_is_a_problem_that_repair_fixes(tmp_path):
    path = _campaign(tmp_path)
    path.write_bytes(b"garbage")
    report = dataset.check(path)
    assert not report.ok and "does not open" in report.problems[0]
    assert dataset.load(path)["sample_id"].tolist() == ["S01", "S02", "S03"]  # readers fall back to the folder
    dataset.repair(path)
    assert dataset.check(path).ok


def test_missing_units_and_duplicate_ok_tests_are_problems(tmp_path):
    path = _campaign(tmp_path)
    folder = dataset.tests_dir(path)
    dataset.write_test(folder / "S01.2.h5", make_entry("S01", 2))
    # written outside a writer, so not yet indexed: repair indexes it (editing an indexed file would be
    # damage, its sha256 no longer the one recorded: see tests/integrity)
    dataset.write_test(folder / "S04.1.h5", make_entry("S04"))
    with h5py.File(folder / "S04.1.h5", "a") as f:
        del f["entry/results/force_n"].attrs["units"]
    dataset.repair(path)
    problems = dataset.check(path).problems
    assert "sample S01: 2 ok tests (duplicates)" in problems
    assert any("S04.1.h5: no units" in p and "results/force_n" in p for p in problems), problems


def test_not_a_campaign(tmp_path):
    report = dataset.check(tmp_path / "nothing.h5")
    assert not report.ok and "not a campaign" in report.problems[0]
