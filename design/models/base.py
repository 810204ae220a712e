"""The thickness-model interface: t(D, M) and its forward M(D, t), inside the printable range.

Every method (physics, learned correction, the paper's ESN) is a :class:`ThicknessModel`.  A subclass gives
the forward map ``_forward(D, t) -> M`` and, where it has one, an exact inverse ``_raw_inverse``; the base
class does the rest the same way for all of them: input checks, the printable range, clipping with a
warning, extrapolation warnings, a fast tabulated inverse for large batches, and the effective modulus.

The metric is the paper's M = phi / s (rad/mm): the tip angle over the arc length, under the load case the
campaign was measured with (tip force F, free length L).  Our tubes are inextensible, so the model's forward
M is phi / L.
"""

from __future__ import annotations

import abc
import logging
import warnings
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

import mechanics
from design.models.fileformat import write_document
from mechanics.elastica import PHI_MAX

log = logging.getLogger(__name__)

#: Largest load number alpha = F L^2 / EI the elastica is evaluated at (tip at PHI_MAX); beyond, it is clipped.
ALPHA_MAX = float(mechanics.alpha_for_tip_angle(PHI_MAX)) * (1.0 - 1e-12)

#: Batches at least this large go through the tabulated inverse (fast); smaller ones are solved exactly.
TABLE_MIN_BATCH = 256

_CLIP_TOL_MM = 1e-3  # a raw answer this far past a bound is a candidate "asked for more than the range allows"
_CLIP_RTOL = 1e-4  # ... confirmed when the ask lies this far (relative, in M) beyond what the bound gives


class ExtrapolationWarning(UserWarning):
    """A query outside what the campaign measured, or outside what the printable range can reach."""


@dataclass(frozen=True)
class Envelope:
    """Where a model is valid and what it may answer.

    Attributes
    ----------
    t_min_mm, t_max_mm : float, mm
        Printable wall range.
    min_bore_mm : float, mm
        Smallest bore *diameter* D - 2t that may be printed (0 allows solid rods); so t <= (D - bore) / 2.
    diameter_range_mm : (float, float), mm
        Diameters the campaign measured; queries outside warn.
    metric_range_per_mm : (float, float), rad/mm
        Metrics the campaign measured; queries outside warn.
    """

    t_min_mm: float
    t_max_mm: float
    min_bore_mm: float
    diameter_range_mm: tuple[float, float]
    metric_range_per_mm: tuple[float, float]

    def __post_init__(self):
        if not 0 < self.t_min_mm <= self.t_max_mm:
            raise ValueError(f"need 0 < t_min <= t_max, got t_min={self.t_min_mm} mm, t_max={self.t_max_mm} mm")
        if self.min_bore_mm < 0:
            raise ValueError(f"minimum bore must be >= 0 mm, got {self.min_bore_mm} mm")


@dataclass(frozen=True)
class LoadCase:
    """The rig's load case the campaign was measured under: tip force (N) on a free length (mm)."""

    force_n: float
    free_length_mm: float

    def __post_init__(self):
        if not (self.force_n > 0 and self.free_length_mm > 0):
            raise ValueError(f"load case needs F > 0 N and L > 0 mm, got F={self.force_n}, L={self.free_length_mm}")


def elastica_metric_per_mm(diameter_mm, thickness_mm, *, modulus_mpa, force_n, free_length_mm):
    """M = phi / L of the end-loaded elastica of a uniform tube (rad/mm); arrays broadcast.

    Load numbers beyond the tip-vertical limit are clipped to it (phi = 89.5 deg), so very soft tubes answer
    the largest tip angle the rig can show instead of raising.
    """
    i = mechanics.second_moment_mm4(diameter_mm, np.minimum(thickness_mm, np.asarray(diameter_mm) / 2))
    alpha = np.asarray(force_n) * np.asarray(free_length_mm) ** 2 / (np.asarray(modulus_mpa) * i)
    return mechanics.tip_angle_for_alpha(np.minimum(alpha, ALPHA_MAX)) / np.asarray(free_length_mm)


