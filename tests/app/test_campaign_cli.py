"""The dataset and campaign commands through the CLI (in-process, typer's runner)."""

import json

import pandas as pd
from typer.testing import CliRunner

import dataset
from bendlab.cli import app

runner = CliRunner()

BENCH = """sample_id,diameter_mm,thickness_mm,length_mm,free_length_mm,force_n,deflection_mm,phi_deg,note
B01,10,2,100,80,0.373,21.5,30.2,warped
B02,10,3,100,80,0.373,12.0,17.5,
"""


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_plan_writes_an_editable_csv_and_keeps_edits(tmp_path):
    out = tmp_path / "plan.csv"
    r = _run("campaign", "plan", "--material", "tpu-a", "--out", out, "--seed", 3)
    assert r.exit_code == 0, r.output
    assert "45 tubes" in r.output
    plan = dataset.read_plan_csv(out)
    assert len(plan) == 45 and plan[-1].notes == "random (seed 3)"
    r = _run("campaign", "plan", "--material", "tpu-a", "--out", out)
    assert r.exit_code == 2 and "--force" in r.output
    r = _run("campaign", "plan", "--material", "tpu-a", "--out", tmp_path / "p2.csv", "--grid", "3x4",
             "--random", 0, "--json")
    assert r.exit_code == 0 and len(json.loads(r.output)["samples"]) == 12


def test_import_show_check_export(tmp_path):
    src = tmp_path / "bench.csv"
    src.write_text(BENCH)
    camp = tmp_path / "manual.h5"
    r = _run("dataset", "import", src, "--material", "tpu-a", "--out", camp)
    assert r.exit_code == 0, r.output
    r = _run("dataset", "show", camp)
    assert r.exit_code == 0 and "B01" in r.output and "B02" in r.output
    shown = json.loads(_run("dataset", "show", camp, "--json").output)
    assert [s["sample_id"] for s in shown["samples"]] == ["B01", "B02"]
    r = _run("dataset", "check", camp)
    assert r.exit_code == 0 and "ok (2 tests" in r.output
    out = tmp_path / "s.csv"
    assert _run("dataset", "export", camp, "--format", "csv", "--out", out).exit_code == 0
    assert pd.read_csv(out)["sample_id"].tolist() == ["B01", "B02"]
    assert _run("dataset", "export", camp, "--format", "parquet", "--out", tmp_path / "s.parquet").exit_code == 0
    assert _run("dataset", "export", camp, "--format", "xlsx", "--out", tmp_path / "s.x").exit_code == 2
    # damage a test file: check finds it and exits 1
    f = dataset.tests_dir(camp) / "B02.1.h5"
    f.write_bytes(f.read_bytes()[:1000])
    r = _run("dataset", "check", camp, "--json")
    assert r.exit_code == 1 and any("B02.1.h5" in p for p in json.loads(r.output)["problems"])


def test_import_reports_every_bad_line(tmp_path):
    src = tmp_path / "bench.csv"
    src.write_text(BENCH + "B03,10,6,100,80,0.373,12,17,\nB04,ten,2,100,80,0.373,12,17,\n")
    r = _run("dataset", "import", src, "--material", "tpu-a", "--out", tmp_path / "x.h5")
    assert r.exit_code == 2
    assert "line 4, column 'thickness_mm'" in r.output and "line 5, column 'diameter_mm': 'ten' is not a number" in r.output


def test_missing_campaign_is_bad_input(tmp_path):
    r = _run("dataset", "show", tmp_path / "none.h5")
    assert r.exit_code == 2 and r.output.count("none.h5") == 1 and "no such campaign" in r.output


def test_run_refuses_what_it_cannot_do(tmp_path):
    plan = tmp_path / "plan.csv"
    _run("campaign", "plan", "--material", "tpu-a", "--out", plan)
    r = _run("campaign", "run", plan, "--rig", "configs/rig-sim.toml", "--out", tmp_path / "c.h5",
             "--on-failure", "ask")
    assert r.exit_code == 2 and "needs a terminal" in r.output  # the runner has no tty: ask is impossible
    assert not (tmp_path / "c.h5").exists()
    r = _run("campaign", "run", plan, "--rig", tmp_path / "none.toml", "--out", tmp_path / "c.h5",
             "--on-failure", "skip")
    assert r.exit_code == 2 and "none.toml" in r.output
    r = _run("campaign", "run", plan, "--rig", "configs/rig-sim.toml", "--out", tmp_path / "c.h5",
             "--on-failure", "never")
    assert r.exit_code == 2 and "retry, skip or ask" in r.output
    plan.write_text(plan.read_text().replace("S03,tpu-a,6,1.5", "S03,tpu-a,6,3.5"))
    r = _run("campaign", "run", plan, "--rig", "configs/rig-sim.toml", "--out", tmp_path / "c.h5",
             "--on-failure", "skip")
    assert r.exit_code == 2 and "line 4, column 'thickness_mm'" in r.output


def test_run_without_a_terminal_retries_and_says_so(tmp_path):
    """No --on-failure and no terminal (the runner's stdin is not one): the campaign runs with retry, and the
    log line and the JSON summary say which policy and why."""
    plan = tmp_path / "plan.csv"
    assert _run("campaign", "plan", "--material", "m", "--out", plan, "--grid", "1x1", "--random", 0).exit_code == 0
    r = _run("campaign", "run", plan, "--rig", "configs/rig-sim.toml", "--out", tmp_path / "c.h5", "--json",
             "--set", "sim.time_scale=20", "--set", "camera.kind=sim")
    assert r.exit_code == 0, r.output
    assert "on failure: retry (the default when stdin is not a terminal)" in r.stderr
    summary = json.loads(r.stdout)
    assert summary["on_failure"] == "retry" and summary["on_failure_reason"].startswith("the default")
    assert summary["n_ok"] == 1


def test_serve_refuses_an_exposed_bind_without_a_token(tmp_path):
    r = runner.invoke(app, ["serve", "--data", str(tmp_path), "--host", "0.0.0.0"], env={"BENDLAB_TOKEN": ""})
    assert r.exit_code == 2 and "without a token" in r.output
    r = runner.invoke(app, ["serve", "--data", str(tmp_path / "none")])
    assert r.exit_code == 2 and "does not exist" in r.output


def test_a_camera_that_cannot_work_is_bad_input_not_a_traceback(tmp_path):
    plan = tmp_path / "plan.csv"
    assert _run("campaign", "plan", "--material", "m", "--out", plan, "--grid", "1x1", "--random", 0).exit_code == 0
    r = _run("campaign", "run", plan, "--rig", "configs/rig-sim.toml", "--out", tmp_path / "c.h5",
             "--on-failure", "skip", "--set", "camera.kind='file'", "--set", "camera.path='no-such-photo.png'")
    assert r.exit_code == 2, r.output
    assert "key 'camera'" in r.output and "no such image file" in r.output
    r = _run("bend", "--rig", "configs/rig-sim.toml", "--diameter", 10, "--thickness", 2,
             "--set", "camera.kind='file'", "--set", "camera.path='no-such-photo.png'")
    assert r.exit_code == 2 and "key 'camera'" in r.output
