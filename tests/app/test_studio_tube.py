"""The studio's tube page API (/studio/api/tube/...): live designs from dragged control points, the files job
writing what `bendlab design-tube` writes, and readable refusals naming the field."""

import json
import time
import warnings

import numpy as np
import pytest
import trimesh
from fastapi import FastAPI
from typer.testing import CliRunner

from bendlab.closed_loop import save_target
from bendlab.service.studio.jobs import JobRunner
from bendlab.service.studio.tube import register_tube_routes, target_curve_mm
from bendlab.service.studio.workspace import ModelShelf
from design.curves import arc_length_mm

with warnings.catch_warnings():
    # starlette 1.x announces a move of its test client to httpx2; the httpx one it wraps works as is
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
    from fastapi.testclient import TestClient

MODEL = "tpu-sim"
#: Three points of the elastica of a uniform 2 mm wall, D = 10 mm, under the model's load (F = 0.373 N,
#: L = 90 mm, E = 12.5 MPa), rounded to 0.1 mm as a hand would place them: a gentle arc the model can make.
ARC = [[29.9, 2.5], [59.2, 8.5], [88.2, 16.4]]
GRID = 192  # resolves the arc's thinnest wall (1.5 mm: 2 cells of 100 / (grid - 1) mm need grid >= 133)


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """(client, job runner, models folder) of an app holding the tube routes, a real model and job runner."""
    from design.models import save_model, simulate_campaign, train

    root = tmp_path_factory.mktemp("studio-tube")
    models = root / "models"
    models.mkdir()
    # a real elastica model of a simulated 45-tube campaign (tests/design/models_fixtures.py's physics)
    sim = simulate_campaign(seed=0)
    save_model(train(sim.frame, sim.metadata, method="elastica", seed=0, cross_validated=False),
               models / f"{MODEL}.json")
    app = FastAPI()
    jobs = JobRunner(root / "jobs")
    register_tube_routes(app, models=ModelShelf(models), jobs=jobs)
    with TestClient(app) as client:
        yield client, jobs, models
    left = jobs.running()
    if left is not None:
        jobs.cancel(left.id)


def _body(**over):
    return {"model": MODEL, "diameter_mm": 10.0, "length_mm": 100.0, "method": "load-aware",
            "control_points_mm": ARC} | over


