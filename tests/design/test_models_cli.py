import json

import pytest
from typer.testing import CliRunner

from bendlab.cli import app
from tests.design.models_fixtures import simulated, write_import_csv

runner = CliRunner()


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    root = tmp_path_factory.mktemp("models_cli")
    bench = root / "bench.csv"
    write_import_csv(bench, seed=21)
    export = root / "sim-export.csv"  # the dataset export format, with the simulator's sim_* columns
    simulated(seed=22, n_grid=9, n_random=5, n_aborted=1).frame.to_csv(export, index=False)
    return root, bench, export


def _run(*args):
    result = runner.invoke(app, [str(a) for a in args])
    return result


def test_train_then_thickness(campaigns):
    root, bench, _ = campaigns
    model = root / "bench.model.json"
    report = root / "report"
    r = _run("train", bench, "--out", model, "--method", "elastica", "--report", report, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["method"] == "elastica" and out["n_samples"] == 45
    assert out["cv"]["truth"] == "measured"  # bench data: no true material known
    assert {p.name for p in report.iterdir()} == {"thickness_vs_metric.png", "predicted_vs_measured.png",
                                                  "comparison.csv"}
    assert (report / "thickness_vs_metric.png").stat().st_size > 10_000

    r = _run("thickness", "--model", model, "--diameter", 10, "--metric", 0.004, "--json")
    assert r.exit_code == 0, r.output
    t = json.loads(r.stdout)
    lo, hi = t["bounds_mm"]
    assert lo <= t["thickness_mm"] <= hi and t["warnings"] == []

    r = _run("thickness", "--model", model, "--diameter", 25, "--metric", 0.004, "--json")
    assert r.exit_code == 0
    assert "extrapolates" in r.stderr
    t = json.loads(r.stdout)
    assert t["bounds_mm"][0] <= t["thickness_mm"] <= t["bounds_mm"][1]

    r = _run("thickness", "--model", model, "--diameter", 0.5, "--metric", 0.004)
    assert r.exit_code == 2 and "no wall" in r.stderr

    r = _run("thickness", "--model", model, "--diameter", 10, "--metric", 0.004)
    assert r.exit_code == 0 and "mm" in r.stdout


def test_train_on_an_imported_campaign_file(campaigns):
    import dataset

    root, bench, _ = campaigns
    h5 = root / "imported" / "bench.h5"
    dataset.import_csv(bench, material="tpu-bench", out=h5)
    model = root / "imported.model.json"
    r = _run("train", h5, "--out", model, "--method", "elastica", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(model.read_text())
    assert doc["provenance"]["campaign"]["path"] == str(h5)
    assert len(doc["provenance"]["campaign"]["sha256"]) == 64
    assert doc["provenance"]["campaign"]["material"] == "tpu-bench"


def test_thickness_refuses_a_corrupted_model(campaigns):
    root, _, _ = campaigns
    bad = root / "bad.model.json"
    bad.write_text('{"schema": "bendlab.thickness-model", "schema_')
    r = _run("thickness", "--model", bad, "--diameter", 10, "--metric", 0.004)
    assert r.exit_code == 2 and "corrupted" in r.stderr


def test_models_compare_includes_the_paper_esn(campaigns):
    _, _, export = campaigns
    r = _run("models", "compare", export, "--methods", "elastica,paper-esn", "--json")
    assert r.exit_code == 0, r.output
    results = {x["method"]: x for x in json.loads(r.stdout)["results"]}
    assert set(results) == {"elastica", "paper-esn"}
    for x in results.values():
        assert x["truth"] == "oracle" and x["n_samples"] == 14
        assert x["loo_achieved_rms_pct"] is not None and x["holdout_achieved_rms_pct"] is not None
    assert results["elastica"]["loo_achieved_rms_pct"] < results["paper-esn"]["loo_achieved_rms_pct"]
    r = _run("models", "compare", export, "--methods", "elastica,euler-bernoulli")
    assert r.exit_code == 0, r.output
    assert "euler-bernoulli" in r.stdout and "noise floor" in r.stdout


def test_cli_errors_are_clear(campaigns, tmp_path):
    root, bench, _ = campaigns
    r = _run("train", root / "nope.h5", "--out", tmp_path / "m.json")
    assert r.exit_code == 2 and "no campaign file" in r.stderr
    r = _run("train", bench, "--out", tmp_path / "m.json", "--method", "magic")
    assert r.exit_code == 2 and "unknown method" in r.stderr
    r = _run("models", "compare", bench, "--methods", "elastica,magic")
    assert r.exit_code == 2 and "magic" in r.stderr
    junk = tmp_path / "junk.csv"
    junk.write_text("a,b\n1,2\n")
    r = _run("train", junk, "--out", tmp_path / "m.json")
    assert r.exit_code == 2 and "not a campaign CSV" in r.stderr
