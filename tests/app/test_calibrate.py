"""``bendlab calibrate`` on the simulated rig: a 5-tube plan (2 x 2 grid + 1 random), time-scaled.

Killed once (SIGINT in its own process after the first stored test) and resumed with the same command, without
a terminal (stdin from /dev/null: the failure policy is then retry, and the run says so); the resumed run ends
with every output, the campaign not redone; a third run skips every stage; a changed plan is refused.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

import dataset
from bendlab.calibrate import STAGES, sha256_file
from bendlab.cli import app
from design.models import load_model

ROOT = Path(__file__).resolve().parents[2]
FAST = ["--set", "sim.time_scale=20", "--set", "camera.kind=sim"]
OUTPUTS = ("plan.csv", "campaign.h5", "model.json", "comparison.json", "comparison.csv", "report/report.html",
           "calibration.json")


def _args(out, *extra, grid="2x2"):
    return ["calibrate", "--material", "tpu-b", "--rig", "configs/rig-sim.toml", "--out", str(out), "--grid", grid,
            "--random", "1", "--json", *FAST, *extra]


def _last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def test_calibrate_killed_resumed_skipped_and_a_changed_plan_refused(tmp_path):
    out = tmp_path / "tpu-b"
    cmd = [sys.executable, "-c", "from bendlab.cli import main; main()", *_args(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = dataset.tests_dir(out / "campaign.h5") / "S01.1.h5"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # into the next test
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr
    assert "on failure: retry (the default when stdin is not a terminal)" in stderr
    assert "run the same command to resume" in stderr
    stopped = _last_json(stdout)
    assert stopped["status"] == "stopped" and stopped["on_failure"] == "retry"
    assert stopped["last_run"]["stages"]["campaign"] == "stopped"
    assert stopped["last_run"]["stages"]["model"] == "not reached" and not (out / "model.json").exists()
    before = {p.name: sha256_file(p) for p in dataset.tests_dir(out / "campaign.h5").glob("S*.h5")}
    assert "S01.1.h5" in before and dataset.check(out / "campaign.h5").ok

    proc = subprocess.run(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    done = _last_json(proc.stdout)
    assert done["status"] == "done" and done["on_failure"] == "retry", done
    assert done["last_run"]["stages"] == {"plan": "skipped", "campaign": "ran", "check": "ran", "model": "ran",
                                          "comparison": "ran", "report": "ran"}
    assert "campaign: resuming" in proc.stderr and "plan: skipped" in proc.stderr
    for name in OUTPUTS:
        assert (out / name).is_file(), name
    # the campaign was resumed, not redone: every test stored before the stop is still there, unchanged, and
    # each sample has one ok test (S01's is its first and only one)
    tests = dataset.list_tests(out / "campaign.h5")
    after = {p.name: sha256_file(p) for p in dataset.tests_dir(out / "campaign.h5").glob("S*.h5")}
    assert all(after.get(name) == digest for name, digest in before.items())
    assert (tests.groupby("sample_id")["status"].apply(lambda s: (s == "ok").sum()) == 1).all()
    assert len(tests.groupby("sample_id")) == 5 and tests[tests["sample_id"] == "S01"]["test_id"].tolist() == ["S01.1"]
    assert len(tests) == done["summary"]["n_tests"] and done["summary"]["n_ok"] == 5
    assert done["stages"]["campaign"]["run"]["n_tests_run"] == len(after) - len(before)
    # the model was trained on this campaign file, and the report is the HTML report of it
    model = load_model(out / "model.json")
    assert model.provenance["campaign"]["sha256"] == sha256_file(out / "campaign.h5")
    assert model.method == done["summary"]["model_method"] == json.loads((out / "comparison.json").read_text())["picked"]
    html = (out / "report" / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and "tpu-b" in html
    record = json.loads((out / "calibration.json").read_text())
    assert record["status"] == "done" and record["versions"]["bendlab"].startswith("bendlab ")
    # the bench page's live file of the campaign stage (the resumed run's): started, traces, the end
    kinds = [json.loads(line)["type"] for line in (out / "campaign.live.jsonl").read_text().splitlines()]
    assert kinds[0] == "started" and "points" in kinds and kinds[-1] == "ended", kinds[:3] + kinds[-3:]
    assert all(record["stages"][s]["status"] == "done" for s in STAGES)

    # a third run, in-process: every stage skipped, nothing written but the record
    stamps = {name: (out / name).stat().st_mtime_ns for name in OUTPUTS if name != "calibration.json"}
    runner = CliRunner()
    r = runner.invoke(app, _args(out))
    assert r.exit_code == 0, r.output
    again = _last_json(r.stdout)
    assert again["last_run"]["stages"] == {s: "skipped" for s in STAGES}
    assert {name: (out / name).stat().st_mtime_ns for name in stamps} == stamps

    # a changed plan is refused, with the reason, and nothing is changed
    changed = tmp_path / "changed.csv"
    changed.write_text((out / "plan.csv").read_text().replace("S02,tpu-b,6,", "S02,tpu-b,7,"))
    r = runner.invoke(app, _args(out, "--plan", str(changed)))
    assert r.exit_code == 2, r.output
    assert "differs from" in r.output and "S02 is D 6" in r.output and "D 7" in r.output
    r = runner.invoke(app, _args(out, grid="3x3"))
    assert r.exit_code == 2 and "--grid 2x2 --random 1" in r.output, r.output
    assert json.loads((out / "calibration.json").read_text())["last_run"]["stages"] == {s: "skipped" for s in STAGES}
    # without a terminal, an explicit ask is still refused
    r = runner.invoke(app, _args(out, "--on-failure", "ask"))
    assert r.exit_code == 2 and "needs a terminal" in r.output