def _wait(jobs, job_id, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while jobs.get(job_id).active:
        assert time.monotonic() < deadline, f"job {job_id} still running: {jobs.get(job_id).to_dict()}"
        time.sleep(0.1)
    return jobs.get(job_id)


def test_a_gentle_arc_is_designed_reachable_and_predicted_close(studio):
    client, _, _ = studio
    r = client.post("/studio/api/tube/design", json=_body())
    assert r.status_code == 200, r.text
    a = r.json()
    assert a["reachable"] and a["shortfalls"] == []
    assert a["predicted_max_deviation_pct"] < 1.0
    assert a["free_length_mm"] == 90.0 and a["force_n"] == pytest.approx(0.373) and a["clamp_mm"] == 10.0
    lo, hi = a["bounds_mm"]
    t = np.array(a["thickness_mm"])
    assert len(a["s_mm"]) == len(t) == len(a["wanted_thickness_mm"]) == len(a["predicted_mm"])
    assert lo <= t.min() and t.max() <= hi and t.max() - t.min() > 0.3  # a wall that varies, inside the band
    # the target: from the clamp along +x, exactly the free length long, through the control points
    target = np.array(a["target_mm"])
    assert target[0].tolist() == [0.0, 0.0]
    assert arc_length_mm(target)[-1] == pytest.approx(90.0, rel=1e-3)
    for p in ARC[:-1]:
        assert np.min(np.hypot(*(target - p).T)) < 0.3
    assert a["elapsed_ms"] > 0 and a["min_grid"] <= GRID


def test_an_unreachable_curve_says_where_and_by_how_much(studio):
    client, _, _ = studio
    # a quarter circle's hook near the clamp: far softer than the thinnest printable wall there
    a = client.post("/studio/api/tube/design", json=_body(control_points_mm=[[20, 5], [35, 20], [60, 45]])).json()
    assert not a["reachable"]
    soft = [sf for sf in a["shortfalls"] if sf["kind"] == "too-soft"]
    assert soft and soft[0]["worst"] > 1 and 0 <= soft[0]["from_mm"] <= soft[0]["to_mm"] <= 90
    assert "softer than the thinnest printable wall" in soft[0]["text"]
    assert None in a["wanted_thickness_mm"]  # no wall gives what it asks there
    assert a["predicted_max_deviation_pct"] > 5


def test_the_curve_is_taken_to_the_free_length():
    short = target_curve_mm([[20, 1], [40, 4]], free_length_mm=90.0)
    assert short.extended_mm == pytest.approx(90.0 - short.drawn_length_mm) and short.cut_mm == 0
    assert arc_length_mm(short.points_mm)[-1] == pytest.approx(90.0, rel=1e-4)
    tip = short.points_mm[-8:]  # the extension is straight along the tip tangent
    np.testing.assert_allclose(np.diff(np.arctan2(*np.diff(tip, axis=0).T[::-1])), 0, atol=1e-9)
    long = target_curve_mm([[50, 5], [100, 20], [140, 40]], free_length_mm=90.0)
    assert long.cut_mm > 50 and long.extended_mm == 0
    assert arc_length_mm(long.points_mm)[-1] == pytest.approx(90.0, rel=1e-4)
    # the clamp's tangent is +x
    start = np.diff(long.points_mm[:2], axis=0)[0]
    assert abs(start[1] / start[0]) < 0.02


def test_the_files_are_what_design_tube_writes(studio, tmp_path):
    from bendlab.cli import app as cli

    client, jobs, models = studio
    answer = client.post("/studio/api/tube/design", json=_body()).json()
    r = client.post("/studio/api/tube/files", json=_body(grid=GRID))
    assert r.status_code == 202, r.text
    job = _wait(jobs, r.json()["job"])
    assert job.state == "done", job.error
    res = job.result
    assert set(res["files"]) == {"design.json", "tube.stl", "thickness.png"}
    assert res["files"]["tube.stl"] == f"/studio/api/jobs/{job.id}/files/tube.stl"
    assert res["report"]["watertight"] and res["reachable"]
    page = json.loads((job.outdir / "design.json").read_text())

    # the same target through the command line
    save_target(tmp_path / "target.json", answer["target_mm"])
    out = tmp_path / "cli"
    run = CliRunner().invoke(cli, ["design-tube", "--model", str(models / f"{MODEL}.json"), "--target",
                                   str(tmp_path / "target.json"), "--diameter", "10", "--length", "100",
                                   "--method", "load-aware", "--out", str(out), "--grid", str(GRID)])
    assert run.exit_code == 0, run.output
    cli_doc = json.loads((out / "design.json").read_text())
    assert page["model"]["id"] == MODEL and page["model"]["method"] == cli_doc["model"]["method"] == "elastica"
    assert len(page["model"]["sha256"]) == 64
    for doc in (page, cli_doc):
        del doc["model"]
        del doc["mesh"]["hollowing"]["timings_s"]
    assert page == cli_doc
    assert page["thickness_mm"] == answer["thickness_mm"]
    assert page["predicted_max_deviation_pct"] == answer["predicted_max_deviation_pct"]

    mesh = trimesh.load(job.outdir / "tube.stl")
    assert mesh.is_watertight
    shells = mesh.split(only_watertight=False)
    assert len(shells) == 2 and all(s.is_watertight for s in shells)
    outer, inner = sorted(shells, key=lambda s: -abs(s.volume))
    assert outer.volume > 0 > inner.volume  # the inner shell faces into the bore
    assert outer.bounds[1][2] - outer.bounds[0][2] == pytest.approx(100.0, abs=0.01)
    assert (job.outdir / "thickness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_files_job_can_be_cancelled_and_blocks_a_second(studio):
    client, jobs, _ = studio
    first = client.post("/studio/api/tube/files", json=_body(grid=GRID)).json()["job"]
    second = client.post("/studio/api/tube/files", json=_body(grid=GRID))
    assert second.status_code == 409 and first in second.json()["detail"]
    assert jobs.cancel(first).state == "cancelled"
    assert _wait(jobs, first).state == "cancelled"


@pytest.mark.parametrize("over, status, words", [
    ({"diameter_mm": 20.0}, 422, ["diameter_mm", "6-14 mm"]),
    ({"diameter_mm": 3.0}, 422, ["diameter_mm", "6-14 mm"]),
    ({"length_mm": 80.0}, 422, ["length_mm", "free length (90 mm"]),
    ({"method": "local"}, 422, ["method", "load-aware", "paper"]),
    ({"control_points_mm": [[40, 5]]}, 422, ["control_points_mm", "2 to 40 points"]),
    ({"control_points_mm": [[40, 5], [70]]}, 422, ["control_points_mm", "[x, y] pairs"]),
    ({"control_points_mm": [[40, 5], [40, 5]]}, 422, ["control_points_mm", "point 2 lies on point 1"]),
    ({"control_points_mm": [[40, 5], [60, 30], [30, 50]]}, 422, ["control_points_mm", "turns back"]),
    ({"control_points_mm": [[40, 5], [900, 0]]}, 422, ["control_points_mm", "point 2", "farther than"]),
    ({"diameter_mm": "ten"}, 422, ["diameter_mm", "number"]),
    ({"colour": "red"}, 422, ["colour", "not a field"]),
    ({"model": "nope"}, 404, ["nope"]),
    ({"model": "../x"}, 400, ["model id"]),
])
def test_bad_input_is_refused_naming_the_field(studio, over, status, words):
    client, _, _ = studio
    r = client.post("/studio/api/tube/design", json=_body(**over))
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, str) and all(w in detail for w in words), detail


@pytest.mark.parametrize("raw, words", [
    (b'{"model": "tpu-sim", "diameter_mm": NaN, "control_points_mm": [[30, 2], [60, 8]]}', ["diameter_mm", "finite"]),
    (b'{"model": "tpu-sim", "diameter_mm": 10, "control_points_mm": [[30, 2], [60, Infinity]]}',
     ["control_points_mm", "point 2", "not finite"]),
])
def test_non_finite_numbers_are_refused(studio, raw, words):
    client, _, _ = studio
    r = client.post("/studio/api/tube/design", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422 and all(w in r.json()["detail"] for w in words), r.text


def test_files_refuse_a_grid_too_coarse_for_the_wall_before_starting(studio):
    client, jobs, _ = studio
    need = client.post("/studio/api/tube/design", json=_body()).json()["min_grid"]
    assert need == 133
    r = client.post("/studio/api/tube/files", json=_body(grid=need - 1))
    assert r.status_code == 422 and f"grid: {need - 1} is too coarse" in r.json()["detail"], r.text
    assert f"at least {need}" in r.json()["detail"]
    r = client.post("/studio/api/tube/files", json=_body(grid=4000))
    assert r.status_code == 422 and "grid: 4000 is outside 32-512" in r.json()["detail"], r.text
    r = client.post("/studio/api/tube/design", json=_body(grid=GRID))  # the design takes no grid
    assert r.status_code == 422 and "grid" in r.json()["detail"]
    assert jobs.running() is None
