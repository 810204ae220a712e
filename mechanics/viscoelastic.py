"""Linear viscoelastic relaxation (Prony series) and its quasi-linear use for the bent tube.

The relaxation modulus is E(t) = E_inf + sum_i E_i exp(-t / tau_i), so E(0) = E0 = E_inf + sum E_i.

For the tube the exact problem (nonlinear geometry, every material point with its own strain history)
is reduced with Fung's quasi-linear viscoelasticity: the force is the hereditary integral of the
relaxation modulus against the elastic response per unit modulus,

    F(t) = int_0^t E(t - u) d/du [ f(delta(u)) ] du,    f(delta) = F_elastica(delta; E = 1 MPa).

This is exact when the curvature profile keeps its shape while it grows (linear theory) and a close
approximation for the elastica, whose curvature profile changes only mildly with load.  It keeps the
two limits exact: an instant step gives the elastica at E0; a long hold at fixed deflection relaxes to
the elastica at E_inf, and at fixed force the deflection creeps from the E0 to the E_inf elastica.
Each Prony term is advanced by the exact recursion for a history linear within a step, so the update is
unconditionally stable for any dt.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Prony:
    """A Prony-series relaxation modulus.

    Attributes
    ----------
    relaxed_modulus_mpa : float, MPa
        E_inf, the long-time modulus.
    terms : tuple of (modulus_mpa, tau_s)
        The relaxing parts E_i (MPa) and their time constants tau_i (s).
    """

    relaxed_modulus_mpa: float
    terms: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if self.relaxed_modulus_mpa <= 0:
            raise ValueError("relaxed modulus must be > 0 MPa")
        for e, tau in self.terms:
            if e < 0 or tau <= 0:
                raise ValueError(f"Prony term (E={e} MPa, tau={tau} s) needs E >= 0 and tau > 0")

    @classmethod
    def single(cls, *, instant_modulus_mpa: float, relaxed_modulus_mpa: float, tau_s: float) -> "Prony":
        """One-term series from the instantaneous modulus E0, the relaxed modulus E_inf and tau."""
        if instant_modulus_mpa < relaxed_modulus_mpa:
            raise ValueError("instantaneous modulus must be >= relaxed modulus")
        return cls(relaxed_modulus_mpa, ((instant_modulus_mpa - relaxed_modulus_mpa, tau_s),))

    @property
    def instant_modulus_mpa(self) -> float:
        return self.relaxed_modulus_mpa + sum(e for e, _ in self.terms)

    def modulus_mpa(self, t_s):
        """E(t) in MPa for times t >= 0 (s)."""
        t = np.asarray(t_s, dtype=float)
        out = np.full_like(t, self.relaxed_modulus_mpa)
        for e, tau in self.terms:
            out = out + e * np.exp(-t / tau)
        return out


@dataclass
class QLVForce:
    """Hereditary force of a quasi-linear viscoelastic structure, stepped in time.

    Feed it the elastic response per unit modulus f (N/MPa) at each step; it returns the force (N).

    Examples
    --------
    >>> q = QLVForce(Prony.single(instant_modulus_mpa=15, relaxed_modulus_mpa=10, tau_s=4))
    >>> round(q.step(0.0, 0.01), 4)       # an instant step responds with E0
    0.15
    >>> for _ in range(1000): f = q.step(0.1, 0.01)
    >>> round(f, 4)                       # after 100 s it has relaxed to E_inf
    0.1
    """

    prony: Prony
    _f: float = 0.0
    _h: np.ndarray = field(default=None)  # per-term hereditary force, N

    def __post_init__(self):
        self._h = np.zeros(len(self.prony.terms))
        self._e = np.array([e for e, _ in self.prony.terms], dtype=float)
        self._tau = np.array([tau for _, tau in self.prony.terms], dtype=float)

    @property
    def force_n(self) -> float:
        return float(self.prony.relaxed_modulus_mpa * self._f + self._h.sum())

    def step(self, dt_s: float, f_per_mpa: float) -> float:
        """Advance by dt (s) to the new elastic response f (N/MPa), return the force (N)."""
        df = f_per_mpa - self._f
        if dt_s <= 0:
            self._h = self._h + self._e * df
        else:
            a = np.exp(-dt_s / self._tau)
            b = self._tau / dt_s * (1.0 - a)  # exact for f linear in time over the step
            self._h = a * self._h + self._e * b * df
        self._f = float(f_per_mpa)
        return self.force_n

    def reset(self) -> None:
        self._f = 0.0
        self._h = np.zeros_like(self._h)
