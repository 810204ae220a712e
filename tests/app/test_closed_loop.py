"""The closed loop of the paper's Fig. 8 on the simulated rig: a small campaign, a trained model, designed
tubes hollowed and loaded into the simulator from their own cross-sections, photographed, verified."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

import dataset
import design.models
import mechanics
from bendlab.cli import app
from bendlab.closed_loop import demo_targets, hollow_design, save_target, tube_from_part
from design.tube import design_tube
from rig.config import load_rig_config
from rig.procedure import run_bend_test
from rig.launch import open_rig

RIG = "configs/rig-sim.toml"
SETS = ["sim.time_scale=20"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 3 x 3 campaign on the simulated rig (real transports, time-scaled) and the elastica model of it."""
    from bendlab.campaign import run_campaign

    root = tmp_path_factory.mktemp("closed-loop")
    plan = dataset.make_plan(material="tpu-test", seed=3, grid=(3, 3), n_random=0)
    cfg = load_rig_config(RIG, SETS)
    summary = run_campaign(plan, rig_config=cfg, out=root / "c.h5", on_failure="retry")
    assert summary.n_ok == len(plan)
    df, meta = dataset.load(root / "c.h5"), dataset.load_metadata(root / "c.h5")
    model = design.models.train(df, meta, method="elastica", seed=0, cross_validated=False)
    # the fitted modulus is the simulator's true effective modulus at the photo, within a few percent
    true_e = float(np.median(df["sim_effective_modulus_mpa"]))
    assert model.effective_modulus_mpa(10.0, 2.0) == pytest.approx(true_e, rel=0.03)
    model.save(root / "model.json")
    return root, model


def _bend_part(mesh, tag):
    part = tube_from_part(mesh, length_mm=100.0)
    with open_rig(load_rig_config(RIG, SETS)) as session:
        session.sim.load_specimen(part, sample_id=tag)
        rec = run_bend_test(session, part, capture=lambda s: s.camera.capture())
    assert rec.status == "ok", rec.reason
    return part, rec


def test_part_from_mesh_reproduces_the_designed_wall(trained):
    _, model = trained
    pts = demo_targets(free_length_mm=model.free_length_mm, force_n=model.force_n,
                       modulus_mpa=float(model.effective_modulus_mpa(10.0, 2.0)))["taper"]
    des = design_tube(model, pts, diameter_mm=10.0, method="load-aware")
    mesh, report = hollow_design(des, grid=224)
    assert report["watertight"] and mesh.is_watertight
    part = tube_from_part(mesh, length_mm=100.0)
    free = part.free_part(des.clamp_mm)
    inner = (free.s_mm > 5) & (free.s_mm < 80)  # away from the closed end caps
    wall = mechanics.thickness_for_second_moment(free.outer_diameter_mm[inner], free.second_moment_mm4[inner])
    cell = 100.0 / 223
    assert np.max(np.abs(wall - des.thickness_along_part(free.s_mm[inner] + des.clamp_mm))) < cell


def test_designed_tube_bends_as_designed_on_the_simulated_rig(trained, tmp_path):
    import vision
    from bendlab.closed_loop import verify_design

    _, model = trained
    pts = demo_targets(free_length_mm=model.free_length_mm, force_n=model.force_n,
                       modulus_mpa=float(model.effective_modulus_mpa(10.0, 2.0)))["mid-hinge"]
    results = {}
    for method in ("paper", "load-aware"):
        des = design_tube(model, pts, diameter_mm=10.0, method=method)
        mesh, _ = hollow_design(des, grid=224)
        _, rec = _bend_part(mesh, f"hinge-{method}")
        meas = vision.measure_photo(rec.photo.image, mm_per_px=rec.photo.mm_per_px)
        results[method] = verify_design(des.to_json_dict(), meas, report=tmp_path / f"{method}.png")
    assert results["load-aware"].passed, results["load-aware"].problems
    assert results["load-aware"].max_deviation_pct < 1.0
    assert results["paper"].max_deviation_pct > 2 * results["load-aware"].max_deviation_pct
    assert (tmp_path / "load-aware.png").stat().st_size > 1000