def elastica_thickness_mm(diameter_mm, metric_per_mm, *, modulus_mpa, force_n, free_length_mm):
    """Exact inverse of :func:`elastica_metric_per_mm` for t (mm); NaN where even a solid rod is too soft."""
    phi = np.clip(np.asarray(metric_per_mm) * free_length_mm, 1e-9, PHI_MAX)
    i = force_n * free_length_mm**2 / (modulus_mpa * mechanics.alpha_for_tip_angle(phi))
    return mechanics.thickness_for_second_moment(diameter_mm, i)


def clip_to_bounds(raw_mm, lo_mm, hi_mm):
    """What ``thickness_mm`` answers for a raw inverse: NaN ("stiffer than a solid rod") -> hi, then clipped
    into [lo, hi] (arrays of one shape, mm)."""
    return np.clip(np.where(np.isnan(raw_mm), hi_mm, raw_mm), lo_mm, hi_mm)


def bisect_thickness_mm(forward, d, m, a, b):
    """Exact inverse of a forward map M(D, t) that decreases with t, by bisection on log M.

    Parameters
    ----------
    forward : callable(d, t) -> M
        Elementwise over 1-D arrays of one length (element k may belong to its own model: the leave-one-out
        of a learned correction evaluates every fold at once this way).
    d : (n,) float, mm
    m : (n,) float, rad/mm
    a, b : (n,) float, mm
        The walls searched, thinnest and thickest.

    Returns
    -------
    (n,) float, mm
        t in [a, b]; ``a`` means "softer than the thinnest searched wall gives", NaN "stiffer than ``b``".  A
        forward that is not monotone gets the first crossing bisection finds.
    """
    log_m = np.log(m)
    fa = np.log(forward(d, a))
    fb = np.log(forward(d, b))
    too_soft = log_m >= fa
    too_stiff = log_m < fb
    lo, hi = a.copy(), b.copy()
    for _ in range(48):  # (D/2) / 2^48 ~ 1e-14 mm
        mid = 0.5 * (lo + hi)
        above = np.log(forward(d, mid)) > log_m
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    t = 0.5 * (lo + hi)
    t = np.where(too_soft, a, t)
    return np.where(too_stiff, np.nan, t)


