"""Design studio sessions: the fast field update, its flags and report, the binary frame, the design document."""

import copy
import hashlib
import json
import warnings

import numpy as np
import pytest

import mechanics

from design.field import ThicknessField, bending_metric, section_thickness, skeleton_sections
from design.hollow import capped_cylinder
from design.meshio import load_mesh
from design.models import Envelope, ExtrapolationWarning, LoadCase, ThicknessModel, train
from design.models.physics import ElasticaModel
from design.skeleton import Branch, Skeleton, skeletonize
from design.studio import (EXTRAPOLATES, SCHEMA, SOFT, STIFF, DesignDocumentError, DesignSession, Load,
                           decode_frame, design_document, mesh_sha256, read_design_document, skeleton_from_document)
from design.tube import design_tube
from tests.design.geometry_fixtures import MESHES, bent
from tests.design.models_fixtures import simulated


@pytest.fixture(scope="module")
def armadillo():
    mesh, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    skel = skeletonize(mesh, samples=60)
    return mesh, skel, DesignSession(mesh, skel, name="armadillo")


@pytest.fixture(scope="module")
def trained():
    """A real trained model, as the server loads them: the elastica fitted to a simulated campaign
    (D 6-14 mm, t 1-6 mm, bore >= 1 mm, F 0.373 N on 90 mm)."""
    sim = simulated()
    model = train(sim.frame, sim.metadata, method="elastica", cross_validated=False)
    assert isinstance(model, ThicknessModel)
    return model