def test_design_tube_and_verify_cli(trained, tmp_path):
    import vision

    root, model = trained
    runner = CliRunner()
    pts = demo_targets(free_length_mm=model.free_length_mm, force_n=model.force_n,
                       modulus_mpa=float(model.effective_modulus_mpa(10.0, 2.0)))["soft-tip"]
    save_target(tmp_path / "curve.json", pts)
    out = tmp_path / "tube"
    res = runner.invoke(app, ["design-tube", "--model", str(root / "model.json"), "--target",
                              str(tmp_path / "curve.json"), "--diameter", "10", "--out", str(out),
                              "--grid", "224", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["reachable"] and summary["predicted_max_deviation_pct"] < 0.5
    doc = json.loads((out / "design.json").read_text())
    assert {"target_curve_mm", "s_mm", "thickness_mm", "predicted_curve_mm", "load_case"} <= set(doc)
    mesh = trimesh.load(out / "tube.stl")
    assert mesh.is_watertight

    # a photo of the designed part passes ...
    _, rec = _bend_part(mesh, "soft-tip")
    vision.write_image(tmp_path / "part.png", rec.photo.image)
    res = runner.invoke(app, ["verify", str(tmp_path / "part.png"), "--design", str(out / "design.json"),
                              "--mm-per-px", str(rec.photo.mm_per_px), "--json",
                              "--report", str(tmp_path / "fig8.png"), "--campaign", str(root / "c.h5")])
    assert res.exit_code == 0, res.output
    v = json.loads(res.stdout.strip().splitlines()[-1])
    assert v["pass"] and v["max_deviation_pct"] < 1.5 and {"rms_deviation_pct"} <= set(v)
    assert (tmp_path / "fig8.png").exists()
    stored = dataset.load_verifications(root / "c.h5")
    assert stored[-1]["max_deviation_pct"] == pytest.approx(v["max_deviation_pct"])
    assert stored[-1]["measurement"]["phi_deg"] > 0
    assert dataset.check(root / "c.h5").ok

    # ... a photo of a different tube (8 mm uniform) is flagged, not passed
    other = mechanics.Tube.uniform(8.0, 1.5, 100.0)
    with open_rig(load_rig_config(RIG, SETS)) as session:
        session.sim.load_specimen(other, sample_id="other")
        rec2 = run_bend_test(session, other, capture=lambda s: s.camera.capture())
    vision.write_image(tmp_path / "other.png", rec2.photo.image)
    res = runner.invoke(app, ["verify", str(tmp_path / "other.png"), "--design", str(out / "design.json"),
                              "--mm-per-px", str(rec2.photo.mm_per_px), "--json"])
    assert res.exit_code == 1
    v = json.loads(res.stdout.strip().splitlines()[-1])
    assert not v["pass"] and any("different tube" in p for p in v["problems"])


def test_design_tube_reports_unreachable_targets(trained, tmp_path):
    root, model = trained
    s = np.linspace(0, model.free_length_mm, 60)
    k = np.deg2rad(85) / model.free_length_mm  # a tight circular arc: no printable wall gives it
    save_target(tmp_path / "arc.json", np.column_stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k]))
    res = CliRunner().invoke(app, ["design-tube", "--model", str(root / "model.json"), "--target",
                                   str(tmp_path / "arc.json"), "--diameter", "10", "--out", str(tmp_path / "t"),
                                   "--grid", "224"])
    assert res.exit_code == 0, res.output
    assert "unreachable" in res.output and "softer than the thinnest" in res.output
    doc = json.loads((tmp_path / "t" / "design.json").read_text())
    assert doc["reachable"] is False and doc["shortfalls"]


def test_bad_target_file_is_refused(trained, tmp_path):
    root, _ = trained
    (tmp_path / "bad.json").write_text("{\"points_mm\": [[0, 0], [1, 2]]}")
    res = CliRunner().invoke(app, ["design-tube", "--model", str(root / "model.json"), "--target",
                                   str(tmp_path / "bad.json"), "--diameter", "10", "--out", str(tmp_path / "t")])
    assert res.exit_code == 2 and "at least 4" in res.output


def test_design_and_verify_a_batch_on_a_pool(trained, tmp_path):
    """design-tube --targets / verify PHOTOS --designs: the batch forms, through a local pool of two processes."""
    import vision

    root, model = trained
    runner = CliRunner()
    curves = demo_targets(free_length_mm=model.free_length_mm, force_n=model.force_n,
                          modulus_mpa=float(model.effective_modulus_mpa(10.0, 2.0)))
    for name in ("taper", "soft-tip"):
        save_target(tmp_path / f"{name}.json", curves[name])
    (tmp_path / "targets.csv").write_text("name,target,diameter_mm,method\ntaper,taper.json,10,load-aware\n"
                                          "soft-tip,soft-tip.json,10,\nlost,missing.json,10,\n")
    tubes = tmp_path / "tubes"
    res = runner.invoke(app, ["design-tube", "--model", str(root / "model.json"), "--targets",
                              str(tmp_path / "targets.csv"), "--out-dir", str(tubes), "--grid", "224",
                              "--executor", "local:2"])
    assert res.exit_code == 1, res.output  # one row's curve is missing: reported, the others designed
    assert "FAILED lost" in res.output and "missing.json" in res.output and "3 jobs: 2 done, 1 failed" in res.output
    for name in ("taper", "soft-tip"):
        assert {p.name for p in (tubes / name).iterdir()} == {"design.json", "tube.stl", "thickness.png"}
    batch = json.loads((tubes / "batch.json").read_text())
    assert [j["state"] for j in batch["jobs"]] == ["failed", "done", "done"]

    photos = tmp_path / "photos"
    photos.mkdir()
    _, rec = _bend_part(trimesh.load(tubes / "taper" / "tube.stl"), "taper")  # one print, photographed once
    for stem in ("taper-1", "taper-2", "soft-tip"):  # the last is the taper's photo filed as the soft tip
        vision.write_image(photos / f"{stem}.png", rec.photo.image)
    vision.write_image(photos / "taper-blank.png", np.full_like(rec.photo.image, 200))  # no part in it
    vision.write_image(photos / "nameless.png", rec.photo.image)
    res = runner.invoke(app, ["verify", *(str(photos / n) for n in ("taper-1.png", "taper-2.png", "soft-tip.png",
                                                                  "taper-blank.png", "nameless.png")),
                              "--designs", str(tubes), "--mm-per-px", str(rec.photo.mm_per_px), "--json",
                              "--report", str(tmp_path / "figs"), "--executor", "local:2"])
    assert res.exit_code == 1, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    by_photo = {Path(p.get("photo") or p["name"]).name: p for p in out["photos"]}
    assert by_photo["taper-1.png"]["pass"] and by_photo["taper-2.png"]["pass"], out
    assert by_photo["taper-1.png"]["design"].endswith("taper/design.json")
    assert not by_photo["soft-tip.png"]["pass"] and by_photo["soft-tip.png"]["design"].endswith("soft-tip/design.json")
    assert by_photo["taper-blank.png"]["state"] == "failed" and by_photo["taper-blank.png"]["error"]
    assert by_photo["nameless.png"]["state"] == "failed" and "no design" in by_photo["nameless.png"]["error"]
    assert out["passed"] == 2 and (tmp_path / "figs" / "taper-1.png").is_file()
