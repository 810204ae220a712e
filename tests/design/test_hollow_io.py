"""Writing hollowed meshes: the fast binary STL holds trimesh's numbers (normals and corners, float32)."""

import numpy as np
import trimesh

from design.hollow import hollow
from design.meshio import load_mesh, write_mesh


def test_binary_stl_is_trimeshs_and_loads_back(tmp_path):
    res = hollow(trimesh.creation.box(extents=(20.0, 20.0, 20.0)), 2.0, grid=40)
    ours, theirs = tmp_path / "ours.stl", tmp_path / "theirs.stl"
    write_mesh(ours, res.mesh.vertices, res.mesh.faces)
    res.mesh.export(str(theirs))
    a, b = ours.read_bytes(), theirs.read_bytes()
    assert len(a) == len(b) and a[80:84] == b[80:84]
    rows = [np.frombuffer(x[84:], dtype=np.dtype([("v", "<f4", (12,)), ("attr", "<u2")]))["v"] for x in (a, b)]
    assert np.array_equal(rows[0], rows[1])  # equal as numbers (a zero may differ in sign)
    mesh, rep = load_mesh(ours)
    assert rep["problems"] == {} and len(mesh.faces) == len(res.mesh.faces)


def test_degenerate_face_gets_a_zero_normal_and_other_formats_go_through_trimesh(tmp_path):
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    write_mesh(tmp_path / "t.stl", V, F)
    rec = np.frombuffer((tmp_path / "t.stl").read_bytes()[84:], dtype=np.float32, count=12)
    assert np.all(rec[:3] == 0)
    write_mesh(tmp_path / "t.ply", V, F)
    back = trimesh.load(str(tmp_path / "t.ply"), process=False)
    assert np.array_equal(back.faces, F)
