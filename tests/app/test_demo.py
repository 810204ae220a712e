"""The demo on a small campaign (3 x 3 tubes): every stage runs and the report folder is complete."""

import json

from bendlab.demo import run_demo


def test_small_demo_writes_the_report(tmp_path):
    out = tmp_path / "demo"
    res = run_demo(out, seed=2, grid=224, quiet=True, n_random=0, grid_plan=(3, 3),
                   overrides=("sim.time_scale=20",))
    assert res["campaign"]["n_ok"] >= 8
    assert {t["method"] for t in res["tubes"]} == {"paper", "load-aware"} and len(res["tubes"]) == 6
    for t in res["tubes"]:
        folder = out / "tubes" / t["tube"]
        assert (folder / "design.json").exists() and (folder / "tube.stl").exists()
        assert t["max_deviation_pct"] is not None, t["problems"]
        if t["method"] == "load-aware":
            assert t["pass"] and t["max_deviation_pct"] < 1.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model"]["method"]
    readme = (out / "README.md").read_text()
    assert "| taper-load-aware | load-aware |" in readme
