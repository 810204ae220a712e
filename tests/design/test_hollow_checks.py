"""The hollowing's output checks stay exact: every defect the whole-mesh tests find is found by the cheaper
ones (cells, edge keys), and the result travels (pickles) whole."""

import pickle

import igl
import igl.predicates
import numpy as np
import pytest
import trimesh

from design.hollow import HollowResult, _crossing_chords, _grid_layout, _Grid, check_hollow, hollow, wall_surface
from design.meshio import edge_table, load_mesh
from tests.design.geometry_fixtures import MESHES


@pytest.fixture(scope="module")
def armadillo():
    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    res = hollow(mesh, 2.5, grid=112)
    return mesh, res, wall_surface(mesh, 2.5)


def _with(res, vertices=None, faces=None, inner_vertices=None, inner_faces=None):
    """The result with its mesh (and inner shell) replaced: a defect injected after hollowing."""
    m = trimesh.Trimesh(res.mesh.vertices if vertices is None else vertices,
                        res.mesh.faces if faces is None else faces, process=False)
    i = trimesh.Trimesh(res.inner.vertices if inner_vertices is None else inner_vertices,
                        res.inner.faces if inner_faces is None else inner_faces, process=False)
    return HollowResult(mesh=m, inner=i, report=res.report)


def _igl_pairs(mesh):
    _, pairs, _ = igl.predicates.find_self_intersections(np.ascontiguousarray(mesh.vertices),
                                                         np.ascontiguousarray(mesh.faces, dtype=np.int64))
    return np.unique(np.sort(pairs, axis=1), axis=0) if len(pairs) else np.zeros((0, 2), np.int64)


def test_the_report_of_hollow_is_the_independent_check(armadillo):
    _, res, surf = armadillo
    rep = check_hollow(res, surf)  # everything computed again (the thinnest wall too)
    assert rep["self_intersection_test"] == "cells"
    for key, value in rep.items():
        assert res.report[key] == value, key
    # and the verdicts are those of trimesh and libigl over the whole mesh
    assert rep["watertight"] == res.mesh.is_watertight and rep["winding_consistent"] == res.mesh.is_winding_consistent
    assert rep["inner_watertight"] == res.inner.is_watertight
    assert rep["self_intersections"] == len(_igl_pairs(res.mesh)) == 0
    assert res.report["inner_components"] == int(igl.facet_components(np.asarray(res.inner.faces, np.int64))[0])


def test_vertices_moved_along_their_grid_edges_give_libigls_pairs(armadillo):
    # every inner vertex slid to a random place on its own grid edge: the grid layout holds, so the cell
    # test runs, on a shell of other shapes; it must agree with libigl over the whole mesh
    _, res, surf = armadillo
    rep = res.report
    g = _Grid(grid=rep["grid"], lo_mm=surf.V.min(axis=0), cell_mm=rep["cell_mm"],
              dims=np.asarray(rep["grid_dims"]), longest_mm=0.0)
    Vi = np.array(res.inner.vertices)
    axis, node, _ = _grid_layout(Vi, np.asarray(res.inner.faces), g)
    r = np.arange(len(Vi))
    lo = g.lo_mm[axis] + node[r, axis] * g.cell_mm
    Vi[r, axis] = lo + np.random.default_rng(7).uniform(0.01, 0.99, len(Vi)) * g.cell_mm
    bad = _with(res, vertices=np.vstack([surf.V, Vi]), inner_vertices=Vi)
    found = check_hollow(bad, surf)
    assert found["self_intersection_test"] == "cells"
    assert found["self_intersections"] == len(_igl_pairs(bad.mesh))


def _extra_crossing_faces(res, surf, n):
    """Up to n new faces, each on three vertices of a cell that holds a pentagon, crossing a face there."""
    from itertools import combinations

    from design.hollow import _lin

    rep = res.report
    g = _Grid(grid=rep["grid"], lo_mm=surf.V.min(axis=0), cell_mm=rep["cell_mm"],
              dims=np.asarray(rep["grid_dims"]), longest_mm=0.0)
    Vi, Fi = np.asarray(res.inner.vertices), np.asarray(res.inner.faces)
    cell = _grid_layout(Vi, Fi, g)[2]
    cid = _lin(cell, g.dims - 1)
    order = np.argsort(cid, kind="stable")
    cs = cid[order]
    starts = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
    counts = np.diff(np.r_[starts, len(cs)])
    extra = []
    for row in order[starts[counts == 3][:, None] + np.arange(3)]:
        corners = np.unique(Fi[row])
        have = {tuple(sorted(f)) for f in Fi[row]}
        for tri in combinations(corners, 3):
            sub = np.vstack([Fi[row], tri])
            if tuple(sorted(tri)) in have or _grid_layout(Vi, sub, g) is None:
                continue
            if len(igl.predicates.find_self_intersections(Vi, sub)[1]):
                extra.append(tri)
                break
        if len(extra) == n:
            break
    return np.array(extra)


