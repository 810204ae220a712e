"""Tube mechanics shared by the simulator, the design package and verification.

Everything here is plain physics over arrays: section properties of hollow tubes, the large-deflection
elastica of an end-loaded cantilever (uniform and varying section), and linear viscoelastic relaxation.
Units throughout: mm, N, MPa (= N/mm^2), s; angles in radians.  This package imports nothing else of ours.
"""

from mechanics.section import area_mm2, bore_mm, second_moment_mm4, thickness_for_second_moment
from mechanics.elastica import (
    ElasticaShape,
    alpha_for_tip_angle,
    deflection_for_force,
    euler_bernoulli_deflection,
    euler_bernoulli_tip_angle,
    force_for_deflection,
    shape_for_force,
    tip_angle_for_alpha,
    tip_state_for_alpha,
)
from mechanics.tube import Tube
from mechanics.varying import shape_varying_section
from mechanics.viscoelastic import Prony, QLVForce

__all__ = [
    "ElasticaShape",
    "Tube",
    "Prony",
    "QLVForce",
    "alpha_for_tip_angle",
    "area_mm2",
    "bore_mm",
    "deflection_for_force",
    "euler_bernoulli_deflection",
    "euler_bernoulli_tip_angle",
    "force_for_deflection",
    "second_moment_mm4",
    "shape_for_force",
    "shape_varying_section",
    "thickness_for_second_moment",
    "tip_angle_for_alpha",
    "tip_state_for_alpha",
]
