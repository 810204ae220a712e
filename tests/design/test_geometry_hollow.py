"""Non-uniform hollowing: known geometry to within a grid cell, closed and intersection-free results."""

import numpy as np
import pytest
import trimesh

import mechanics
from design.hollow import HollowError, capped_cylinder, hollow
from design.meshio import inspect_mesh, load_mesh
from design.sections import section_profile
from tests.design.geometry_fixtures import MESHES


def _assert_clean(res):
    rep = res.report
    assert rep["watertight"] and rep["winding_consistent"] and rep["inner_watertight"]
    assert rep["self_intersections"] == 0 and rep["degenerate_faces"] == 0
    assert rep["inner_volume_mm3"] < 0  # the inner shell faces the void
    assert not rep["shells_touch"] and rep["min_wall_cells"] > 1.0
    assert inspect_mesh(res.mesh) == {}


def _radial_wall(res, radius_mm, length_mm, margin_mm):
    """Wall at the inner shell's side vertices: outer radius minus their radius, and their z."""
    v = res.inner.vertices
    z = v[:, 2]
    side = (z > margin_mm) & (z < length_mm - margin_mm)
    return radius_mm - np.hypot(v[side, 0], v[side, 1]), z[side]


@pytest.mark.parametrize("kind", ["uniform", "linear"])
def test_cylinder_wall_within_one_cell(kind):
    cyl = capped_cylinder(diameter_mm=10.0, length_mm=100.0, rings=101, segments=96)
    z = cyl.vertices[:, 2]
    t = np.full(len(z), 1.5) if kind == "uniform" else 1.0 + 1.5 * z / 100.0
    # the linear case is the closed-loop demo's tube: D 10 mm, L 100 mm, wall 1 -> 2.5 mm, grid 256
    res = hollow(cyl, t, grid=160 if kind == "uniform" else 256)
    h = res.report["cell_mm"]
    _assert_clean(res)
    assert res.report["wall_error"]["max_cells"] < 1.0
    # independent check: the radial wall at inner side vertices, against the intended t(z)
    wall, zi = _radial_wall(res, 5.0, 100.0, margin_mm=6.0)
    expect = 1.5 if kind == "uniform" else 1.0 + 1.5 * zi / 100.0
    assert np.abs(wall - expect).max() < h
    # the caps get their wall too
    assert res.inner.vertices[:, 2].min() == pytest.approx(t[z == 0].min(), abs=h)
    # and the material section the simulator will be given matches the tube formula
    s = np.linspace(10.0, 90.0, 9)
    D, I = section_profile(res.mesh, origin=(0, 0, 0), direction=(0, 0, 1), s_mm=s)
    t_back = mechanics.thickness_for_second_moment(D, I)
    t_want = 1.5 if kind == "uniform" else 1.0 + 1.5 * s / 100.0
    assert np.abs(t_back - t_want).max() < h
    assert D == pytest.approx(10.0, rel=1e-3)


def test_straight_tube_of_genus_one():
    tube = trimesh.creation.annulus(r_min=3.0, r_max=8.0, height=40.0, sections=128)
    res = hollow(tube, 1.0, grid=96)
    _assert_clean(res)
    assert res.report["wall_error"]["max_cells"] < 1.0
    v = res.inner.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    mid = np.abs(v[:, 2]) < 15
    h = res.report["cell_mm"]
    assert r[mid].min() == pytest.approx(4.0, abs=h) and r[mid].max() == pytest.approx(7.0, abs=h)
    # the void is a ring: one closed inner shell of genus one (Euler characteristic 0)
    assert res.report["inner_components"] == 1 and res.inner.euler_number == 0


def test_box_volume_is_exact():
    box = trimesh.creation.box(extents=(20.0, 30.0, 40.0))
    res = hollow(box, 2.0, grid=64)
    _assert_clean(res)
    # marching cubes chamfers the void's sharp edges by about h^2 / 8 per mm of edge (312 mm of edges here)
    h = res.report["cell_mm"]
    chamfer = 312.0 * h * h / 4
    assert abs(res.report["volume_material_mm3"] - (20 * 30 * 40 - 16 * 26 * 36)) < chamfer


def test_armadillo_hollowed_clean():
    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    res = hollow(mesh, 2.5, grid=112)
    _assert_clean(res)
    rep = res.report
    assert rep["wall_error"]["p95_cells"] < 0.5 and rep["wall_error"]["max_cells"] < 1.0
    assert 0.2 < rep["volume_material_mm3"] / rep["volume_outer_mm3"] < 0.6
    assert set(rep["timings_s"]) >= {"band", "marching_cubes", "roots", "checks", "total_hollow"}
    # the band is narrow: far fewer distance queries than grid nodes
    assert rep["distance_queries"] < 0.2 * np.prod(rep["grid_dims"])


def test_thin_walls_refused_or_warned():
    cyl = capped_cylinder(diameter_mm=10.0, length_mm=50.0, rings=21, segments=48)
    with pytest.raises(HollowError, match="under 2 grid cells.*raise --grid"):
        hollow(cyl, 0.5, grid=64)
    res = hollow(cyl, np.where(cyl.vertices[:, 2] < 25, 0.9, 2.0), grid=64, thin_wall="warn", check=False)
    assert res.report["thin_wall"]["thin_vertices"] > 0 and "warning" in res.report["thin_wall"]


def test_bad_thickness_rejected():
    cyl = capped_cylinder(diameter_mm=10.0, length_mm=50.0, rings=5, segments=16)
    with pytest.raises(HollowError, match="one value per vertex"):
        hollow(cyl, np.ones(3), grid=64)
    with pytest.raises(HollowError, match="> 0 mm"):
        hollow(cyl, np.zeros(len(cyl.vertices)), grid=64)
    with pytest.raises(HollowError, match="no room for a hollow"):
        hollow(cyl, 4.9, grid=200)
    open_cyl = trimesh.Trimesh(cyl.vertices, cyl.faces[:-3], process=False)
    with pytest.raises(HollowError, match="not closed"):
        hollow(open_cyl, 1.0, grid=64)


def test_signed_distance_signs_match_libigl_and_the_winding_number():
    import igl

    from design.hollow import signed_distance

    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    rng = np.random.default_rng(3)
    lo, hi = mesh.bounds
    # random points, and points right next to vertices and edge midpoints (the pseudonormal cases)
    pts = np.vstack([rng.uniform(lo - 5, hi + 5, (20000, 3)),
                     mesh.vertices + rng.normal(0, 0.05, mesh.vertices.shape),
                     mesh.vertices[mesh.edges_unique].mean(axis=1) + rng.normal(0, 0.05, (len(mesh.edges_unique), 3))])
    d, face, closest = signed_distance(mesh, pts)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    ref = igl.signed_distance(pts, V, F, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
    wn = igl.winding_number(V, F, pts)
    np.testing.assert_allclose(d, ref, atol=1e-9)
    assert np.array_equal(d < 0, wn > 0.5)
    np.testing.assert_allclose(np.linalg.norm(pts - closest, axis=1), np.abs(d), atol=1e-9)
