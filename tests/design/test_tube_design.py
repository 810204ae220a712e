import numpy as np
import pytest

import mechanics as m
from design.curves import fit_curve, y_deviation_mm
from design.tube import design_tube
from tests.design.closed_loop_models import PhysicsModel


def _target_from_wall(model, wall, diameter=10.0):
    s = np.linspace(0, model.free_length_mm, 181)
    ei = model.e * m.second_moment_mm4(diameter, wall(s))
    return m.shape_varying_section((s, ei), length_mm=model.free_length_mm, force_n=model.force_n).points_mm()


def test_fit_curve_recovers_an_elastica():
    sh = m.shape_for_force(0.373, length_mm=90, ei_nmm2=12 * m.second_moment_mm4(8, 1.5), n_points=120)
    c = fit_curve(sh.points_mm(), order=8)
    assert c.length_mm == pytest.approx(90, rel=1e-4)
    np.testing.assert_allclose(c.theta_rad(sh.s_mm), sh.theta_rad, atol=2e-3)
    np.testing.assert_allclose(c.xy_mm(sh.s_mm), sh.points_mm(), atol=0.02)


def test_load_aware_recovers_a_reachable_wall():
    model = PhysicsModel()

    def wall(s):
        return 1.5 + 1.5 * s / 90.0

    target = _target_from_wall(model, wall)
    d = design_tube(model, target, diameter_mm=10.0, method="load-aware")
    assert not d.shortfalls
    inner = d.s_mm < 75
    np.testing.assert_allclose(d.thickness_mm[inner], wall(d.s_mm[inner]), atol=0.08)
    assert d.predicted_max_deviation_pct < 0.1


def test_paper_method_misses_what_load_aware_meets():
    model = PhysicsModel()
    target = _target_from_wall(model, lambda s: np.full_like(s, 1.8))
    paper = design_tube(model, target, diameter_mm=10.0, method="paper")
    aware = design_tube(model, target, diameter_mm=10.0, method="load-aware")
    assert aware.predicted_max_deviation_pct < 0.1
    assert paper.predicted_max_deviation_pct > 5 * aware.predicted_max_deviation_pct


def test_unreachable_target_is_reported_not_clipped_silently():
    model = PhysicsModel()
    # a circular arc turning 80 degrees: constant curvature needs a stiffness that vanishes at the tip
    s = np.linspace(0, 90, 100)
    k = np.deg2rad(80) / 90
    arc = np.column_stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k])
    d = design_tube(model, arc, diameter_mm=10.0, method="load-aware")
    assert any(sf.kind == "too-soft" for sf in d.shortfalls)
    js = d.to_json_dict()
    assert js["reachable"] is False and "softer than the thinnest" in js["shortfalls"][0]["message"]
    # far too straight for a 6 mm tube
    stiff = np.column_stack([s, 1e-4 * s**2])
    d2 = design_tube(model, stiff, diameter_mm=6.0, method="paper")
    assert any(sf.kind == "too-stiff" for sf in d2.shortfalls)


def test_target_of_wrong_length_is_refused():
    with pytest.raises(ValueError, match="free length"):
        design_tube(PhysicsModel(), np.column_stack([np.linspace(0, 60, 20), np.zeros(20)]), diameter_mm=10)


def test_y_deviation_same_x():
    x = np.linspace(0, 80, 50)
    x_dev, dy = y_deviation_mm(np.column_stack([x, x * 0.1 + 1]), np.column_stack([x, x * 0.1]))
    np.testing.assert_allclose(dy, 1.0)


def test_verify_passes_the_design_and_flags_a_different_tube(tmp_path):
    from design.verify import plot_verification, verify_centerline

    model = PhysicsModel()
    target = _target_from_wall(model, lambda s: np.full_like(s, 1.8))
    # the "measured" curve: the same tube seen with a 0.5 degree seating error and noise
    rng = np.random.default_rng(3)
    rot = np.deg2rad(0.5)
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    measured = target @ r.T + rng.normal(0, 0.02, target.shape)
    measured[0] = 0
    v = verify_centerline(measured, target, free_length_mm=90, diameter_mm=10, measured_diameter_mm=10.05)
    assert v.passed and v.max_deviation_pct < 0.2
    assert abs(v.clamp_rotation_deg + 0.5) < 0.2
    plot_verification(tmp_path / "v.png", designed_mm=target, measured_mm=measured, verification=v)
    assert (tmp_path / "v.png").stat().st_size > 1000
    # a stiffer tube (wall 3 mm) bends less: fails on deviation
    other = _target_from_wall(model, lambda s: np.full_like(s, 3.0))
    v2 = verify_centerline(other, target, free_length_mm=90)
    assert not v2.passed and v2.max_deviation_pct > 1.5
    # the right curve but a different diameter, and a shorter tube: flagged
    v3 = verify_centerline(measured, target, free_length_mm=90, diameter_mm=10, measured_diameter_mm=8.0)
    assert not v3.passed and "different tube" in v3.problems[0]
    short = measured[: len(measured) * 2 // 3]
    v4 = verify_centerline(short, target, free_length_mm=90)
    assert not v4.passed and any("long" in p for p in v4.problems)
