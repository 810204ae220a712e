import pandas as pd
import pytest

import dataset
from dataset import CampaignWriter, CsvError
from tests.dataset.synth import make_entry


@pytest.fixture
def campaign(tmp_path):
    path = tmp_path / "rig.h5"
    entries = [make_entry("S01", seed=1), make_entry("S02", thickness_mm=3.0, seed=2),
               make_entry("S03", status="aborted", reason="force ceiling reached: 5 N")]
    with CampaignWriter.create(path, material="tpu-a", simulated=True, plan=["S01", "S02", "S03"]) as w:
        for e in entries:
            w.add_test(e)
    return path


def test_export_csv_then_import_gives_the_same_table(campaign, tmp_path):
    out = tmp_path / "samples.csv"
    exported = dataset.export_samples(campaign, out, fmt="csv")
    assert dataset.import_csv(out, material="tpu-a", out=tmp_path / "back.h5") == 3
    back = dataset.load(tmp_path / "back.h5")
    cols = [c for c in exported.columns if c != "photo_ref"]  # the photo stays in the rig campaign
    pd.testing.assert_frame_equal(back[cols], exported[cols])
    assert (back["photo_ref"] == "").all()
    assert dataset.check(tmp_path / "back.h5").ok


def test_export_parquet_carries_metadata(campaign, tmp_path):
    out = tmp_path / "samples.parquet"
    exported = dataset.export_samples(campaign, out, fmt="parquet")
    back = pd.read_parquet(out)
    pd.testing.assert_frame_equal(back, exported, check_dtype=False)
    assert "tpu-a" in back.attrs["bendlab_metadata"]


BENCH = """sample_id,diameter_mm,thickness_mm,length_mm,free_length_mm,force_n,deflection_mm,phi_deg,printer_note
B01,10,2,100,80,0.373,21.5,30.2,first print
B02,10,3,100,80,0.373,12.0,17.5,
"""


def test_import_bench_measurements(tmp_path):
    src = tmp_path / "bench.csv"
    src.write_text(BENCH)
    dataset.import_csv(src, material="pla-x", out=tmp_path / "manual.h5", operator="ana")
    df = dataset.load(tmp_path / "manual.h5")
    assert df["arc_length_mm"].tolist() == [80.0, 80.0]  # free length when arc_length_mm is absent
    assert df["phi_rad"].iloc[0] == pytest.approx(0.527089, rel=1e-5)
    assert df["metric_per_mm"].iloc[0] == pytest.approx(0.527089 / 80, rel=1e-5)
    assert "sim_modulus_mpa" not in df.columns
    assert dataset.load_test(tmp_path / "manual.h5", "B01").notes == {"printer_note": "first print"}
    meta = dataset.load_metadata(tmp_path / "manual.h5")
    assert meta["simulated"] is False and meta["material"] == "pla-x" and meta["operator"] == "ana"


def test_bad_rows_are_reported_by_line_and_nothing_is_written(tmp_path):
    src = tmp_path / "bad.csv"
    src.write_text(BENCH + "B03,10,5.5,100,80,0.373,12,17,\n"       # line 4: no bore
                           "B04,10,2,100,120,0.373,12,17,\n"        # line 5: free length > length
                           "B05,10,2,100,80,-1,12,17,\n"            # line 6: negative force
                           "B06,10,2,100,80,0.373,12,200,\n"        # line 7: angle out of range
                           "B07,10,2,100,80,0.373,12 cm,17,\n"      # line 8: wrong unit
                           "B02,10,2,100,80,0.373,12,17,\n"         # line 9: duplicate id
                           "B09,10,2,100,80,0.373,,17,\n")          # line 10: missing deflection
    with pytest.raises(CsvError) as info:
        dataset.import_csv(src, material="m", out=tmp_path / "x.h5")
    by_line = {e.line: (e.column, e.message) for e in info.value.errors}
    assert sorted(by_line) == [4, 5, 6, 7, 8, 9, 10]
    assert by_line[4][0] == "thickness_mm" and "no bore" in by_line[4][1]
    assert by_line[5][0] == "free_length_mm"
    assert by_line[6] == ("force_n", "-1 N is out of range (0, 1000] N")
    assert by_line[7][0] == "phi_deg"
    assert by_line[8] == ("deflection_mm", "'12 cm' is in cm, but column 'deflection_mm' is in mm: convert it to mm")
    assert by_line[9] == ("sample_id", "duplicate of line 3")
    assert by_line[10] == ("deflection_mm", "empty (a value is required)")
    assert not (tmp_path / "x.h5").exists()


def test_headers_without_units_are_refused(tmp_path):
    src = tmp_path / "bad.csv"
    src.write_text("sample_id,diameter_in,thickness_mm,length_mm,free_length_mm,force,deflection_mm,phi_deg\n")
    with pytest.raises(CsvError) as info:
        dataset.read_import_csv(src)
    text = str(info.value)
    assert "column 'diameter_in': unit missing or not mm: name the column 'diameter_mm'" in text
    assert "column 'force': unit missing or not N" in text
