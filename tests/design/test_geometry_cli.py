"""The geometry commands end to end: skeleton -> thickness-field -> hollow, refusals and --json."""

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from bendlab.cli import app
from tests.design.geometry_fixtures import MESHES, bent

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    from design.models import simulate_campaign, train

    sim = simulate_campaign(seed=1)
    model = train(sim.frame, sim.metadata, method="elastica", cross_validated=False)
    path = tmp_path_factory.mktemp("model") / "tpu.model.json"
    model.save(path)
    return path


def test_pipeline_from_mesh_to_hollowed_part(tmp_path, model_file):
    mesh = MESHES / "armadillo_5k.obj"
    skel = tmp_path / "skel.json"
    # in a real process: PyGEL3D prints on file descriptor 1, which must not spoil the JSON on stdout
    proc = subprocess.run([sys.executable, "-c", "from bendlab.cli import main; main()", "skeleton", str(mesh),
                           "--scale-to", "120", "--samples", "60", "--out", str(skel), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["terminal_branches"] >= 8 and skel.is_file()
    data = json.loads(skel.read_text())
    limb = next(i for i, b in enumerate(data["branches"]) if not b["terminal"] and b["length_mm"] > 50)
    target = {"schema": "bendlab.skeleton-target/1",
              "branches": {str(limb): bent(np.array(data["branches"][limb]["points_mm"]), 0.008).tolist()}}
    tpath = tmp_path / "target.json"
    tpath.write_text(json.dumps(target))
    field = tmp_path / "field.ply"
    r = _run("thickness-field", mesh, "--scale-to", 120, "--skeleton", skel, "--target", tpath,
             "--model", model_file, "--out", field, "--json")
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    # (small claws get less than the 1 mm floor: the model keeps a 1 mm bore inside them)
    assert field.is_file() and 0.0 < rep["thickness_mm"]["min"] < rep["thickness_mm"]["max"] <= 6.0 + 1e-9
    assert rep["model_warnings"]  # the Armadillo's sections lie outside the campaign's diameters: said so
    part = tmp_path / "part.stl"
    png = tmp_path / "part.png"
    r = _run("hollow", mesh, "--scale-to", 120, "--thickness", field, "--grid", 128, "--allow-thin",
             "--out", part, "--report", png, "--json")
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["watertight"] and rep["self_intersections"] == 0 and rep["thin_wall"]["thin_vertices"] > 0
    assert part.is_file() and png.stat().st_size > 10_000 and part.with_suffix(".field.ply").is_file()
    # the written part loads back as a clean closed mesh
    from design.meshio import load_mesh

    back, brep = load_mesh(part)
    assert brep["problems"] == {} and back.volume == pytest.approx(rep["volume_material_mm3"], rel=1e-4)


def test_hollow_refusals(tmp_path):
    mesh = MESHES / "armadillo_5k.obj"
    out = tmp_path / "p.stl"
    r = _run("hollow", MESHES / "lizard_12k.obj", "--thickness", 2, "--grid", 96, "--scale-to", 120, "--out", out)
    assert r.exit_code == 2 and "self intersections (face_pairs 255" in r.output and "--repair" in r.output
    r = _run("hollow", mesh, "--thickness", 1.0, "--grid", 96, "--scale-to", 120, "--out", out)
    assert r.exit_code == 2 and "under 2 grid cells" in r.output
    r = _run("hollow", mesh, "--thickness", "nofile.ply", "--scale-to", 120, "--out", out)
    assert r.exit_code == 2 and "neither a number" in r.output
    bad = tmp_path / "bad.stl"
    bad.write_text("not a mesh at all\n")
    r = _run("hollow", bad, "--thickness", 2, "--out", out)
    assert r.exit_code == 2 and "bad.stl" in r.output
    # every triangle collapsed to one point: repair leaves nothing, said as such (not a failing division)
    point = tmp_path / "point.stl"
    facet = "facet normal 0 0 0\nouter loop\n" + "vertex 1 1 1\n" * 3 + "endloop\nendfacet\n"
    point.write_text("solid p\n" + 2 * facet + "endsolid p\n")
    r = _run("hollow", point, "--thickness", 2, "--scale-to", 120, "--repair", "--out", out)
    assert r.exit_code == 2 and "still bad after repair" in r.output and "no triangles" in r.output, r.output


def test_lizard_hollowed_after_a_reported_repair(tmp_path):
    out = tmp_path / "lizard.stl"
    r = _run("hollow", MESHES / "lizard_12k.obj", "--thickness", 3.0, "--grid", 96, "--scale-to", 120,
             "--repair", "--out", out, "--json")
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert any("relaxed 255 self-intersecting" in x for x in rep["mesh"]["repairs"])
    assert rep["watertight"] and rep["self_intersections"] == 0