def test_faces_crossing_inside_cells_are_found(armadillo):
    # new faces across pentagons of marching cubes: every pair libigl finds is found
    _, res, surf = armadillo
    extra = _extra_crossing_faces(res, surf, 20)
    assert len(extra) == 20
    bad = _with(res, faces=np.vstack([res.mesh.faces, extra + len(surf.V)]))
    found = check_hollow(bad, surf)
    want = _igl_pairs(bad.mesh)
    assert found["self_intersections"] == len(want) >= 20
    assert found["self_intersection_face_pairs"] == want[:5].tolist()


def test_a_face_twice_is_found(armadillo):
    _, res, surf = armadillo
    faces = np.asarray(res.mesh.faces)
    bad = _with(res, faces=np.vstack([faces, faces[len(surf.F)][::-1]]))  # the same triangle, turned
    found = check_hollow(bad, surf)
    assert found["self_intersections"] >= 1 and found["self_intersections"] == len(_igl_pairs(bad.mesh))
    assert not found["watertight"]


def _one_cell_result(inner_v, inner_f):
    """A box of 4 mm around the grid cell [0, 1]^3 (grid lines at -1 ... 3 mm) with a given inner part."""
    box = trimesh.creation.box(bounds=((-1.0, -1.0, -1.0), (3.0, 3.0, 3.0)))
    V = np.vstack([box.vertices, inner_v])
    F = np.vstack([box.faces, np.asarray(inner_f) + len(box.vertices)])
    report = {"grid": 5, "cell_mm": 1.0, "grid_dims": [5, 5, 5]}
    res = HollowResult(mesh=trimesh.Trimesh(V, F, process=False),
                       inner=trimesh.Trimesh(inner_v, inner_f, process=False), report=report)
    return res, wall_surface(box, 1.0)


def test_two_faces_crossing_in_one_cell_are_found():
    # their corners on six different edges of the cell; the segments x = 0.5 from (y, z) = (0, 0) to (1, 1)
    # and from (1, 0) to (0, 1) cross at the cell's centre
    V = np.array([[0.5, 0.0, 0.0], [0.5, 1.0, 1.0], [0.0, 0.5, 1.0],
                  [0.5, 1.0, 0.0], [0.5, 0.0, 1.0], [1.0, 0.5, 0.0]])
    res, surf = _one_cell_result(V, [[0, 1, 2], [3, 4, 5]])
    found = check_hollow(res, surf)
    assert found["self_intersection_test"] == "cells"
    assert found["self_intersections"] == len(_igl_pairs(res.mesh)) == 1
    # moved apart (the second one to the cell's high-x corner), they are not
    V[3:] = [[0.9, 1.0, 0.0], [1.0, 1.0, 0.1], [1.0, 0.9, 0.0]]
    res, surf = _one_cell_result(V, [[0, 1, 2], [3, 4, 5]])
    found = check_hollow(res, surf)
    assert found["self_intersection_test"] == "cells"
    assert found["self_intersections"] == len(_igl_pairs(res.mesh)) == 0


def test_an_inner_shell_through_the_outer_surface_is_found(armadillo):
    # a few inner vertices pushed out through the outer surface: the shells touch and cut each other
    _, res, surf = armadillo
    Vi = np.array(res.inner.vertices)
    d, _, close = surf.distance(Vi)
    k = np.argsort(-d)[:3]  # the shallowest
    Vi[k] = close[k] + 2.0 * (close[k] - Vi[k]) / np.linalg.norm(close[k] - Vi[k], axis=1)[:, None]
    V = np.vstack([surf.V, Vi])
    bad = _with(res, vertices=V, inner_vertices=Vi)
    found = check_hollow(bad, surf)
    assert found["shells_touch"] and found["min_wall_mm"] < 0
    assert found["self_intersection_test"] == "whole mesh"  # no longer laid out on the grid
    assert found["self_intersections"] == len(_igl_pairs(bad.mesh)) > 0


def test_a_hole_is_found(armadillo):
    _, res, surf = armadillo
    nf = len(surf.F)
    faces = np.delete(np.asarray(res.mesh.faces), nf + 10, axis=0)
    inner_faces = np.delete(np.asarray(res.inner.faces), 10, axis=0)
    bad = _with(res, faces=faces, inner_faces=inner_faces)
    found = check_hollow(bad, surf)
    assert not found["watertight"] and not found["inner_watertight"]
    assert found["watertight"] == bad.mesh.is_watertight and found["inner_watertight"] == bad.inner.is_watertight
    # a hole in the outer surface too
    faces = np.delete(np.asarray(res.mesh.faces), 0, axis=0)
    found = check_hollow(_with(res, faces=faces), surf)
    assert not found["watertight"] and found["self_intersection_test"] == "whole mesh"


