"""Skeletons of the paper's free-form models: the expected branches, and skel.json / target.json I/O."""

import json

import numpy as np
import pytest

from design.meshio import load_mesh
from design.skeleton import SkeletonError, load_skeleton, load_target, save_skeleton, skeletonize
from tests.design.geometry_fixtures import MESHES


@pytest.fixture(scope="module")
def armadillo():
    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    return mesh, skeletonize(mesh, samples=60)


def _junction_groups(skel, min_tips, max_len_mm=25.0, palm_mm=12.0):
    """Junctions with at least ``min_tips`` short terminal branches (claws, toes, fingers) hanging from them.

    Returns the groups' first junctions and every junction of the groups.  Junctions joined by a
    non-terminal branch shorter than ``palm_mm`` count as one:
    MSLS's threads race on one random stream, and in about one run in five a hand's claws hang from two
    junctions 7-10 mm apart across the palm instead of from one.
    """
    from collections import Counter

    parent = {}

    def find(n):
        while parent.get(n, n) != n:
            n = parent[n]
        return n

    for b in skel.branches:
        if not b.terminal and b.length_mm < palm_mm:
            parent[find(b.end_node)] = find(b.start_node)
    c = Counter(find(b.start_node) for b in skel.branches if b.terminal and b.length_mm < max_len_mm)
    roots = [n for n, k in c.items() if k >= min_tips]
    members = {n for b in skel.branches for n in (b.start_node, b.end_node) if find(n) in roots}
    return roots, members


def test_armadillo_has_arms_legs_head_and_tail(armadillo):
    mesh, skel = armadillo
    lo, hi = mesh.bounds
    # four limbs end in clawed hands and feet: four junctions with >= 3 claws each
    groups, members = _junction_groups(skel, 3)
    assert len(groups) == 4
    pos = skel.nodes_mm[groups]
    # two high (hands) and two low (feet), one on each side of the body each
    y = (pos[:, 1] - lo[1]) / (hi[1] - lo[1])
    assert (y > 0.6).sum() == 2 and (y < 0.2).sum() == 2
    cx = 0.5 * (lo[0] + hi[0])
    for sel in (y > 0.6, y < 0.2):
        assert np.sign(pos[sel, 0] - cx).tolist() in ([1.0, -1.0], [-1.0, 1.0])
    # the limbs themselves are long branches from the body to those junctions
    limbs = [b for b in skel.branches if (b.end_node in members) != (b.start_node in members)]
    assert len(limbs) >= 4 and min(b.length_mm for b in limbs[:4]) > 30.0
    # head, ears and tail: long branches ending in a tip, hanging from the body rather than a hand or foot
    body = [b for b in skel.branches if b.terminal and b.length_mm > 30.0 and b.start_node not in members]
    assert len(body) >= 3
    # every sample is inside the mesh and its plane normal is a unit tangent
    import igl

    pts, nrm, bi, si = skel.points()
    # samples lie inside the mesh, but for smoothed chords cutting a curved thin claw by about a millimetre
    tip = np.array([skel.branches[b].terminal and i == len(skel.branches[b].points_mm) - 1 for b, i in zip(bi, si)])
    d = igl.signed_distance(pts[~tip], np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))[0]
    assert np.mean(d < 0) > 0.85 and d.max() < 2.0
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0)


def test_hand_has_five_fingers_and_a_wrist():
    mesh, _ = load_mesh(MESHES / "hand_10k.obj", scale_to=120.0)
    skel = skeletonize(mesh, samples=60)
    tips = [b for b in skel.branches if b.terminal]
    assert len(tips) == 6  # five fingers and the wrist
    fingers = sorted(b.length_mm for b in tips)
    assert fingers[0] > 25.0


def test_lizard_has_four_legs_head_and_tail():
    mesh, _ = load_mesh(MESHES / "lizard_12k.obj", scale_to=120.0, repair=True)
    skel = skeletonize(mesh, samples=80)
    feet, _ = _junction_groups(skel, 3)  # toes
    assert len(feet) == 4
    long_tips = [b for b in skel.branches if b.terminal and b.length_mm > 50.0]
    assert len(long_tips) == 2  # head and tail


def test_skeleton_json_round_trip_and_targets(armadillo, tmp_path):
    _, skel = armadillo
    path = tmp_path / "skel.json"
    save_skeleton(skel, path)
    back = load_skeleton(path)
    assert len(back.branches) == len(skel.branches)
    np.testing.assert_allclose(back.branches[0].points_mm, skel.branches[0].points_mm)
    # a target gives per-sample points for one branch, and a curve (resampled) for another
    b0, b1 = skel.branches[0].points_mm, skel.branches[1].points_mm
    target = {"schema": "bendlab.skeleton-target/1",
              "branches": {"0": (b0 + [0, 0, 5.0]).tolist(), "1": [b1[0].tolist(), b1[-1].tolist()]}}
    tpath = tmp_path / "target.json"
    tpath.write_text(json.dumps(target))
    tg = load_target(tpath, back)
    np.testing.assert_allclose(tg[0], b0 + [0, 0, 5.0])
    assert tg[1].shape == b1.shape and np.allclose(tg[1][0], b1[0]) and np.allclose(tg[1][-1], b1[-1])
    np.testing.assert_allclose(tg[2], skel.branches[2].points_mm)
    tpath.write_text(json.dumps({"schema": "bendlab.skeleton-target/1", "branches": {"99": [[0, 0, 0]] * 3}}))
    with pytest.raises(SkeletonError, match="branch 99 does not exist"):
        load_target(tpath, back)
    tpath.write_text("{}")
    with pytest.raises(SkeletonError, match="schema"):
        load_target(tpath, back)


def test_known_shapes_a_rod_and_a_ring():
    import trimesh

    from design.hollow import capped_cylinder

    rod = skeletonize(capped_cylinder(diameter_mm=10.0, length_mm=100.0, rings=101, segments=32))
    assert len(rod.branches) == 1 and rod.branches[0].terminal
    p = rod.branches[0].points_mm
    assert np.abs(p[:, :2]).max() < 1.0  # on the axis
    assert 85.0 < rod.branches[0].length_mm <= 100.0
    np.testing.assert_allclose(np.abs(rod.branches[0].normals[:, 2]), 1.0, atol=0.05)
    ring = skeletonize(trimesh.creation.annulus(r_min=20.0, r_max=30.0, height=10.0, sections=64)
                       .subdivide().subdivide())
    assert len(ring.branches) == 1
    b = ring.branches[0]
    assert b.start_node == b.end_node and not b.terminal  # a closed loop
    assert b.length_mm == pytest.approx(2 * np.pi * 25.0, rel=0.05)
