"""Rendered photos with ground truth, built straight from mechanics (no rig needed)."""

import numpy as np
import pytest

import mechanics
from rig.sim.render import RenderStyle, render_scene, scene_framing, scene_from_shape

MODULUS_MPA = 1500.0
FREE_LENGTH_MM = 90.0


def bent_scene(diameter_mm, thickness_mm, tip_deg, *, length_mm=FREE_LENGTH_MM):
    ei = MODULUS_MPA * float(mechanics.second_moment_mm4(diameter_mm, thickness_mm))
    force = float(mechanics.alpha_for_tip_angle(np.deg2rad(tip_deg))) * ei / length_mm**2
    shape = mechanics.shape_for_force(force, length_mm=length_mm, ei_nmm2=ei, n_points=801)
    return scene_from_shape(shape, diameter_mm=diameter_mm)


def render_case(diameter_mm, thickness_mm, tip_deg, *, seed=0, width_px=1500, height_px=1000, dist=(0, 0, 0, 0, 0),
                style=RenderStyle()):
    """(image, truth, camera) of one rendered photo."""
    scene = bent_scene(diameter_mm, thickness_mm, tip_deg)
    cam = scene_framing(scene, width_px=width_px, height_px=height_px, dist=dist)
    image, truth = render_scene(scene, cam, rng=np.random.default_rng(seed), style=style)
    return image, truth, cam


def centerline_rms_px(measured_px, truth_scene, cam):
    """RMS distance (px) from the measured centerline points to the true centerline (dense, projected)."""
    from scipy.spatial import cKDTree

    s = np.linspace(0, truth_scene.s_mm[-1], 20001)
    pts = np.column_stack([np.interp(s, truth_scene.s_mm, truth_scene.centerline_mm[:, 0]),
                           np.interp(s, truth_scene.s_mm, truth_scene.centerline_mm[:, 1])])
    d, _ = cKDTree(cam.project(pts)).query(measured_px)
    return float(np.sqrt(np.mean(d**2)))


@pytest.fixture(scope="session")
def straight_case():
    return render_case(10.0, 2.0, 0.0, seed=3)