def test_chords_crossing_in_a_grid_face_are_found():
    # two cells side by side along x ([0, 1]^3 and [1, 2] x [0, 1]^2); in their common face x = 1 one
    # triangle's edge joins the face's low and high z sides, the other's its low and high y sides: they cross
    # at the face's centre, the only place the two cells share
    V = np.array([[1.0, 0.5, 0.0], [1.0, 0.5, 1.0], [0.5, 0.0, 0.0],
                  [1.0, 0.0, 0.5], [1.0, 1.0, 0.5], [1.5, 0.0, 0.0]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    res, surf = _one_cell_result(V, F)
    g = _Grid(grid=5, lo_mm=np.full(3, -1.0), cell_mm=1.0, dims=np.array([5, 5, 5]), longest_mm=4.0)
    axis, node, cell = _grid_layout(V, F, g)
    assert cell.tolist() == [[1, 1, 1], [2, 1, 1]]
    assert _crossing_chords(F, axis, node, cell, g.dims).tolist() == [[0, 1]]
    found = check_hollow(res, surf)
    assert found["self_intersection_test"] == "cells"
    assert found["self_intersections"] == len(_igl_pairs(res.mesh)) == 1
    # a vertex on a side's grid edge that already holds one is not marching cubes' layout
    V2 = V.copy()
    V2[4] = [1.0, 0.3, 0.0]
    assert _grid_layout(V2, F, g) is None
    # two corner cuts of the face, at opposite corners: the chords join adjacent sides, and do not cross
    V = np.array([[1.0, 0.5, 0.0], [1.0, 0.0, 0.5], [0.5, 0.0, 0.0],
                  [1.0, 0.5, 1.0], [1.0, 1.0, 0.5], [1.5, 1.0, 1.0]])
    res, surf = _one_cell_result(V, F)
    assert not len(_crossing_chords(F, *_grid_layout(V, F, g), g.dims))
    found = check_hollow(res, surf)
    assert found["self_intersection_test"] == "cells"
    assert found["self_intersections"] == len(_igl_pairs(res.mesh)) == 0


def test_a_vertex_off_its_grid_edge_sends_the_mesh_to_the_whole_mesh_test(armadillo):
    _, res, surf = armadillo
    Vi = np.array(res.inner.vertices)
    Vi[5] += 1e-9  # off the grid lines by a hair
    V = np.vstack([surf.V, Vi])
    found = check_hollow(_with(res, vertices=V, inner_vertices=Vi), surf)
    assert found["self_intersection_test"] == "whole mesh" and found["self_intersections"] == 0


@pytest.mark.parametrize("defect", ["none", "flip", "hole", "non_manifold"])
def test_edge_table_agrees_with_trimesh_and_libigl(defect):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    F = np.array(mesh.faces)
    if defect == "flip":
        F[3] = F[3][::-1]
    elif defect == "hole":
        F = F[1:]
    elif defect == "non_manifold":
        F = np.vstack([F, F[:1]])
    t = edge_table(F)
    ref = trimesh.Trimesh(mesh.vertices, F, process=False)
    assert t.watertight == ref.is_watertight and t.winding_consistent == ref.is_winding_consistent
    assert t.face_components(len(F)) == int(igl.facet_components(F.astype(np.int64))[0])


def test_result_pickles_whole(armadillo):
    _, res, _ = armadillo
    back = pickle.loads(pickle.dumps(res))
    assert isinstance(back, HollowResult)
    for a, b in ((back.mesh, res.mesh), (back.inner, res.inner)):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert a.faces.dtype == np.int64
    assert back.report == res.report
    # only the arrays travel: no trimesh caches, the inner shell not twice
    arrays = res.mesh.vertices.nbytes + res.mesh.faces.nbytes
    assert len(pickle.dumps(res)) < arrays
    # an inner shell that is not the tail of the mesh travels on its own
    odd = HollowResult(mesh=res.mesh, inner=trimesh.creation.box(), report={})
    back = pickle.loads(pickle.dumps(odd))
    assert np.array_equal(back.inner.faces, odd.inner.faces) and np.array_equal(back.mesh.faces, res.mesh.faces)


def test_progress_is_reported_to_the_end():
    box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    seen = []
    hollow(box, 2.0, grid=40, progress=lambda stage, fraction: seen.append((stage, fraction)))
    stages = [s for s, _ in seen]
    assert stages[0] == "setup" and stages[-1] == "done" and "checks" in stages
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
