"""Campaigns on other benches, on the simulated rig through its real servers: a styled camera, an empty-rig
photo and the camera's files named in the rig config, and a set-up fault that stops the campaign."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import dataset
from bendlab.campaign import run_campaign
from bendlab.cli import app
from confkit import ConfigError
from dataset import PlannedSample
from rig.config import load_rig_config
from vision.image import write_image

from tests.rig.conftest import CONFIGS

RIG = CONFIGS / "rig-sim.toml"
# a fast-relaxing material: the hold is at elastic equilibrium, so the photo does not depend on how long the
# controller took to settle (see tests/app/test_campaign_sim.py)
BASE = ["sim.time_scale=30", "sim.material.tau_s=0.05"]
runner = CliRunner()


def _plan(*specs):
    return [PlannedSample(f"S{i:02d}", "tpu-a", d, t, 100.0) for i, (d, t) in enumerate(specs, 1)]


def _failures(out):
    tests = dataset.list_tests(out)
    return tests[tests["status"] != "ok"][["test_id", "reason"]].to_dict("records")


def _m_errors(out, plan):
    """Measured M against the M of the photo's own ground truth, per sample (relative)."""
    errors = {}
    for s in plan:
        e = dataset.load_test(out, s.sample_id)
        t = e.sim["photo_truth"]
        errors[s.sample_id] = e.metric_per_mm / (t["phi_rad"] / t["arc_length_mm"]) - 1
    return errors


def _rig_copy(tmp_path, camera_lines: str):
    """configs/rig-sim.toml copied into tmp_path (profiles linked) with lines added to its [camera] table."""
    text = RIG.read_text()
    head = '[camera]                       # the simulated camera renders the simulator\'s physics state\nkind = "sim"\n'
    assert head in text
    (tmp_path / "profiles").symlink_to(CONFIGS / "profiles")
    path = tmp_path / "rig.toml"
    path.write_text(text.replace(head, head + camera_lines + "\n"))
    return path


def test_campaign_on_a_black_vise_bench(tmp_path):
    """The common anodized vise, its jaws darker than the tube they grip, in colour (issue 10)."""
    cfg = load_rig_config(RIG, [*BASE, 'camera.sim.style.name="black-vise"'])
    plan = _plan((6.0, 1.0), (10.0, 2.5), (14.0, 4.75))
    out = tmp_path / "c.h5"
    summary = run_campaign(plan, rig_config=cfg, out=out, on_failure="retry", operator="ci")
    assert summary.n_ok == 3 and not summary.stopped, (summary, _failures(out))
    assert dataset.load_test(out, "S01").photo.shape == (1000, 1500, 3)  # the colour photo, stored raw
    errors = _m_errors(out, plan)
    assert all(abs(e) < 0.01 for e in errors.values()), errors


def test_campaign_with_the_empty_rig_photo_from_the_config(tmp_path):
    """``[camera] background`` relative to the config file, loaded once and given to every measurement."""
    from rig.launch import open_rig

    styled = [*BASE, 'camera.sim.style.name="mm-grid"']
    with open_rig(load_rig_config(RIG, styled)) as session:  # the empty rig, as this rig's camera sees it
        write_image(tmp_path / "empty.png", session.camera.empty_photo())
    path = _rig_copy(tmp_path, 'background = "empty.png"')
    cfg = load_rig_config(path, styled)
    assert cfg.camera.background == str(tmp_path / "empty.png")
    plan = _plan((8.0, 1.5), (12.0, 3.0))
    out = tmp_path / "c.h5"
    summary = run_campaign(plan, rig_config=cfg, out=out, on_failure="retry", operator="ci")
    assert summary.n_ok == 2, (summary, _failures(out))
    errors = _m_errors(out, plan)
    assert all(abs(e) < 0.01 for e in errors.values()), errors


def test_campaign_refuses_missing_camera_files_before_anything_moves(tmp_path):
    path = _rig_copy(tmp_path, 'background = "empty.png"\ncalibration = "cal.json"')
    cfg = load_rig_config(path, BASE)
    assert cfg.camera.calibration == str(tmp_path / "cal.json")
    out = tmp_path / "c.h5"
    with pytest.raises(ConfigError, match=r"rig.toml: key 'camera.calibration': .*cal.json: no such calibration"):
        run_campaign(_plan((8.0, 1.5)), rig_config=cfg, out=out, on_failure="retry")
    assert not out.exists()
    plan = tmp_path / "plan.csv"
    dataset.write_plan_csv(plan, _plan((8.0, 1.5)))
    (tmp_path / "empty.png").write_bytes(b"not a png")
    res = runner.invoke(app, ["campaign", "run", str(plan), "--rig", str(RIG), "--out", str(out), "--on-failure",
                              "retry", "--set", f"camera.background='{tmp_path / 'empty.png'}'"])
    assert res.exit_code == 2, res.output
    assert "rig-sim.toml: key 'camera.background'" in res.stderr and "empty.png" in res.stderr
    assert "not a readable image" in res.stderr and not out.exists()


def test_an_empty_rig_photo_of_another_size_stops_the_campaign(tmp_path):
    write_image(tmp_path / "empty.png", np.full((500, 750), 195, np.uint8))
    cfg = load_rig_config(RIG, [*BASE, f"camera.background='{tmp_path / 'empty.png'}'"])
    out = tmp_path / "c.h5"
    summary = run_campaign(_plan((8.0, 1.5), (10.0, 2.0)), rig_config=cfg, out=out, on_failure="retry")
    assert summary.stopped and summary.n_tests_run == 1 and summary.n_pending == 2
    assert "camera.background is 750 x 500 px but the camera's photos are 1500 x 1000 px" in summary.stop_reason
    assert [f["test_id"] for f in _failures(out)] == ["S01.1"]


def test_inverted_force_polarity_stops_the_campaign_with_the_reason(tmp_path):
    """A set-up fault: every sample would abort the same way at contact, so the campaign stops at the first
    instead of retrying it and going on (CLI exit 1, the record's reason on stderr)."""
    plan = tmp_path / "plan.csv"
    dataset.write_plan_csv(plan, _plan((8.0, 1.5), (10.0, 2.0), (12.0, 3.0)))
    out = tmp_path / "c.h5"
    res = runner.invoke(app, ["campaign", "run", str(plan), "--rig", str(RIG), "--out", str(out), "--on-failure",
                              "retry", "--json", *[a for kv in BASE for a in ("--set", kv)],
                              "--set", "sim.load_cell.polarity=-1"])
    assert res.exit_code == 1, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["stopped"] and summary["n_tests_run"] == 1 and summary["n_pending"] == 3
    assert "stopped at S01.1: force fell instead of rising at contact" in res.stderr
    assert "force.profile.polarity = -1" in res.stderr and "resume" in res.stderr
    tests = dataset.list_tests(out)
    assert tests["test_id"].tolist() == ["S01.1"] and tests["status"].tolist() == ["aborted"]
    assert not tests["interrupted"].any()