class ThicknessModel(abc.ABC):
    """A learned thickness function t(D, M) for one material under one load case.

    Subclasses set ``method`` and implement ``_forward``, ``parameters`` and the ``fit`` / ``from_parameters``
    class methods; they may override ``_raw_inverse`` with an exact inverse.

    Attributes
    ----------
    method : str
        The method's registered name.
    envelope : Envelope
    load_case : LoadCase
    provenance : dict
        Campaign (path, sha256, sample ids) and software version, as stored in the model file.
    cv : dict
        Cross-validation figures (see :mod:`design.models.validation`), as stored in the model file.
    """

    method: ClassVar[str] = ""

    def __init__(self, *, envelope: Envelope, load_case: LoadCase, provenance: dict | None = None,
                 cv: dict | None = None):
        self.envelope = envelope
        self.load_case = load_case
        self.provenance = dict(provenance or {})
        self.cv = dict(cv or {})
        self._table = None

    # --- what subclasses provide -------------------------------------------------------------------------
    @abc.abstractmethod
    def _forward(self, diameter_mm: np.ndarray, thickness_mm: np.ndarray) -> np.ndarray:
        """M (rad/mm) for 1-D arrays D, t of equal length; no checks, no clipping of t."""

    @abc.abstractmethod
    def parameters(self) -> dict[str, Any]:
        """The method's fitted parameters as a JSON-able dict (what ``from_parameters`` takes back)."""

    @classmethod
    @abc.abstractmethod
    def from_parameters(cls, params: dict, *, envelope: Envelope, load_case: LoadCase, **kwargs) -> "ThicknessModel":
        """Rebuild a fitted model from :meth:`parameters` (the model file's ``parameters``)."""

    @classmethod
    def leave_one_out(cls, data, *, full: "ThicknessModel", seed: int = 0):
        """Leave-one-out predictions without the generic refit of every fold, where a method has such a route.

        The default has none (None): :func:`design.models.validation.cross_validate` then refits the method on
        each fold.  A method that overrides this returns what those refits give, or says in its docstring
        exactly where its figures differ from them.

        Parameters
        ----------
        data : TrainingData
            The campaign (m tubes); fold i leaves tube i out.
        full : ThicknessModel
            This method fitted on all of ``data`` with ``seed`` (its envelope and load case are every fold's).
        seed : int

        Returns
        -------
        (t_hat, m_fwd) : ((m,) float mm, (m,) float rad/mm) or None
            t_hat[i] = t(D_i, M_i) and m_fwd[i] = M(D_i, t_i) of the model fitted without tube i (t_hat inside
            the printable range, as ``thickness_mm`` answers).
        """
        return None

    # --- the public interface ----------------------------------------------------------------------------
    @property
    def force_n(self) -> float:
        """Tip force of the load case the model was measured under (N)."""
        return self.load_case.force_n

    @property
    def free_length_mm(self) -> float:
        """Free length of the load case the model was measured under (mm)."""
        return self.load_case.free_length_mm

    def thickness_bounds_mm(self, diameter_mm):
        """The printable wall range at each diameter.

        lo = t_min and hi = min(t_max, (D - min_bore) / 2).  Where a diameter is so small that hi < t_min the
        range is empty; then lo = hi (the thickest wall that keeps the bore), which is thinner than t_min.

        Parameters
        ----------
        diameter_mm : array_like, mm

        Returns
        -------
        lo, hi : ndarray (shape of the input), mm

        Raises
        ------
        ValueError
            For a diameter that is not finite, or too small to have any wall around the minimum bore.
        """
        d = np.asarray(diameter_mm, dtype=float)
        if not np.all(np.isfinite(d)):
            raise ValueError("diameter must be finite (mm)")
        env = self.envelope
        hi = np.minimum(env.t_max_mm, (d - env.min_bore_mm) / 2)
        if np.any(hi <= 0):
            bad = float(d[hi <= 0].min()) if d.ndim else float(d)
            raise ValueError(f"diameter {bad:g} mm leaves no wall around the minimum bore of {env.min_bore_mm:g} mm; "
                             f"ask for D > {env.min_bore_mm:g} mm")
        lo = np.minimum(env.t_min_mm, hi)
        return lo, hi

    def thickness_mm(self, diameter_mm, metric_per_mm):
        """The wall t (mm) that gives a tube of diameter D the bending metric M under the load case.

        Vectorized; always inside ``thickness_bounds_mm(D)``.  Emits an :class:`ExtrapolationWarning` when a
        query lies outside the campaign's D or M range, or asks for a metric the printable range cannot reach
        (then the nearest bound is returned).

        Parameters
        ----------
        diameter_mm : array_like, mm
        metric_per_mm : array_like, rad/mm, > 0
            Broadcast against ``diameter_mm``.

        Returns
        -------
        ndarray, mm, the broadcast shape (0-d for scalars)
        """
        d, m = self._check_pair(diameter_mm, metric_per_mm, "metric_per_mm", "rad/mm")
        shape = d.shape
        d, m = d.ravel(), m.ravel()
        lo, hi = self.thickness_bounds_mm(d)
        self._warn_domain(d, m)
        raw, decided = self._inverse(d, m, lo, hi)
        soft = raw < lo - _CLIP_TOL_MM
        stiff = np.isnan(raw) | (raw > hi + _CLIP_TOL_MM)
        if self._verify_clips:
            # judge reachability in M, not in t: near the solid limit t is steep in M (and a learned forward
            # may wobble there), so a raw t past hi can still be an ask the thickest wall meets
            check = soft & ~decided
            if np.any(check):
                soft[check] = m[check] > self._forward(d[check], lo[check]) * (1 + _CLIP_RTOL)
            check = stiff & ~decided
            if np.any(check):
                stiff[check] = m[check] < self._forward(d[check], hi[check]) * (1 - _CLIP_RTOL)
        if np.any(soft) or np.any(stiff):
            warnings.warn(
                f"{int(soft.sum())} queries ask for a softer tube than the thinnest printable wall and "
                f"{int(stiff.sum())} for a stiffer one than the thickest; they get the nearest bound",
                ExtrapolationWarning, stacklevel=2)
        return clip_to_bounds(raw, lo, hi).reshape(shape)

    def metric_per_mm(self, diameter_mm, thickness_mm):
        """Forward: the metric M (rad/mm) a tube (D, t) shows under the load case.  Vectorized.

        Walls outside the printable range are evaluated (warning), up to the solid rod t = D/2.
        """
        d, t = self._check_pair(diameter_mm, thickness_mm, "thickness_mm", "mm")
        if np.any(t > d / 2 * (1 + 1e-12)):
            raise ValueError("wall thickness exceeds the radius (t > D/2): no such tube")
        shape = d.shape
        d, t = d.ravel(), t.ravel()
        env = self.envelope
        outside = (t < env.t_min_mm - 1e-9) | (t > env.t_max_mm + 1e-9)
        outside |= (d < env.diameter_range_mm[0] * (1 - 1e-9)) | (d > env.diameter_range_mm[1] * (1 + 1e-9))
        if np.any(outside):
            warnings.warn(f"{int(outside.sum())} tubes lie outside the campaign's D x t range; the model "
                          "extrapolates", ExtrapolationWarning, stacklevel=2)
        return self._forward(d, t).reshape(shape)

    def effective_modulus_mpa(self, diameter_mm, thickness_mm):
        """The modulus E (MPa) that makes the elastica of the load case give this model's forward M.

        M -> phi = M L -> alpha = F L^2 / (E I) via the closed-form elastica -> E = F L^2 / (alpha I).  For the
        physics model it is the fitted constant; for learned models it varies with (D, t).  Tip angles past the
        elastica's limit (89.5 deg) are clipped to it.

        Returns
        -------
        ndarray, MPa, the broadcast shape
        """
        m = np.asarray(self.metric_per_mm(diameter_mm, thickness_mm))
        d, t = np.broadcast_arrays(np.asarray(diameter_mm, float), np.asarray(thickness_mm, float))
        phi = np.clip(m * self.free_length_mm, 1e-12, PHI_MAX)
        alpha = mechanics.alpha_for_tip_angle(phi)
        return self.force_n * self.free_length_mm**2 / (alpha * mechanics.second_moment_mm4(d, t))

    def to_dict(self) -> dict[str, Any]:
        """Everything the model file stores except the schema header (see :mod:`design.models.fileformat`)."""
        env = asdict(self.envelope)
        env["diameter_range_mm"] = list(env["diameter_range_mm"])
        env["metric_range_per_mm"] = list(env["metric_range_per_mm"])
        return {
            "method": self.method,
            "parameters": self.parameters(),
            "envelope": env,
            "load_case": asdict(self.load_case),
            "provenance": self.provenance,
            "cv": self.cv,
        }

    def save(self, path) -> None:
        """Write the model file (JSON, see :mod:`design.models.fileformat`) atomically.

        Read it back with :func:`design.models.load_model`.
        """
        write_document(self.to_dict(), path)

    def __repr__(self) -> str:
        return (f"<{type(self).__name__} method={self.method!r} t=[{self.envelope.t_min_mm:g}, "
                f"{self.envelope.t_max_mm:g}] mm F={self.force_n:g} N L={self.free_length_mm:g} mm>")

    # --- machinery ---------------------------------------------------------------------------------------
    @staticmethod
    def _check_pair(diameter_mm, other, name, unit):
        d, x = np.broadcast_arrays(np.asarray(diameter_mm, dtype=float), np.asarray(other, dtype=float))
        if not (np.all(np.isfinite(d)) and np.all(d > 0)):
            raise ValueError("diameter_mm must be finite and > 0 (mm)")
        if not (np.all(np.isfinite(x)) and np.all(x > 0)):
            raise ValueError(f"{name} must be finite and > 0 ({unit})")
        return d.astype(float), x.astype(float)

    def _warn_domain(self, d, m):
        env = self.envelope
        out_d = (d < env.diameter_range_mm[0] * (1 - 1e-9)) | (d > env.diameter_range_mm[1] * (1 + 1e-9))
        out_m = (m < env.metric_range_per_mm[0] * (1 - 1e-9)) | (m > env.metric_range_per_mm[1] * (1 + 1e-9))
        if np.any(out_d) or np.any(out_m):
            warnings.warn(
                f"{int(out_d.sum())} queries have D outside the campaign's {env.diameter_range_mm[0]:g}-"
                f"{env.diameter_range_mm[1]:g} mm and {int(out_m.sum())} have M outside its "
                f"{env.metric_range_per_mm[0]:.3g}-{env.metric_range_per_mm[1]:.3g} rad/mm; the model extrapolates",
                ExtrapolationWarning, stacklevel=3)

    def _inverse(self, d, m, lo=None, hi=None):
        """Raw t for 1-D D, M: the table for large batches where it covers them, the exact inverse otherwise.

        Returns (raw, decided): ``decided`` marks answers whose reachability the table already judged (in I,
        monotone in M), so they need no check through the forward map.
        """
        decided = np.zeros(d.shape, bool)
        if d.size < TABLE_MIN_BATCH or not self._tabulate:
            return self._raw_inverse(d, m), decided
        table = self._inverse_table()
        out = np.empty_like(d)
        inside = table.covers(d, m)
        bounds = None if lo is None else (lo[inside], hi[inside])
        out[inside] = table(d[inside], m[inside], bounds)
        decided[inside] = bounds is not None and table.kind == "log_second_moment"
        if not np.all(inside):
            out[~inside] = self._raw_inverse(d[~inside], m[~inside])
        return out, decided

    #: Whether large batches use the tabulated inverse (models without a cheap exact inverse).
    _tabulate: ClassVar[bool] = True
    #: Whether a clipped answer is confirmed unreachable through the forward map before warning.
    _verify_clips: ClassVar[bool] = True
    #: (diameters, log-metric points) of that table.
    _TABLE_SHAPE: ClassVar[tuple[int, int]] = (161, 1025)

    def _search_range(self, d):
        """Walls searched by the generic inverse: from half the thinnest wall to the solid rod (mm)."""
        return np.full_like(d, 0.5 * self.envelope.t_min_mm), d / 2

    def _raw_inverse(self, d, m):
        """Generic exact inverse by bisection on the forward map (see :func:`bisect_thickness_mm`)."""
        a, b = self._search_range(d)
        return bisect_thickness_mm(self._forward, d, m, a, b)

    #: What the table holds: "log_second_moment" (generic: log I of the answer, nearly independent of D, so
    #: bilinear interpolation stays accurate where t itself is steep near the solid limit) or "thickness".
    _TABLE_KIND: ClassVar[str] = "log_second_moment"

    def _table_rows(self, d_grid, log_m_grid):
        """log I of the answer over the (D, log M) grid, shape (len(d_grid), len(log_m_grid)).

        Generic: invert the forward along a dense t line per diameter.  Past the solid rod the row continues
        log-linearly with its own slope d log I / d log M at the rod, so rows stay smooth and an ask stiffer
        than a solid rod maps to an I above the rod's (NaN thickness); past the thinnest searched wall it holds.
        """
        a, b = self._search_range(d_grid)
        frac = np.linspace(0.0, 1.0, 400) ** 1.5  # denser at thin walls, where M changes fastest
        t_lines = a[:, None] + (b - a)[:, None] * frac[None, :]  # (rows, 400)
        d_lines = np.broadcast_to(d_grid[:, None], t_lines.shape)
        lm = np.log(self._forward(d_lines.ravel(), t_lines.ravel())).reshape(t_lines.shape)
        lm = np.minimum.accumulate(lm, axis=1) - 1e-12 * np.arange(frac.size)  # enforce strictly decreasing
        log_i = np.log(mechanics.second_moment_mm4(d_lines, t_lines))
        out = np.empty((d_grid.size, log_m_grid.size))
        for i in range(d_grid.size):
            out[i] = np.interp(log_m_grid, lm[i, ::-1], log_i[i, ::-1])
            beyond = log_m_grid < lm[i, -1]
            # d log I / d log M taken where M still resolves t (60-85 % of the way to the rod): right at the rod
            # M hardly changes and a learned correction's wobble would dominate the slope
            k0, k1 = np.searchsorted(frac, [0.60, 0.85])
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = (log_i[i, k1] - log_i[i, k0]) / (lm[i, k1] - lm[i, k0])
            slope = float(np.clip(np.nan_to_num(slope, nan=-1.0), -5.0, -0.5))  # elastica: about -1 to -2
            out[i, beyond] = log_i[i, -1] + slope * (log_m_grid[beyond] - lm[i, -1])
        return out

    def _inverse_table(self) -> "InverseTable":
        if self._table is None:
            env = self.envelope
            d0, d1 = env.diameter_range_mm
            span = d1 - d0 if d1 > d0 else max(d0, 1.0)
            d_lo = max(d0 - 0.25 * span, env.min_bore_mm + 1.01 * env.t_min_mm)
            d_grid = np.linspace(min(d_lo, d0), d1 + 0.25 * span, self._TABLE_SHAPE[0])
            m0, m1 = env.metric_range_per_mm
            log_m_grid = np.linspace(np.log(m0 / 4), np.log(m1 * 4), self._TABLE_SHAPE[1])
            self._table = InverseTable(d_grid, log_m_grid, self._table_rows(d_grid, log_m_grid),
                                       kind=self._TABLE_KIND)
            log.debug("built the %s inverse table %s", self.method, self._table.values.shape)
        return self._table


