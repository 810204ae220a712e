"""Loading and checking meshes: every bad mesh refused with its reason; repairs reported."""

import numpy as np
import pytest
import trimesh

from design.meshio import MeshError, inspect_mesh, load_mesh
from tests.design.geometry_fixtures import MESHES


def _box():
    return trimesh.creation.box(extents=(10.0, 20.0, 30.0))


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "off", "3mf"])
def test_every_format_loads_a_closed_box(tmp_path, ext):
    path = tmp_path / f"box.{ext}"
    _box().export(str(path))
    mesh, rep = load_mesh(path)
    assert mesh.is_watertight and rep["problems"] == {}
    assert mesh.volume == pytest.approx(6000.0)
    assert len(mesh.faces) == 12
    if ext == "stl":  # STL has no shared corners: joining the identical ones is reported
        assert rep["stl_corners_joined"] == 36 - 8


def test_scale_to_sets_the_longest_side(tmp_path):
    path = tmp_path / "box.obj"
    _box().export(str(path))
    mesh, rep = load_mesh(path, scale_to=120.0)
    assert mesh.extents.max() == pytest.approx(120.0)
    assert rep["scale"] == pytest.approx(4.0)


def test_no_silent_merging_of_near_vertices(tmp_path):
    # two corners 1e-9 apart stay two vertices: the box is then open, and refused
    box = _box()
    v = np.vstack([box.vertices, box.vertices[:1] + 1e-9])
    f = box.faces.copy()
    f[0][f[0] == 0] = len(v) - 1
    path = tmp_path / "near.obj"
    trimesh.Trimesh(v, f, process=False).export(str(path))
    with pytest.raises(MeshError, match="not watertight"):
        load_mesh(path)
    mesh, rep = load_mesh(path, repair=True)
    assert mesh.is_watertight and any("merged" in r for r in rep["repairs"])


def test_open_mesh_refused_with_counts_and_face_ids(tmp_path):
    box = _box()
    path = tmp_path / "open.obj"
    trimesh.Trimesh(box.vertices, box.faces[1:], process=False).export(str(path))
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    assert "not watertight" in str(err.value) and "boundary_edges 3" in str(err.value)
    assert err.value.problems["not_watertight"]["face_ids"]
    assert "--repair" in str(err.value)


def test_one_flipped_face_refused_as_inconsistent(tmp_path):
    box = _box()
    f = box.faces.copy()
    f[3] = f[3][::-1]
    path = tmp_path / "flip.obj"
    trimesh.Trimesh(box.vertices, f, process=False).export(str(path))
    with pytest.raises(MeshError, match="inconsistent orientation") as err:
        load_mesh(path)
    assert 3 in err.value.problems["inconsistent_orientation"]["face_ids"]
    mesh, rep = load_mesh(path, repair=True)
    assert mesh.is_winding_consistent and mesh.volume > 0 and rep["repairs"]


def test_inside_out_mesh_refused(tmp_path):
    box = _box()
    path = tmp_path / "inv.obj"
    trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False).export(str(path))
    with pytest.raises(MeshError, match="inside out"):
        load_mesh(path)
    mesh, rep = load_mesh(path, repair=True)
    assert mesh.volume == pytest.approx(6000.0) and "turned the normals outward" in rep["repairs"]


def test_self_intersecting_mesh_refused(tmp_path):
    a = trimesh.creation.box(extents=(10, 10, 10))
    b = trimesh.creation.box(extents=(10, 10, 10))
    b.apply_translation((5.0, 3.0, 2.0))
    both = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + 8]), process=False)
    path = tmp_path / "cross.obj"
    both.export(str(path))
    with pytest.raises(MeshError, match="self intersections") as err:
        load_mesh(path)
    assert err.value.problems["self_intersections"]["face_pairs"] > 0


def test_degenerate_face_found():
    box = _box()
    f = np.vstack([box.faces, [[0, 0, 1]]])
    problems = inspect_mesh(trimesh.Trimesh(box.vertices, f, process=False))
    assert problems["degenerate_faces"]["face_ids"] == [12]


def test_empty_and_text_files_refused(tmp_path):
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    text = tmp_path / "notes.stl"
    text.write_text("these are my notes, not a mesh\n" * 20)
    noface = tmp_path / "points.obj"
    noface.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    for path in (empty, text, noface):
        with pytest.raises(MeshError, match="no triangles|cannot read"):
            load_mesh(path)
    with pytest.raises(MeshError, match="no such file"):
        load_mesh(tmp_path / "missing.obj")
    with pytest.raises(MeshError, match="unsupported format"):
        load_mesh(_write(tmp_path / "a.xyz"))


def _write(path):
    path.write_text("0 0 0\n")
    return path


def test_lizard_refused_then_repaired_and_reported():
    with pytest.raises(MeshError, match="self intersections") as err:
        load_mesh(MESHES / "lizard_12k.obj")
    assert err.value.problems["self_intersections"]["face_pairs"] == 255
    mesh, rep = load_mesh(MESHES / "lizard_12k.obj", scale_to=120.0, repair=True)
    assert rep["problems"]["self_intersections"]["face_pairs"] == 255
    assert any("relaxed 255 self-intersecting face pairs" in r for r in rep["repairs"])
    assert inspect_mesh(mesh) == {}
    assert mesh.extents.max() == pytest.approx(120.0)


def test_a_3mf_zip_bomb_is_refused_before_it_is_unpacked(tmp_path):
    import zipfile

    box = tmp_path / "box.3mf"
    _box().export(str(box))
    bomb = tmp_path / "bomb.3mf"
    with zipfile.ZipFile(box) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr("3D/padding.xml", b" " * 30_000_000)  # 30 MB of spaces packs into ~30 kB
    assert bomb.stat().st_size < 200_000
    with pytest.raises(MeshError, match="unpacks to 30 MB") as err:
        load_mesh(bomb, max_triangles=1000)
    assert "too_large" in err.value.problems
    assert len(load_mesh(bomb)[0].faces) == 12  # under the default limit it is an ordinary box
    not_zip = tmp_path / "text.3mf"
    not_zip.write_text("solid nothing\n")
    with pytest.raises(MeshError, match="not a zip archive"):
        load_mesh(not_zip)
