"""Physics methods: the rig's load case through the large-deflection elastica (and Euler-Bernoulli, to show
how far off small-deflection theory is), with one fitted effective modulus.

The tubes are viscoelastic, so the modulus that explains a photo taken during a force hold lies between the
relaxed and the instantaneous one.  Under a held force it is the creep modulus 1 / J(t_photo); with the same
hold for every test it is one number for the material, which is what we fit.  One parameter is all the
campaign needs: the rig applies one load, so the geometry alone (through I(D, t)) must explain the spread.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

import mechanics
from design.models.base import (ALPHA_MAX, Envelope, LoadCase, ThicknessModel, elastica_metric_per_mm,
                                elastica_thickness_mm)
from design.models.data import TrainingData


def elastica_tip_angle_rad(data: TrainingData, modulus_mpa: float) -> np.ndarray:
    """Tip angle (rad) the elastica predicts for each measured tube under the force it really carried."""
    i = mechanics.second_moment_mm4(data.diameter_mm, data.thickness_mm)
    alpha = data.force_n * data.free_length_mm**2 / (modulus_mpa * i)
    return mechanics.tip_angle_for_alpha(np.minimum(alpha, ALPHA_MAX))


def fit_elastica_modulus_mpa(data: TrainingData) -> float:
    """Least-squares effective modulus (MPa) of the elastica in the measured tip angles.

    The residual is in phi itself (not log phi or M) because the photo measures the angle with a roughly
    constant absolute error; that weighs the soft, well-resolved tubes most, as maximum likelihood should.
    """
    i = mechanics.second_moment_mm4(data.diameter_mm, data.thickness_mm)
    alpha = mechanics.alpha_for_tip_angle(np.clip(data.phi_rad, 1e-9, mechanics.elastica.PHI_MAX))
    e0 = float(np.median(data.force_n * data.free_length_mm**2 / (alpha * i)))

    def cost(log_e):
        return float(np.sum((elastica_tip_angle_rad(data, np.exp(log_e)) - data.phi_rad) ** 2))

    res = minimize_scalar(cost, bounds=(np.log(e0) - 2.0, np.log(e0) + 2.0), method="bounded",
                          options={"xatol": 1e-10})
    return float(np.exp(res.x))


class _OneModulusModel(ThicknessModel):
    """A physics model whose only fitted parameter is an effective modulus (MPa)."""

    def __init__(self, *, modulus_mpa: float, **kwargs):
        super().__init__(**kwargs)
        self.modulus_mpa = float(modulus_mpa)

    def parameters(self):
        return {"modulus_mpa": self.modulus_mpa}

    @classmethod
    def from_parameters(cls, params, *, envelope, load_case, **kwargs):
        return cls(modulus_mpa=float(params["modulus_mpa"]), envelope=envelope, load_case=load_case, **kwargs)


class ElasticaModel(_OneModulusModel):
    """Closed-form end-loaded elastica with one fitted effective modulus; exact inverse (no table).

    Forward: alpha = F L^2 / (E I(D, t)), phi = elastica tip angle, M = phi / L.
    Inverse: phi = M L -> alpha (closed form) -> I = F L^2 / (alpha E) -> t from I(D, t).
    """

    method = "elastica"
    _tabulate = False
    _verify_clips = False  # the inverse is exact, so a raw t past a bound is an unreachable ask

    @classmethod
    def fit(cls, data: TrainingData, *, envelope: Envelope, load_case: LoadCase, seed: int = 0) -> "ElasticaModel":
        return cls(modulus_mpa=fit_elastica_modulus_mpa(data), envelope=envelope, load_case=load_case)

    def _forward(self, d, t):
        return elastica_metric_per_mm(d, t, modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                      free_length_mm=self.free_length_mm)

    def _raw_inverse(self, d, m):
        t = elastica_thickness_mm(d, m, modulus_mpa=self.modulus_mpa, force_n=self.force_n,
                                  free_length_mm=self.free_length_mm)
        return np.where(np.isnan(t), np.nan, np.maximum(t, 0.0))


class EulerBernoulliModel(_OneModulusModel):
    """Small-deflection theory, phi = F L^2 / (2 E I), with one least-squares modulus; shown for comparison.

    At the rig's 5-70 degree tip angles the linear slope overstates the rotation of soft tubes (the elastica
    stiffens as the tip turns and the moment arm shortens), so no single E fits both ends of the campaign.
    """

    method = "euler-bernoulli"
    _tabulate = False
    _verify_clips = False

    @classmethod
    def fit(cls, data, *, envelope, load_case, seed=0):
        # phi = c / E with c = F L^2 / (2 I): linear least squares in 1/E, closed form
        c = data.force_n * data.free_length_mm**2 / (2 * mechanics.second_moment_mm4(data.diameter_mm,
                                                                                     data.thickness_mm))
        inv_e = float(np.sum(c * data.phi_rad) / np.sum(c * c))
        return cls(modulus_mpa=1.0 / inv_e, envelope=envelope, load_case=load_case)

    def _forward(self, d, t):
        i = mechanics.second_moment_mm4(d, np.minimum(t, d / 2))
        return self.force_n * self.free_length_mm / (2 * self.modulus_mpa * i)

    def _raw_inverse(self, d, m):
        i = self.force_n * self.free_length_mm / (2 * self.modulus_mpa * m)
        return mechanics.thickness_for_second_moment(d, i)
