"""Design the wall of a straight tube so that it bends into a target curve under the rig's load.

Two methods:

``paper``
    The paper's section 5.2 on a tube: sample the target centerline, take the local bending metric
    M_i = phi_i / (|s_{i-1} - s_i| + |s_i - s_{i+1}|) (Eq. 13-14, phi_i the change of the angle between the
    neighbouring tangents from the straight rest pose), and t_i = t(D, M_i) from the thickness model.  The
    model's M was measured as phi / s of uniform tubes under a tip load, i.e. their *mean* curvature, while
    the moment along a tip-loaded tube falls linearly to zero at the tip; the paper's local method ignores
    that, which is why it misses targets.
``load-aware``
    Uses the known load case: under a vertical tip force F the bending moment along the target shape is
    m(s) = F (x_tip - x(s)), so the stiffness the target needs is EI(s) = m(s) / kappa(s), kappa the target
    curvature; with the calibrated material (the model's effective modulus E(D, t)) the wall follows
    point by point from E(D, t) I(D, t) = EI(s).  Near the tip both m and kappa vanish and the target no
    longer determines the wall; there the last determined value is held (and said).

Both report where the target asks for more than the printable range allows (stiffer than the thickest
wall, softer than the thinnest) and by how much, instead of clipping silently; the predicted curve of the
design as printable (walls clipped into range) comes from the varying-section elastica.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from design.curves import fit_curve, y_deviation_mm
from mechanics import second_moment_mm4, shape_varying_section

Method = Literal["paper", "load-aware"]

#: Below this fraction of its maximum the bending moment no longer determines the wall (near the tip).
DETERMINED_MOMENT_FRAC = 0.03
#: Asks beyond the printable range by more than this (relative) are reported as shortfalls; smaller
#: excursions are the curve fit's noise at the range's edge.
SHORTFALL_FRAC = 0.01
#: Asks beyond the range by more than this (relative) get NaN as their wanted wall (no wall gives them).
OUT_OF_RANGE_FRAC = 1e-4
#: Bisection steps of the wall solve: each halves the bracket, so 50 take the printable range (a few mm)
#: below 1e-14 mm, under float64's resolution of a wall; stiffness is monotonic in the wall, so no other
#: stopping test is needed.
_WALL_BISECTION_STEPS = 50
#: Floor of the paper's metric M (rad/mm) in the too-stiff ratio: a straight stretch of the target has
#: M = 0 and asks for an infinitely stiff tube; the floor keeps its ratio finite (and enormous).
_METRIC_FLOOR_PER_MM = 1e-12


class DesignModel(Protocol):
    """What tube design needs of a thickness model (``design.models.ThicknessModel`` satisfies it)."""

    force_n: float
    free_length_mm: float
    method: str

    def thickness_mm(self, diameter_mm, metric_per_mm): ...

    def metric_per_mm(self, diameter_mm, thickness_mm): ...

    def thickness_bounds_mm(self, diameter_mm): ...

    def effective_modulus_mpa(self, diameter_mm, thickness_mm): ...


@dataclass(frozen=True)
class Shortfall:
    """A stretch of the tube where the target asks for a wall outside the printable range.

    Attributes
    ----------
    kind : "too-stiff" or "too-soft"
        Stiffer than the thickest printable wall, or softer than the thinnest.
    s_start_mm, s_end_mm : float, mm
        Where, along the free length from the clamp.
    worst_ratio : float
        Asked over available stiffness (too-stiff: > 1) or available over asked (too-soft: > 1), at worst.
    """

    kind: str
    s_start_mm: float
    s_end_mm: float
    worst_ratio: float

    def describe(self) -> str:
        what = "stiffer than the thickest printable wall" if self.kind == "too-stiff" else \
            "softer than the thinnest printable wall"
        return (f"s = {self.s_start_mm:.1f}-{self.s_end_mm:.1f} mm: the target needs a tube {what} "
                f"(by a factor {self.worst_ratio:.2f} at worst)")


@dataclass(frozen=True)
class TubeDesign:
    """A designed tube: the wall along the free length, the prediction and the reachability report.

    Attributes
    ----------
    method : str
    diameter_mm, length_mm, clamp_mm, free_length_mm, force_n : float
    s_mm : (K,) float, mm
        Stations along the free length from the clamp point.
    thickness_mm : (K,) float, mm
        Designed wall (inside the printable range).
    wanted_thickness_mm : (K,) float, mm
        The wall the method asked for before clipping (NaN where no wall can give it).
    target_mm : (N, 2) float, mm
        The target centerline as given.
    predicted_mm : (K, 2) float, mm
        The centerline the printed design takes under the load (varying-section elastica).
    predicted_max_deviation_pct : float, %
        max |y_predicted - y_target| over the free length, in % of the free length.
    shortfalls : list of Shortfall
    notes : list of str
    """

    method: str
    diameter_mm: float
    length_mm: float
    clamp_mm: float
    free_length_mm: float
    force_n: float
    s_mm: np.ndarray
    thickness_mm: np.ndarray
    wanted_thickness_mm: np.ndarray
    target_mm: np.ndarray
    predicted_mm: np.ndarray
    predicted_max_deviation_pct: float
    shortfalls: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def thickness_along_part(self, x_mm):
        """Wall (mm) at positions x along the whole printed part (x = 0 the clamped end).

        Inside the vise the wall of the clamp point is kept (that part does not bend).
        """
        return np.interp(np.asarray(x_mm, dtype=float) - self.clamp_mm, self.s_mm, self.thickness_mm)

    def to_json_dict(self) -> dict:
        return {
            "schema_version": 1,
            "method": self.method,
            "diameter_mm": self.diameter_mm,
            "length_mm": self.length_mm,
            "clamp_mm": self.clamp_mm,
            "free_length_mm": self.free_length_mm,
            "load_case": {"force_n": self.force_n, "free_length_mm": self.free_length_mm,
                          "kind": "vertical tip force on a frictionless platform"},
            "target_curve_mm": self.target_mm.tolist(),
            "s_mm": self.s_mm.tolist(),
            "thickness_mm": self.thickness_mm.tolist(),
            "wanted_thickness_mm": [None if not np.isfinite(v) else float(v) for v in self.wanted_thickness_mm],
            "predicted_curve_mm": self.predicted_mm.tolist(),
            "predicted_max_deviation_pct": self.predicted_max_deviation_pct,
            "reachable": not self.shortfalls,
            "shortfalls": [dict(vars(s), message=s.describe()) for s in self.shortfalls],
            "notes": list(self.notes),
        }


def _runs(mask):
    """(start, stop) index pairs of the True runs of a boolean array."""
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(idx[::2], idx[1::2]))


def _stiffness(model: DesignModel, diameter_mm: float, t):
    t = np.asarray(t, dtype=float)
    return model.effective_modulus_mpa(np.full_like(t, diameter_mm), t) * second_moment_mm4(diameter_mm, t)


def _solve_wall(model: DesignModel, diameter_mm: float, ei_wanted, lo: float, hi: float):
    """Bisection for t in [lo, hi] with E(D, t) I(D, t) = EI wanted (stiffness grows with the wall)."""
    a = np.full_like(ei_wanted, lo)
    b = np.full_like(ei_wanted, hi)
    for _ in range(_WALL_BISECTION_STEPS):
        mid = (a + b) / 2
        below = _stiffness(model, diameter_mm, mid) < ei_wanted
        a = np.where(below, mid, a)
        b = np.where(below, b, mid)
    return (a + b) / 2


def design_tube(
    model: DesignModel,
    target_mm,
    *,
    diameter_mm: float,
    length_mm: float = 100.0,
    method: Method = "load-aware",
    n_stations: int = 91,
    paper_samples: int = 30,
    length_tolerance: float = 0.02,
) -> TubeDesign:
    """Design the wall t(s) of a straight tube for a target centerline under the model's load case.

    Parameters
    ----------
    model : DesignModel
        Thickness model of the material (gives the load case: force and free length).
    target_mm : (N, 2) float, mm
        Target centerline under the load, clamp to tip, in the clamp frame.
    diameter_mm : float, mm
        Outer diameter of the tube.
    length_mm : float, mm
        Printed length (the clamp grips ``length_mm - model.free_length_mm``).
    method : "paper" or "load-aware"
    n_stations : int
        Stations of the designed wall along the free length.
    paper_samples : int
        Skeleton samples for the paper's discrete metric (Eq. 13-14).
    length_tolerance : float
        Allowed relative mismatch of the target's arc length and the free length.

    Returns
    -------
    TubeDesign
    """
    target = np.asarray(target_mm, dtype=float)
    curve = _target_curve(model, target, length_mm=length_mm, length_tolerance=length_tolerance)
    free, force = float(model.free_length_mm), float(model.force_n)
    bounds = tuple(float(v) for v in np.broadcast_arrays(*model.thickness_bounds_mm(diameter_mm)))
    s = np.linspace(0.0, free, n_stations)
    if method == "load-aware":
        wall = _load_aware_wall(model, curve, s, diameter_mm=diameter_mm, bounds_mm=bounds)
    elif method == "paper":
        wall = _paper_wall(model, curve, s, diameter_mm=diameter_mm, bounds_mm=bounds, n_samples=paper_samples)
    else:
        raise ValueError(f"unknown design method {method!r}: use 'paper' or 'load-aware'")
    predicted, deviation_pct = _predict(model, s, wall.thickness_mm, target, diameter_mm=diameter_mm)
    return TubeDesign(
        method=method, diameter_mm=float(diameter_mm), length_mm=float(length_mm),
        clamp_mm=float(length_mm - free), free_length_mm=free, force_n=force, s_mm=s,
        thickness_mm=wall.thickness_mm, wanted_thickness_mm=wall.wanted_mm, target_mm=target,
        predicted_mm=predicted, predicted_max_deviation_pct=deviation_pct,
        shortfalls=wall.shortfalls, notes=wall.notes,
    )


@dataclass(frozen=True)
class _Wall:
    """What a design method gives at the K stations: the wall, the wall it asked for, and its report."""

    thickness_mm: np.ndarray  # (K,) float, mm: inside the printable range
    wanted_mm: np.ndarray  # (K,) float, mm: before clipping, NaN where no wall gives it
    shortfalls: list  # of Shortfall
    notes: list  # of str


def _target_curve(model: DesignModel, target, *, length_mm, length_tolerance):
    """The target (N, 2) mm fitted as a smooth curve, checked against the load case.

    Returns the fitted curve (``design.curves.fit_curve``); ValueError when its arc length is not the model's
    free length (within ``length_tolerance``, relative) or the free length is not shorter than the tube (mm).
    """
    curve = fit_curve(target)
    free = float(model.free_length_mm)
    if abs(curve.length_mm - free) > length_tolerance * free:
        raise ValueError(
            f"the target curve is {curve.length_mm:.1f} mm long but the tube's free length under the model's "
            f"load case is {free:.1f} mm: give a target of that arc length (clamp to tip)"
        )
    if free >= length_mm:
        raise ValueError(f"free length {free} mm must be shorter than the tube ({length_mm} mm)")
    return curve


def _load_aware_wall(model: DesignModel, curve, s, *, diameter_mm, bounds_mm) -> _Wall:
    """The load-aware method: EI(s) = m(s) / kappa(s) along the target, solved for the wall point by point.

    Takes the model, the fitted target curve, the stations ``s`` (K,) mm from the clamp, the diameter (mm)
    and the printable walls (lo, hi) mm at it; returns the :class:`_Wall`, the wall held at its last
    determined value where the moment no longer determines it (and a note saying so).
    """
    lo, hi = bounds_mm
    xy = curve.xy_mm(s)
    moment = float(model.force_n) * (xy[-1, 0] - xy[:, 0])  # N mm, along the target shape
    kappa = curve.curvature_per_mm(s)
    determined = moment > DETERMINED_MOMENT_FRAC * moment.max()
    with np.errstate(divide="ignore", invalid="ignore"):
        ei_wanted = np.where(kappa > 0, moment / kappa, np.inf)
    ei_lo, ei_hi = _stiffness(model, diameter_mm, [lo, hi])
    solved = _solve_wall(model, diameter_mm, np.clip(ei_wanted, ei_lo, ei_hi), lo, hi)
    outside = (ei_wanted > ei_hi * (1 + OUT_OF_RANGE_FRAC)) | (ei_wanted < ei_lo * (1 - OUT_OF_RANGE_FRAC))
    wanted = np.where(outside, np.nan, solved)
    with np.errstate(divide="ignore"):
        soft_ratio = ei_lo / ei_wanted
    shortfalls = []
    for kind, bad, ratio in (
        ("too-stiff", determined & (ei_wanted > ei_hi * (1 + SHORTFALL_FRAC)), ei_wanted / ei_hi),
        ("too-soft", determined & (ei_wanted < ei_lo * (1 - SHORTFALL_FRAC)), soft_ratio),
    ):
        for a, b in _runs(bad):
            worst = float(np.max(ratio[a:b]))
            shortfalls.append(Shortfall(kind, float(s[a]), float(s[b - 1]), worst))
    thickness = np.clip(solved, lo, hi)
    notes = []
    last = np.flatnonzero(determined)[-1]
    if last < len(s) - 1:
        thickness[last + 1:] = thickness[last]
        notes.append(
            f"beyond s = {s[last]:.1f} mm the bending moment is under {DETERMINED_MOMENT_FRAC:.0%} of its "
            f"maximum and the target "
            f"does not determine the wall; the wall there is held at {thickness[last]:.2f} mm"
        )
    return _Wall(thickness, wanted, shortfalls, notes)


def _paper_wall(model: DesignModel, curve, s, *, diameter_mm, bounds_mm, n_samples) -> _Wall:
    """The paper's local method (Eq. 13-14): t_i = t(D, M_i) from the discrete metric at ``n_samples`` samples.

    Takes the model, the fitted target curve, the stations ``s`` (K,) mm, the diameter (mm) and the
    printable walls (lo, hi) mm; returns the :class:`_Wall` interpolated onto the stations, the model's
    extrapolation warnings as notes.
    """
    lo, hi = bounds_mm
    ss = np.linspace(0.0, float(model.free_length_mm), n_samples)
    pts = curve.xy_mm(ss)
    tangent = np.gradient(pts, ss, axis=0)
    ang = np.arctan2(tangent[:, 1], tangent[:, 0])
    i = np.arange(1, n_samples - 1)
    phi = np.abs(ang[i + 1] - ang[i - 1])  # the rest pose is straight: its angles are all 0
    local = np.linalg.norm(pts[i - 1] - pts[i], axis=1) + np.linalg.norm(pts[i] - pts[i + 1], axis=1)
    metric = np.concatenate([[phi[0] / local[0]], phi / local, [phi[-1] / local[-1]]])
    m_soft, m_stiff = model.metric_per_mm(np.full(2, diameter_mm), np.array([lo, hi]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t_samples = model.thickness_mm(np.full_like(metric, diameter_mm), metric)
    # the model's extrapolation warnings become notes: the shortfalls below say where and by how much
    notes = [f"thickness model: {w.message}" for w in caught]
    outside = (metric > m_soft * (1 + OUT_OF_RANGE_FRAC)) | (metric < m_stiff * (1 - OUT_OF_RANGE_FRAC))
    wanted_s = np.where(outside, np.nan, t_samples)
    shortfalls = []
    for kind, bad, ratio in (
        ("too-stiff", metric < m_stiff * (1 - SHORTFALL_FRAC), m_stiff / np.maximum(metric, _METRIC_FLOOR_PER_MM)),
        ("too-soft", metric > m_soft * (1 + SHORTFALL_FRAC), metric / m_soft),
    ):
        for a, b in _runs(bad):
            shortfalls.append(Shortfall(kind, float(ss[a]), float(ss[b - 1]), float(np.max(ratio[a:b]))))
    thickness = np.clip(np.interp(s, ss, t_samples), lo, hi)
    wanted = np.interp(s, ss, wanted_s)
    return _Wall(thickness, wanted, shortfalls, notes)


def _predict(model: DesignModel, s, thickness, target, *, diameter_mm):
    """The centerline the printed wall takes under the load (varying-section elastica), and its miss.

    Takes the stations ``s`` (K,) mm, the wall (K,) mm and the target (N, 2) mm; returns the predicted
    (K, 2) centerline, mm, and max |y_predicted - y_target| in % of the free length.
    """
    free = float(model.free_length_mm)
    ei = _stiffness(model, diameter_mm, thickness)
    shape = shape_varying_section((s, ei), length_mm=free, force_n=float(model.force_n), n_points=len(s))
    predicted = shape.points_mm()
    _, dy = y_deviation_mm(predicted, target)
    return predicted, float(np.max(np.abs(dy)) / free * 100.0)
