"""Virtual cross-sections and exact material section properties."""

import numpy as np
import pytest
import trimesh

import mechanics
from design.sections import cross_section, plane_segments, section_profile


def _annulus(r_in, r_out, height=40.0, sections=720):
    return trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height, sections=sections)


def test_profile_of_an_annulus_is_the_tube_formula():
    tube = _annulus(3.0, 5.0)
    D, I = section_profile(tube, origin=(0, 0, -20), direction=(0, 0, 1), s_mm=np.array([5.0, 20.0, 35.0]))
    np.testing.assert_allclose(D, 10.0, rtol=1e-4)
    np.testing.assert_allclose(I, mechanics.second_moment_mm4(10.0, 2.0), rtol=1e-4)


def test_profile_uses_the_centroidal_axis_and_bend_direction():
    # a 4 x 10 mm rectangle bar off the axis: I about its own centroid, 10 mm side along the bend
    bar = trimesh.creation.box(extents=(4.0, 10.0, 30.0))
    bar.apply_translation((7.0, -3.0, 0.0))
    _, i_y = section_profile(bar, origin=(0, 0, -15), direction=(0, 0, 1), s_mm=15.0, bend_direction=(0, 1, 0))
    d_x, i_x = section_profile(bar, origin=(0, 0, -15), direction=(0, 0, 1), s_mm=15.0, bend_direction=(1, 0, 0))
    assert i_y == pytest.approx(4.0 * 10.0**3 / 12)
    assert i_x == pytest.approx(10.0 * 4.0**3 / 12)
    assert d_x == pytest.approx(4.0)


def test_profile_outside_the_mesh_is_nan():
    tube = _annulus(3.0, 5.0)
    D, I = section_profile(tube, origin=(0, 0, -20), direction=(0, 0, 1), s_mm=np.array([-5.0, 10.0]))
    assert np.isnan(D[0]) and np.isnan(I[0]) and np.isfinite(I[1])


def test_segments_are_oriented_with_material_on_the_left():
    box = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    seg, _, _ = plane_segments(box.vertices, box.faces, origin=(0, 0, 0.3), normal=(0, 0, 1))
    cross = seg[:, 0, 0] * seg[:, 1, 1] - seg[:, 1, 0] * seg[:, 0, 1]
    assert 0.5 * cross.sum() == pytest.approx(100.0)


def test_cross_section_keeps_the_loop_around_the_point():
    # two parallel rods cut by one plane: only the loop around the point counts
    a = trimesh.creation.cylinder(radius=4.0, height=30.0, sections=256)
    b = trimesh.creation.cylinder(radius=2.0, height=30.0, sections=256)
    b.apply_translation((15.0, 0, 0))
    both = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + len(a.vertices)]),
                           process=False)
    sec = cross_section(both, point=(1.0, 0, 0), normal=(0, 0, 1))
    assert sec.contains_point
    assert sec.diameter_mm == pytest.approx(2 * 3.0, abs=1e-3)  # 2 x distance to the nearest side
    assert np.all(np.abs(sec.loop_mm[..., 0]) <= 4.0 + 1e-9)
    sec_b = cross_section(both, point=(15.0, 0, 0), normal=(0, 0, 1))
    assert sec_b.diameter_mm == pytest.approx(4.0, abs=1e-3)
    assert np.all(sec_b.face_ids >= len(a.faces))