class InverseTable:
    """Bilinear interpolation over a regular (D, log M) grid of t, or of log I (then t = t(D, I), NaN where
    the interpolated I exceeds a solid rod's)."""

    _LOG_TOL = 1e-4  # in log I: well below the table's own accuracy in M (~5e-5) times dlogI/dlogM

    def __init__(self, d_grid, log_m_grid, values, *, kind="thickness"):
        if kind not in ("thickness", "log_second_moment"):
            raise ValueError(f"unknown table kind {kind!r}")
        self.d_grid, self.log_m_grid, self.values, self.kind = d_grid, log_m_grid, values, kind

    def covers(self, d, m):
        lm = np.log(m)
        return ((d >= self.d_grid[0]) & (d <= self.d_grid[-1]) & (lm >= self.log_m_grid[0])
                & (lm <= self.log_m_grid[-1]))

    def __call__(self, d, m, bounds=None):
        """Interpolated t at (D, M).  With ``bounds`` (lo, hi) and a log-I table, reachability is judged in I:
        an ask needing less I than the thinnest wall answers 0, more than the thickest NaN, the rest is clipped
        into [lo, hi]."""
        gd, gm = self.d_grid, self.log_m_grid
        fd = (d - gd[0]) / (gd[1] - gd[0])
        fm = (np.log(m) - gm[0]) / (gm[1] - gm[0])
        i = np.clip(fd.astype(int), 0, gd.size - 2)
        j = np.clip(fm.astype(int), 0, gm.size - 2)
        wd, wm = fd - i, fm - j
        v = self.values
        t = ((1 - wd) * ((1 - wm) * v[i, j] + wm * v[i, j + 1])
             + wd * ((1 - wm) * v[i + 1, j] + wm * v[i + 1, j + 1]))
        if self.kind != "log_second_moment":
            return t
        log_i = np.minimum(t, 300.0)
        t = mechanics.thickness_for_second_moment(d, np.exp(log_i))
        if bounds is not None:
            lo, hi = bounds
            t = clip_to_bounds(t, lo, hi)
            t = np.where(log_i < np.log(mechanics.second_moment_mm4(d, lo)) - self._LOG_TOL, 0.0, t)
            t = np.where(log_i > np.log(mechanics.second_moment_mm4(d, hi)) + self._LOG_TOL, np.nan, t)
        return t
