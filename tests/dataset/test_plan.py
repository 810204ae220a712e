import numpy as np
import pytest

from dataset import CsvError, make_plan, read_plan_csv, write_plan_csv
from dataset.plan import grid_points, max_thickness_mm


def test_paper_plan_is_45_feasible_distinct_tubes():
    plan = make_plan(material="tpu-a", seed=1)
    assert len(plan) == 45 and len({p.sample_id for p in plan}) == 45
    pts = np.array([(p.diameter_mm, p.thickness_mm) for p in plan])
    assert len({tuple(p) for p in pts}) == 45
    assert pts[:, 0].min() >= 6 and pts[:, 0].max() <= 14 and pts[:, 1].min() >= 1 and pts[:, 1].max() <= 6
    assert np.all(pts[:, 0] - 2 * pts[:, 1] >= 2.0 - 1e-9)  # every tube keeps a 2 mm bore
    assert all(p.length_mm == 100 and p.material == "tpu-a" for p in plan)


def test_grid_spans_each_diameter_from_thinnest_to_thickest_wall():
    g = grid_points(min_bore_mm=2.0)
    assert len(g) == 25
    for d in np.unique(g[:, 0]):
        t = g[g[:, 0] == d, 1]
        assert len(t) == 5 and t.min() == 1.0
        assert t.max() == pytest.approx(float(max_thickness_mm(d, t_hi_mm=6.0, min_bore_mm=2.0)), abs=0.01)
        assert np.allclose(np.diff(t), np.diff(t)[0], atol=0.011)  # evenly spaced within the column
    assert np.unique(g[:, 0]).tolist() == [6.0, 8.0, 10.0, 12.0, 14.0]


def test_random_part_is_seeded_and_covers_the_region_by_area():
    a = make_plan(material="m", seed=7)[25:]
    b = make_plan(material="m", seed=7)[25:]
    c = make_plan(material="m", seed=8)[25:]
    assert a == b and a != c
    pts = np.array([(p.diameter_mm, p.thickness_mm) for p in make_plan(material="m", seed=3, n_random=400)[25:]])
    # the feasible region's area above D = 10 mm is 3x what lies below it (trapezoid); uniform by area
    frac = np.mean(pts[:, 0] > 10)
    assert 0.65 < frac < 0.85


def test_csv_round_trip_and_per_line_errors(tmp_path):
    plan = make_plan(material="tpu-a", seed=1)
    path = tmp_path / "plan.csv"
    write_plan_csv(path, plan)
    assert read_plan_csv(path) == plan
    lines = path.read_text().splitlines()
    lines[3] = "S03,tpu-a,6,3.5,100,too thick"         # line 4: no bore left
    lines[5] = "S05,tpu-a,1.2 cm,2,100,"               # line 6: wrong unit
    lines[7] = lines[2]                                # line 8: duplicate of line 3's id
    lines.insert(9, "")                                # a blank line is fine
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CsvError) as info:
        read_plan_csv(path)
    text = str(info.value)
    assert [e.line for e in info.value.errors] == [4, 6, 8]
    assert "line 4, column 'thickness_mm': a 3.5 mm wall leaves a bore of -1 mm" in text
    assert "line 6, column 'diameter_mm': '1.2 cm' is in cm" in text
    assert "line 8, column 'sample_id': duplicate of line 3" in text


def test_plan_needs_its_columns(tmp_path):
    path = tmp_path / "plan.csv"
    path.write_text("sample_id,D,t\nS01,6,1\n")
    with pytest.raises(CsvError, match="line 1, column 'material': missing column"):
        read_plan_csv(path)
