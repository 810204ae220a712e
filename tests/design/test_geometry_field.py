"""Thickness field: Eq. 13-14 metric, the maximum principle, fast updates, a one-limb target."""

import numpy as np
import pytest
import scipy.sparse as sp

from design.field import (SectionSamples, ThicknessField, bending_metric, read_field_ply, section_thickness,
                          skeleton_sections, write_field_ply)
from design.hollow import hollow
from design.meshio import load_mesh
from design.skeleton import skeletonize
from tests.design.geometry_fixtures import MESHES, ElasticaThickness, bent


@pytest.fixture(scope="module")
def armadillo():
    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    skel = skeletonize(mesh, samples=60)
    secs = skeleton_sections(mesh, skel)
    return mesh, skel, secs, ThicknessField(mesh, secs)


def test_metric_of_a_straight_branch_bent_into_an_arc():
    s = np.linspace(0.0, 30.0, 31)
    rest = np.c_[s, 0 * s, 0 * s]
    np.testing.assert_allclose(bending_metric(rest, rest), 0.0, atol=1e-12)
    arc = np.c_[50 * np.sin(s / 50), 50 * (1 - np.cos(s / 50)), 0 * s]
    np.testing.assert_allclose(bending_metric(rest, arc), 1 / 50, rtol=1e-3)
    # a bent rest shape straightened asks for the same metric: it is the change of curvature
    np.testing.assert_allclose(bending_metric(arc, rest), 1 / 50, rtol=1e-3)


def test_intrinsic_delaunay_laplacian_keeps_the_maximum_principle(armadillo):
    import igl

    mesh, _, secs, fld = armadillo
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces, dtype=np.int64)
    # the reason for it: plain cotangent weights are negative on many edges of this mesh
    L = igl.cotmatrix(V, F)
    off = (L - sp.diags(L.diagonal())).tocsr()
    assert (off.data < 0).mean() > 0.1
    assert fld.negative_weights == 0
    # spread: one thin and one thick section far apart, everything else free
    few = SectionSamples(secs.diameter_mm[:2], secs.sample[:2], [np.array([0]), np.array([len(V) - 1])])
    t = ThicknessField(mesh, few).solve(np.array([0.8, 4.0]))
    assert t.min() >= 0.8 - 1e-9 and t.max() <= 4.0 + 1e-9
    t_full = fld.solve(np.linspace(0.8, 4.0, len(secs.diameter_mm)))
    assert t_full.min() >= 0.8 - 1e-9 and t_full.max() <= 4.0 + 1e-9


def test_duplicates_keep_the_smallest_value():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    secs = SectionSamples(np.array([5.0, 5.0]), np.array([0, 1]), [np.array([0, 1, 2]), np.array([2, 3])])
    fld = ThicknessField(sphere, secs)
    t = fld.solve(np.array([2.0, 1.0]))
    assert t[0] == 2.0 and t[1] == 2.0 and t[2] == 1.0 and t[3] == 1.0