def _quiet(f, *args):
    """f(*args) with the model's extrapolation warnings silenced (a test's own reference evaluations)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExtrapolationWarning)
        return f(*args)


def _narrow(*, modulus_mpa=12.5):
    """A real model class with a narrow printable range (walls 2-3 mm) and a campaign covering every D here."""
    env = Envelope(t_min_mm=2.0, t_max_mm=3.0, min_bore_mm=1.0, diameter_range_mm=(1.0, 60.0),
                   metric_range_per_mm=(1e-6, 1.0))
    return ElasticaModel(modulus_mpa=modulus_mpa, envelope=env, load_case=LoadCase(force_n=0.373, free_length_mm=90.0))


def _limbs(session):
    """(bent, pinned): the longest terminal branch with two sections or more, and the terminal branch owning the
    most vertices among those whose sections share no vertex with the first one's (so nothing of the bent limb
    reaches it but diffusion)."""
    vids = session.sections.vertex_ids
    terminal = [i for i, b in enumerate(session.skeleton.branches) if b.terminal]

    def verts(b):
        return set(np.concatenate([vids[k] for k in np.flatnonzero(session.section_branch == b)]).tolist())

    limb = next(b for b in terminal if np.sum(session.section_branch == b) >= 2)
    apart = [b for b in terminal if b != limb and np.any(session.section_branch == b) and not verts(b) & verts(limb)]
    pinned = max(apart, key=lambda b: int(np.sum(session.vertex_branch == b)))
    return limb, pinned


def test_mesh_hash_is_stable_and_sees_one_vertex_moved(armadillo):
    mesh, _, session = armadillo
    again, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=120.0)
    assert mesh_sha256(again) == mesh_sha256(mesh) == session.sha256
    expect = hashlib.sha256(np.asarray(mesh.vertices, "<f8").tobytes() + np.asarray(mesh.faces, "<i8").tobytes())
    assert session.sha256 == expect.hexdigest()
    moved = again.copy()
    v = moved.vertices.copy()
    v[17, 2] = np.nextafter(v[17, 2], np.inf)  # one ulp
    moved.vertices = v
    assert mesh_sha256(moved) != session.sha256
    swapped = again.copy()
    swapped.faces = np.asarray(again.faces)[[1, 0, *range(2, len(again.faces))]]
    assert mesh_sha256(swapped) != session.sha256
    other, _ = load_mesh(MESHES / "armadillo_5k.obj", scale_to=121.0)
    assert mesh_sha256(other) != session.sha256


def test_session_holds_the_sections_loops_and_owners(armadillo):
    mesh, skel, session = armadillo
    ref = skeleton_sections(mesh, skel)
    np.testing.assert_array_equal(session.sections.sample, ref.sample)
    np.testing.assert_array_equal(session.sections.diameter_mm, ref.diameter_mm)
    pts, nrm, bi, si = skel.points()
    np.testing.assert_array_equal(session.section_branch, bi[ref.sample])
    np.testing.assert_array_equal(session.section_point, si[ref.sample])
    assert len(session.section_loops) == session.n_sections
    for k, loop in enumerate(session.section_loops):
        s = ref.sample[k]
        n = nrm[s] / np.linalg.norm(nrm[s])
        assert loop.ndim == 3 and loop.shape[1:] == (2, 3) and len(loop) >= 3
        assert np.abs((loop - pts[s]) @ n).max() < 1e-9  # the loop lies in the section's plane
        # the loop's nearest point is at D / 2 from the skeleton point (D is twice that distance)
        assert np.linalg.norm(loop - pts[s], axis=2).min() >= ref.diameter_mm[k] / 2 - 1e-9
    vb = session.vertex_branch
    assert vb.shape == (len(mesh.vertices),)
    fixed = np.zeros(len(vb), bool)
    fixed[session.field.fixed] = True
    reach = {}
    for k, v in enumerate(ref.vertex_ids):
        for x in v.tolist():
            reach.setdefault(x, set()).add(int(session.section_branch[k]))
    # a vertex is a branch's own when only that branch's sections reach it; junction vertices are nobody's
    assert all(vb[x] == (next(iter(b)) if len(b) == 1 else -1) for x, b in reach.items())
    assert sum(len(b) > 1 for b in reach.values()) > 50 and sum(len(b) == 1 for b in reach.values()) > 50
    assert np.all(vb[~fixed] == -1)
    # winning_branch follows the min rule of the field: the winner's sections hold the fixed vertex's value,
    # which for a branch's own vertices is that branch
    rng = np.random.default_rng(4)
    walls = rng.uniform(1.0, 5.0, session.n_sections)
    win = session.winning_branch(walls)
    fixed_t = session.field.fixed_values(walls)
    for j, x in enumerate(session.field.fixed.tolist()):
        best = min(walls[k] for k, v in enumerate(ref.vertex_ids) if session.section_branch[k] == win[x] and x in v)
        assert best == fixed_t[j]
    assert np.all(win[~fixed] == -1) and np.all(win[fixed] >= 0)
    assert np.all(win[vb >= 0] == vb[vb >= 0])
    described = json.loads(json.dumps(session.describe(), allow_nan=False))
    assert len(described["vertex_branch"]) == len(vb) and len(described["sections"]) == session.n_sections
    assert described["branches"][0]["points_mm"] == skel.branches[0].points_mm.tolist()


def _solid_where_no_wall(model, D, ts):
    """design.field's walls with the studio's rule: no printable wall around the bore -> solid, t = D/2."""
    _, hi = model.thickness_bounds_mm(D)
    return np.where(hi < model.envelope.t_min_mm, D / 2, ts)


def test_rest_target_is_the_field_of_section_thickness(armadillo, trained):
    mesh, skel, session = armadillo
    rest = [b.points_mm for b in skel.branches]
    up = session.update(trained, session.targets_from({}))
    D, M, ts, notes = section_thickness(trained, session.sections, skel, rest)
    assert np.all(up.metric_per_mm == 0) and np.all(M == 0)
    ts = _solid_where_no_wall(trained, D, ts)
    assert np.sum(ts == D / 2) >= 1  # the Armadillo's claws have no printable wall: solid
    solid = [r for r in up.regions if r["kind"] == "solid"]
    assert solid and "printed solid" in solid[0]["message"]
    np.testing.assert_array_equal(up.section_thickness_mm, ts)
    np.testing.assert_array_equal(up.thickness_mm, ThicknessField(mesh, session.sections).solve(ts))
    assert up.warnings == notes and up.warnings  # collected (the floor of M lies below the campaign)
    assert up.legend_mm == (trained.envelope.t_min_mm, trained.envelope.t_max_mm)
    assert not np.any(up.section_flags & (SOFT | STIFF))  # nothing is asked to bend
    assert up.vertex_flags.dtype == np.uint8 and up.thickness_mm.dtype == np.float64


def test_bending_one_limb_thins_it_and_leaves_a_pinned_limb_bit_identical(armadillo, trained):
    mesh, skel, session = armadillo
    limb, pinned = _limbs(session)
    rest = session.update(trained, {})
    targets = session.targets_from({limb: bent(skel.branches[limb].points_mm, 0.01)})
    up = session.update(trained, {str(limb): targets[limb]})  # JSON-style keys are taken too
    on = session.section_branch == limb
    _, _, bi, si = skel.points()
    expect = bending_metric(skel.branches[limb].points_mm, targets[limb])[session.section_point[on]]
    np.testing.assert_allclose(up.metric_per_mm[on], expect, rtol=1e-12, atol=1e-15)
    assert np.all(up.metric_per_mm[~on] == 0) and np.all(up.metric_per_mm[on] > 0)
    assert up.metric_per_mm[on].max() > 0.003
    assert np.all(up.section_thickness_mm[on] <= rest.section_thickness_mm[on])
    assert np.any(up.section_thickness_mm[on] < rest.section_thickness_mm[on] - 0.1)
    np.testing.assert_array_equal(up.section_thickness_mm[~on], rest.section_thickness_mm[~on])
    D, _, ts, _ = section_thickness(trained, session.sections, skel, targets)
    np.testing.assert_allclose(up.thickness_mm, session.field.solve(_solid_where_no_wall(trained, D, ts)), rtol=1e-12)
    mine = session.vertex_branch == pinned
    assert mine.sum() >= 10
    assert np.array_equal(up.thickness_mm[mine], rest.thickness_mm[mine])
    # thinner walls on some sections can only thin the field (the harmonic map is monotone in its data)
    assert np.all(up.thickness_mm <= rest.thickness_mm + 1e-12)
    limb_v = np.flatnonzero(session.vertex_branch == limb)
    assert np.any(up.thickness_mm[limb_v] < rest.thickness_mm[limb_v] - 0.1)


def test_over_bent_limb_is_flagged_too_soft_with_the_ratio(armadillo):
    _, skel, session = armadillo
    limb, pinned = _limbs(session)
    model = _narrow()
    up = session.update(model, {limb: bent(skel.branches[limb].points_mm, 0.1)})
    on = session.section_branch == limb
    soft = (up.section_flags & SOFT) != 0
    assert np.all(soft == (on & (up.metric_per_mm > 0)))  # every bent section of the limb, nothing else
    lo, _ = model.thickness_bounds_mm(up.diameter_mm[soft])
    np.testing.assert_allclose(up.section_thickness_mm[soft],
                               _solid_where_no_wall(model, up.diameter_mm[soft], lo))
    ratio = up.metric_per_mm[soft] / _quiet(model.metric_per_mm, up.diameter_mm[soft], lo)
    np.testing.assert_allclose(up.section_by[soft], ratio, rtol=1e-12)
    assert np.all(ratio > 1.5)
    regions = [r for r in up.regions if r["kind"] == "too-soft"]
    assert regions and all(r["branch"] == limb for r in regions)
    assert sorted(k for r in regions for k in r["sections"]) == np.flatnonzero(soft).tolist()
    worst = max(regions, key=lambda r: r["worst"])
    assert worst["worst"] == pytest.approx(ratio.max()) and worst["worst"] > 1
    assert f"branch {limb}, section" in worst["message"] and f"{worst['worst']:.3g}x softer" in worst["message"]
    assert "mm at D" in worst["message"]
    assert not any(r["kind"] == "too-stiff" for r in up.regions)  # the unbent rest is not "too stiff"
    # per vertex: the limb's own vertices carry the bit, the pinned limb's never do
    only_limb = np.ones(len(session.vertex_branch), bool)
    for k, v in enumerate(session.sections.vertex_ids):
        if not soft[k]:
            only_limb[v] = False
    marked = (up.vertex_flags & SOFT) != 0
    assert np.all(marked[(session.vertex_branch == limb) & only_limb])
    assert not np.any(marked[session.vertex_branch == pinned])
    assert not np.any(up.vertex_flags & STIFF)


@pytest.mark.parametrize("bound,factor,flagged", [("soft", 1.005, False), ("soft", 1.02, True),
                                                  ("stiff", 0.995, False), ("stiff", 0.98, True)])
def test_flags_start_one_percent_beyond_the_printable_range(tube, bound, factor, flagged):
    """On the tube an arc asks every section for M = its curvature exactly: put it just inside and just past
    what the thinnest (or thickest) wall gives."""
    model = _narrow()
    d = tube.sections.diameter_mm[:1]
    lo, hi = model.thickness_bounds_mm(d)
    kappa = factor * float(model.metric_per_mm(d, lo if bound == "soft" else hi)[0])
    s = tube.skeleton.branches[0].points_mm[:, 2]
    arc = np.c_[-(1 - np.cos(kappa * s)) / kappa, 0 * s, np.sin(kappa * s) / kappa]
    up = tube.update(model, [arc])
    np.testing.assert_allclose(up.metric_per_mm, kappa, rtol=1e-9)
    bit = SOFT if bound == "soft" else STIFF
    assert np.all(up.section_flags == (bit if flagged else 0))
    if flagged:
        np.testing.assert_allclose(up.section_by, factor if bound == "soft" else 1 / factor, rtol=1e-6)
        assert [r["sections"] for r in up.regions] == [list(range(tube.n_sections))]
        assert up.regions[0]["kind"] == f"too-{bound}" and up.regions[0]["branch"] == 0
        assert up.regions[0]["message"].startswith(f"branch 0, sections 0-{tube.n_sections - 1}: asks for a wall")
    else:
        assert np.all(up.section_by == 1.0) and up.regions == []
    np.testing.assert_allclose(up.section_thickness_mm, float((lo if bound == "soft" else hi)[0]), atol=0.01)


def test_slight_bend_of_a_soft_material_is_flagged_too_stiff(armadillo):
    _, skel, session = armadillo
    limb, _ = _limbs(session)
    model = _narrow(modulus_mpa=0.05)
    up = session.update(model, {limb: bent(skel.branches[limb].points_mm, 0.0005)})
    stiff = (up.section_flags & STIFF) != 0
    on = session.section_branch == limb
    assert np.any(stiff) and np.all(on[stiff])
    _, hi = model.thickness_bounds_mm(up.diameter_mm[stiff])
    np.testing.assert_allclose(up.section_by[stiff],
                               _quiet(model.metric_per_mm, up.diameter_mm[stiff], hi) / up.metric_per_mm[stiff],
                               rtol=1e-12)
    region = next(r for r in up.regions if r["kind"] == "too-stiff")
    assert region["branch"] == limb and "stiffer than the thickest printable" in region["message"]


def test_diameters_outside_the_campaign_extrapolate(armadillo, trained):
    _, _, session = armadillo
    up = session.update(trained, {})
    d0, d1 = trained.envelope.diameter_range_mm
    d = up.diameter_mm
    outside = (d < d0) | (d > d1)
    assert outside.any() and (~outside).any()  # the 120 mm Armadillo spans 2-38 mm
    np.testing.assert_array_equal((up.section_flags & EXTRAPOLATES) != 0, outside)
    np.testing.assert_allclose(up.section_by[outside], np.maximum(d / d1, d0 / d)[outside])
    assert np.all(up.section_by[~outside] == 1.0)
    msgs = [r["message"] for r in up.regions if r["kind"] == "extrapolates"]
    assert msgs
    # each run of sections names its worst one; the skeleton (MSLS, not deterministic) decides whether the
    # widest section shares a run with a thin tip, so look up the run that holds it
    big = int(np.argmax(d))
    reg = next(r for r in up.regions if r["kind"] == "extrapolates" and big in r["sections"])
    w = max(reg["sections"], key=lambda k: up.section_by[k])
    assert reg["worst"] == pytest.approx(up.section_by[w]) and up.section_by[w] >= d[big] / d1
    assert f"D {d[w]:.1f} mm lies {up.section_by[w]:.3g}x outside the campaign's diameters 6-14 mm" in reg["message"]
    assert np.any(up.vertex_flags & EXTRAPOLATES)


def _tube_session(n_samples):
    """A 10 mm tube clamped over its first 10 mm (z = -10..0), 90 mm free, with a one-branch skeleton of
    ``n_samples`` on its axis."""
    mesh = capped_cylinder(diameter_mm=10.0, length_mm=100.0, rings=101, segments=96)
    mesh.apply_translation([0.0, 0.0, -10.0])
    z = np.linspace(0.0, 90.0, n_samples)
    axis = Branch(points_mm=np.c_[0 * z, 0 * z, z], normals=np.tile([0.0, 0.0, 1.0], (len(z), 1)), start_node=0,
                  end_node=1, terminal=True)
    return DesignSession(mesh, Skeleton(branches=(axis,), nodes_mm=np.array([[0.0, 0, 0], [0, 0, 90]])))


@pytest.fixture(scope="module")
def tube():
    return _tube_session(31)


def _arc(turn_deg, s):
    k = np.deg2rad(turn_deg) / 90.0
    return np.c_[np.sin(k * s) / k, (1 - np.cos(k * s)) / k]  # clamp frame: x along the tube, y the deflection


def test_load_aware_wall_is_design_tubes_for_a_tip_loaded_arc(tube, trained):
    s = tube.skeleton.branches[0].points_mm[:, 2]
    xy = _arc(20.0, s)
    target = [np.c_[-xy[:, 1], 0 * s, xy[:, 0]]]  # bends toward -x; the rig's force pushes the tip that way
    load = Load(branch=0, force_n=[-trained.force_n, 0.0, 0.0])
    up = tube.update(trained, target, method="load-aware", loads=[load])
    d_sec = float(tube.sections.diameter_mm[0])  # 9.995 mm: the inscribed circle of the 96-gon
    assert np.allclose(tube.sections.diameter_mm, d_sec)
    ref = design_tube(trained, _arc(20.0, np.linspace(0.0, 90.0, 200)), diameter_mm=d_sec, length_mm=100.0,
                      method="load-aware")
    s_sec = s[tube.section_point]
    wall = np.interp(s_sec, ref.s_mm, ref.thickness_mm)
    lo, hi = trained.thickness_bounds_mm(d_sec)
    inside = (wall > lo + 1e-6) & (wall < hi - 1e-6)
    assert inside.sum() >= 5
    # the same wall where the range allows it (tube's fitted curve and 91 stations vs 31 exact samples)
    np.testing.assert_allclose(up.section_thickness_mm[inside], wall[inside], atol=0.01)
    np.testing.assert_allclose(up.section_thickness_mm, wall, atol=0.05)
    # the moment is that of the tip force along the target shape, F (x_tip - x)
    np.testing.assert_allclose(up.section_moment_n_mm, trained.force_n * (xy[-1, 0] - xy[tube.section_point, 0]),
                               rtol=1e-12, atol=1e-12)
    # and the same shortfalls: too stiff at the clamp, too soft toward the tip, by the same factor
    for sf in ref.shortfalls:
        bit = STIFF if sf.kind == "too-stiff" else SOFT
        deep = (s_sec > sf.s_start_mm + 3.0) & (s_sec < sf.s_end_mm - 3.0)
        assert deep.any() and np.all(up.section_flags[deep] & bit)
        region = next(r for r in up.regions if r["kind"] == sf.kind)
        assert region["worst"] == pytest.approx(sf.worst_ratio, rel=0.05)
        assert "0.373 N tip load" in region["message"]
    assert {sf.kind for sf in ref.shortfalls} == {"too-stiff", "too-soft"}
    # toward the tip the moment no longer determines the wall: held, and not reported
    m = up.section_moment_n_mm
    tip = m <= 0.03 * m.max()
    assert tip.sum() >= 1 and not np.any(up.section_flags[tip] & (SOFT | STIFF))
    # the paper's local method ignores the load: one wall all along a constant-curvature arc
    local = tube.update(trained, target)
    assert np.ptp(local.section_thickness_mm) < 1e-9 and np.ptp(up.section_thickness_mm) > 2.0


@pytest.mark.parametrize("n_samples", [31, 91])
def test_load_aware_recovers_the_wall_of_a_uniform_elastica(tube, trained, n_samples):
    """Closed loop: the shape a uniform 1.8 mm tube takes under the model's own load case asks for 1.8 mm back,
    up to the tip, where the moment vanishes and the last determined wall is held: on the finer skeleton a
    kink at the tip (a dragged point) would ask for the thinnest wall there, and is not heard."""
    session = tube if n_samples == 31 else _tube_session(n_samples)
    d = float(session.sections.diameter_mm[0])
    ei = float(trained.effective_modulus_mpa(d, 1.8) * mechanics.second_moment_mm4(d, 1.8))
    shape = mechanics.shape_for_force(trained.force_n, length_mm=trained.free_length_mm, ei_nmm2=ei,
                                      n_points=n_samples)
    xy = shape.points_mm()
    target = np.c_[-xy[:, 1], 0 * xy[:, 0], xy[:, 0]]
    if n_samples == 91:
        target[-1, 1] += 0.3  # out of the plane: the tip's x, and so every moment, stays as it was
    load = Load(0, [-trained.force_n, 0.0, 0.0])
    up = session.update(trained, [target], method="load-aware", loads=[load])
    np.testing.assert_allclose(up.section_thickness_mm, 1.8, atol=0.03)
    assert not np.any(up.section_flags)
    if n_samples == 91:
        m = up.section_moment_n_mm
        assert np.sum(m <= 0.03 * m.max()) >= 3  # the held stretch
        assert up.metric_per_mm[-2] > 10 * up.metric_per_mm[-5]  # the kink's ask
    # the paper's local method asks the model for M = phi / L of uniform tubes: the same tube only on average
    local = session.update(trained, [target])
    assert np.ptp(local.section_thickness_mm) > 1.0


def test_only_the_bending_part_of_the_moment_counts(tube, trained):
    """A force out of the plane of a quarter circle twists the limb as well as bending it; the twist is left out."""
    s = tube.skeleton.branches[0].points_mm[:, 2]
    k = np.deg2rad(90.0) / 90.0
    arc = np.c_[(1 - np.cos(k * s)) / k, 0 * s, np.sin(k * s) / k]
    force = np.array([0.0, 0.3, 0.0])
    up = tube.update(trained, [arc], method="load-aware", loads=[Load(0, force)])
    i = tube.section_point
    full = np.cross(arc[-1] - arc[i], force)
    tangent = np.c_[np.sin(k * s), 0 * s, np.cos(k * s)][i]  # exact: the arc's unit tangent
    bending = np.linalg.norm(full - np.einsum("ij,ij->i", full, tangent)[:, None] * tangent, axis=1)
    inner = (i > 0) & (i < len(s) - 1)  # (the end samples take one-sided tangents)
    np.testing.assert_allclose(up.section_moment_n_mm[inner], bending[inner], rtol=1e-9, atol=1e-12)
    twisted = inner & (np.linalg.norm(full, axis=1) > 1.05 * bending)
    assert twisted.sum() > 10


def test_a_loaded_limb_kept_straight_is_too_stiff_and_an_axial_load_bends_nothing(tube, trained):
    rest = tube.rest_targets()
    up = tube.update(trained, rest, method="load-aware", loads=[{"branch": 0, "force_n": [0.0, 0.4, 0.0]}])
    stiff = (up.section_flags & STIFF) != 0
    assert stiff[:-3].all() and np.all(up.section_by[stiff] > 10)  # all but the tip, where the moment vanishes
    # asking the model for the stiffest tube it has: outside a campaign of soft tubes only, which a straight
    # target alone never asks
    env = Envelope(t_min_mm=1.0, t_max_mm=6.0, min_bore_mm=1.0, diameter_range_mm=(6.0, 14.0),
                   metric_range_per_mm=(0.01, 0.02))
    soft_campaign = ElasticaModel(modulus_mpa=12.5, envelope=env, load_case=LoadCase(0.373, 90.0))
    loaded = tube.update(soft_campaign, rest, method="load-aware", loads=[Load(0, [0.0, 0.4, 0.0])])
    assert np.all(loaded.section_flags[stiff] & EXTRAPOLATES)
    assert not np.any(tube.update(soft_campaign, rest).section_flags)
    axial = tube.update(trained, rest, method="load-aware", loads=[Load(0, [0.0, 0.0, -0.4])])
    assert any("no bending moment" in w for w in axial.warnings)
    np.testing.assert_array_equal(axial.section_thickness_mm, tube.update(trained, rest).section_thickness_mm)


def test_targets_and_loads_are_checked(armadillo, trained):
    _, skel, session = armadillo
    n = len(skel.branches[3].points_mm)
    with pytest.raises(ValueError, match=rf"branch 3: the target must be \({n}, 3\) positions"):
        session.targets_from({3: np.zeros((n + 1, 3))})
    bad = skel.branches[3].points_mm.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="branch 3: the target holds non-finite"):
        session.targets_from({3: bad})
    with pytest.raises(ValueError, match=f"branch {len(skel.branches)} does not exist"):
        session.targets_from({len(skel.branches): bad})
    with pytest.raises(ValueError, match="not a branch index"):
        session.targets_from({"arm": bad})
    with pytest.raises(ValueError, match="unknown method"):
        session.update(trained, {}, method="paper")
    with pytest.raises(ValueError, match="is 0 N"):
        Load(1, [0, 0, 0])
    with pytest.raises(ValueError, match="does not exist"):
        session.update(trained, {}, method="load-aware", loads=[Load(99, [0, 0, 1])])
    with pytest.raises(ValueError, match="need a target for each"):
        session.update(trained, session.rest_targets()[:-1])


def test_frame_round_trip(armadillo, trained):
    _, skel, session = armadillo
    limb, _ = _limbs(session)
    up = session.update(_narrow(), {limb: bent(skel.branches[limb].points_mm, 0.05)})
    for seq in (1, 12, 123, 1234):  # headers of four lengths: the padding is needed by some of them
        frame = up.to_bytes(seq)
        (n_head,) = np.frombuffer(frame[:4], "<u4")
        assert n_head % 4 == 0 and len(frame) == 4 + n_head + 5 * len(up.thickness_mm)
        text = frame[4:4 + n_head]
        assert len(text) - len(text.rstrip(b" ")) < 4 and json.loads(text)["seq"] == seq
    frame = up.to_bytes(12)
    (n_head,) = np.frombuffer(frame[:4], "<u4")
    header, t, flags = decode_frame(frame)
    assert header == json.loads(json.dumps(up.header(12), allow_nan=False))
    assert header["seq"] == 12 and header["regions"] == up.regions and header["legend_mm"] == [2.0, 3.0]
    assert header["thickness_mm"] == {"min": up.thickness_mm.min(), "max": up.thickness_mm.max()}
    assert [s["flags"] for s in header["sections"]] == up.section_flags.tolist()
    assert [s["branch"] for s in header["sections"]] == session.section_branch.tolist()
    assert t.dtype == np.float32 and np.array_equal(t, up.thickness_mm.astype(np.float32))
    assert np.array_equal(flags, up.vertex_flags) and np.any(flags & SOFT)
    with pytest.raises(ValueError, match="not a field frame"):
        decode_frame(frame[:-1])
    with pytest.raises(ValueError, match="multiple of 4"):
        decode_frame(np.uint32(n_head - 1).tobytes() + frame[4:])
    with pytest.raises(ValueError, match="not JSON"):
        decode_frame(frame[:4] + b"[" + frame[5:])


def _document(session, model, skel, limb):
    targets = session.targets_from({limb: bent(skel.branches[limb].points_mm, 0.01)})
    loads = [Load(limb, [0.0, 0.0, -0.3])]
    doc = design_document(session, mesh_name="armadillo", targets=targets, loads=loads, free_branches=[limb, 0],
                          model_id="tpu-a", model=model, model_sha256="ab" * 32, method="load-aware", scale=120.0)
    return json.loads(json.dumps(doc, allow_nan=False)), targets, loads


def test_design_document_round_trip(armadillo, trained):
    _, skel, session = armadillo
    limb, _ = _limbs(session)
    doc, targets, loads = _document(session, trained, skel, limb)
    assert doc["schema"] == SCHEMA and doc["software"].startswith("bendlab ") and doc["created"].endswith("+00:00")
    assert doc["mesh"] == {"name": "armadillo", "sha256": session.sha256, "scale": 120.0,
                           "vertices": len(session.mesh.vertices), "faces": len(session.mesh.faces)}
    assert doc["model"] == {"id": "tpu-a", "sha256": "ab" * 32, "method": "elastica", "force_n": trained.force_n,
                            "free_length_mm": trained.free_length_mm}
    back = read_design_document(doc, session)
    assert back["method"] == "load-aware" and back["model_id"] == "tpu-a" and back["model_sha256"] == "ab" * 32
    assert back["free_branches"] == sorted([limb, 0]) and back["loads"] == loads
    assert all(np.array_equal(a, b) for a, b in zip(back["targets"], targets))
    first = session.update(trained, targets, method="load-aware", loads=loads)
    again = session.update(trained, back["targets"], method=back["method"], loads=back["loads"])
    np.testing.assert_array_equal(again.thickness_mm, first.thickness_mm)
    assert doc["thickness_mm"] == {"min": first.thickness_mm.min(), "max": first.thickness_mm.max()}
    # the document carries the rest skeleton it was made on, to reopen the mesh with it
    skel_back = skeleton_from_document(doc)
    assert all(np.array_equal(a.points_mm, b.points_mm) for a, b in zip(skel_back.branches, skel.branches))


def test_design_document_refusals(armadillo, tube, trained):
    _, skel, session = armadillo
    limb, _ = _limbs(session)
    doc, _, _ = _document(session, trained, skel, limb)

    def refused(change, match, where=session):
        bad = copy.deepcopy(doc)
        change(bad)
        with pytest.raises(DesignDocumentError, match=match):
            read_design_document(bad, where)

    refused(lambda d: d.update(schema="bendlab.studio-design/2"), "schema must be 'bendlab.studio-design/1'")
    with pytest.raises(DesignDocumentError, match="for mesh 'armadillo' sha256 " + session.sha256[:12]
                       + r"\.\.\., this is sha256 " + tube.sha256[:12]):
        read_design_document(doc, tube)
    refused(lambda d: d["skeleton"]["branches"].pop(), "branches, this session's")
    refused(lambda d: [d["skeleton"]["branches"][2][k].pop() for k in ("points_mm", "normals")],
            "branch 2 has \\d+ points")
    refused(lambda d: d["skeleton"]["branches"][1]["points_mm"][0].__setitem__(0, 0.1 + d["skeleton"]["branches"][1]
                                                                                ["points_mm"][0][0]),
            "branch 1 lies up to 0.1 mm")
    refused(lambda d: d["targets"].pop(), "targets must be a list of")
    refused(lambda d: d["targets"][limb].pop(), f"branch {limb}: the target must be")
    refused(lambda d: d["loads"].append({"branch": 99, "force_n": [0, 0, 1]}), "branch 99 does not exist")
    refused(lambda d: d["loads"].append({"branch": 0}), "a load must be")
    refused(lambda d: d.update(method="paper"), "method must be one of")
    refused(lambda d: d.update(free_branches=[99]), "free branches \\[99\\] do not exist")
    refused(lambda d: d.pop("model"), "names no model")