def test_one_bent_limb_thins_that_limb_and_hollows_clean(armadillo, tmp_path):
    mesh, skel, secs, fld = armadillo
    model = ElasticaThickness(modulus_mpa=5.0)
    rest = [b.points_mm for b in skel.branches]
    # the longest branch that reaches a hand or a foot
    limb = next(i for i, b in enumerate(skel.branches) if not b.terminal and b.length_mm > 50)
    targets = [p.copy() for p in rest]
    targets[limb] = bent(rest[limb], 0.01)
    D, M, ts, notes = section_thickness(model, secs, skel, targets)
    _, _, bi, _ = skel.points()
    on_limb = bi[secs.sample] == limb
    # (the rest limb is curved out of the bending plane, so the change of angle is somewhat under kappa)
    assert 0.005 < M[on_limb].max() < 0.0105 and np.all(M[~on_limb] == 0)
    assert ts[on_limb].mean() < ts[~on_limb].mean()
    t = fld.solve(ts)
    # vertices of the bent limb's sections are thinner than those of the rest of the body
    limb_v = np.unique(np.concatenate([v for v, k in zip(secs.vertex_ids, on_limb) if k]))
    assert np.median(t[limb_v]) < np.median(np.delete(t, limb_v))
    assert ts.min() - 1e-9 <= t.min() and t.max() <= ts.max() + 1e-9
    # an update is one solve on the same factorization: equals a fresh field
    targets[limb] = bent(rest[limb], 0.005)
    ts2 = section_thickness(model, secs, skel, targets)[2]
    np.testing.assert_allclose(fld.solve(ts2), ThicknessField(mesh, secs).solve(ts2))
    # the field round-trips through its colour PLY and hollows into a clean part
    path = tmp_path / "field.ply"
    write_field_ply(path, mesh, t)
    back_mesh, back_t = read_field_ply(path)
    np.testing.assert_allclose(back_t, t)
    np.testing.assert_allclose(back_mesh.vertices, mesh.vertices)
    res = hollow(mesh, np.maximum(t, 2.0), grid=128)
    assert res.report["watertight"] and res.report["self_intersections"] == 0
    assert res.report["wall_error"]["median_cells"] < 0.1


@pytest.mark.parametrize("name,repair", [("hand_10k.obj", False), ("lizard_12k.obj", True)])
def test_hand_and_lizard_bend_one_limb_and_hollow_clean(name, repair):
    mesh, _ = load_mesh(MESHES / name, scale_to=120.0, repair=repair)
    skel = skeletonize(mesh, samples=60)
    secs = skeleton_sections(mesh, skel)
    fld = ThicknessField(mesh, secs)
    rest = [b.points_mm for b in skel.branches]
    # bend the longest limb that ends in a tip: a finger of the hand, the lizard's head or tail
    limb = next(i for i, b in enumerate(skel.branches) if b.terminal)
    targets = [p.copy() for p in rest]
    targets[limb] = bent(rest[limb], 0.01)
    _, M, ts, _ = section_thickness(ElasticaThickness(modulus_mpa=5.0), secs, skel, targets)
    _, _, bi, _ = skel.points()
    on_limb = bi[secs.sample] == limb
    # (a rest limb curved out of the bending plane gets less than kappa: Eq. 13 takes unsigned angles)
    assert M[on_limb].max() > 0.001 and np.all(M[~on_limb] == 0)
    t = fld.solve(ts)
    assert ts.min() - 1e-9 <= t.min() and t.max() <= ts.max() + 1e-9
    grid = 128
    h = mesh.extents.max() / (grid - 1)
    res = hollow(mesh, np.maximum(t, 2.05 * h), grid=grid)
    rep = res.report
    assert rep["watertight"] and rep["self_intersections"] == 0 and rep["degenerate_faces"] == 0
    assert rep["inner_volume_mm3"] < 0 and rep["wall_error"]["median_cells"] < 0.1


def test_the_field_colours_are_matplotlibs_jet_without_importing_it():
    """design.field's own jet table equals matplotlib's to the bit, and so do the colours it gives."""
    import subprocess
    import sys

    import numpy as np
    from matplotlib import colormaps

    from design.field import _JET_LUT, colour_map

    jet = colormaps["jet"]
    np.testing.assert_array_equal(jet(np.arange(256)), _JET_LUT)  # integer input: the table entries
    rng = np.random.default_rng(0)
    t = np.concatenate([rng.uniform(1.0, 6.0, 50_000), np.linspace(1.0, 6.0, 2049)])
    x = (t - t.min()) / (t.max() - t.min())
    np.testing.assert_array_equal(colour_map(t), (jet(x) * 255).astype(np.uint8))
    np.testing.assert_array_equal(colour_map(np.full(3, 2.0)), (jet(np.full(3, 0.5)) * 255).astype(np.uint8))
    code = "import sys, design.field, numpy; design.field.colour_map(numpy.ones(3)); print('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"
