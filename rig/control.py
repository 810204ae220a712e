"""Pieces of the force loop: the force filter, backlash bookkeeping, contact estimation and the adaptive
force controller.  Plain objects with no I/O, so they are tested alone.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class MovingAverage:
    """Mean of the samples in the last ``window_s`` (s) on the session clock.

    >>> f = MovingAverage(window_s=0.1)
    >>> [round(f.add(t, v), 3) for t, v in [(0.0, 1.0), (0.05, 2.0), (0.2, 4.0)]]
    [1.0, 1.5, 4.0]
    """

    def __init__(self, *, window_s: float):
        self.window_s = float(window_s)
        self._buf: deque[tuple[float, float]] = deque()

    def add(self, t_s: float, value: float) -> float:
        self._buf.append((t_s, value))
        while self._buf and self._buf[0][0] < t_s - self.window_s + 1e-12:
            self._buf.popleft()
        return self.value

    @property
    def value(self) -> float:
        return float(np.mean([v for _, v in self._buf])) if self._buf else float("nan")

    def reset(self) -> None:
        self._buf.clear()


class Backlash:
    """Where the carriage is, given the motor position and a backlash of ``backlash_mm``.

    Moving toward the platform the carriage trails the motor by the backlash, moving away it leads on the
    other flank: ``carriage`` stays within [motor - backlash, motor].  ``motor_for(carriage)`` is the motor
    target that puts the carriage there (compensating the lost motion on reversal).

    >>> b = Backlash(backlash_mm=0.05)
    >>> round(b.update(1.0), 3)
    0.95
    >>> round(b.update(0.97), 3)        # reversed by less than the backlash: no motion
    0.95
    >>> round(b.motor_for(0.90), 3), round(b.motor_for(1.2), 3)
    (0.9, 1.25)
    """

    def __init__(self, *, backlash_mm: float, carriage_mm: float = 0.0):
        self.backlash_mm = float(backlash_mm)
        self.carriage_mm = float(carriage_mm)

    def update(self, motor_mm: float) -> float:
        self.carriage_mm = min(max(self.carriage_mm, motor_mm - self.backlash_mm), motor_mm)
        return self.carriage_mm

    def motor_for(self, carriage_mm: float) -> float:
        if carriage_mm >= self.carriage_mm:
            return carriage_mm + self.backlash_mm
        return carriage_mm


def estimate_contact(positions_mm, forces_n, *, noise_n: float) -> tuple[float, float]:
    """First-contact position and initial stiffness from approach samples (carriage mm, force N).

    Fits the hinge F = k max(0, c - c0) by least squares over every candidate c0 (the force is flat noise
    before contact and rises linearly after it), so the contact is found between samples and not where the
    detection threshold happened to be crossed.

    Returns
    -------
    contact_mm : float, mm
    stiffness_n_per_mm : float, N/mm (NaN if it cannot be estimated)

    Examples
    --------
    >>> c = np.linspace(0, 2, 41); f = 0.1 * np.maximum(0, c - 1.23)
    >>> [round(v, 3) for v in estimate_contact(c, f, noise_n=1e-4)]
    [1.23, 0.1]
    """
    p = np.asarray(positions_mm, float)
    f = np.asarray(forces_n, float)
    order = np.argsort(p, kind="stable")
    p, f = p[order], f[order]
    if p.size < 3 or np.ptp(p) <= 0 or not np.any(f > 3.0 * noise_n):
        return float(p[-1]), float("nan")
    best = (np.inf, float(p[-1]), float("nan"))
    # candidate contacts between samples: refine the best one by the fitted line's own intercept
    for i in range(p.size - 2):
        after = slice(i, None)
        x, y = p[after] - p[i], f[after]
        k = float(np.dot(x, y) / max(np.dot(x, x), 1e-300))
        if k <= 0:
            continue
        sse = float(np.sum(f[:i] ** 2) + np.sum((y - k * x) ** 2))
        if sse < best[0]:
            best = (sse, float(p[i]), k)
    _, c0, k = best
    if not np.isfinite(k):
        return float(p[-1]), float("nan")
    # free intercept on the points after c0 gives the contact between samples
    use = p >= c0
    if use.sum() >= 2 and np.ptp(p[use]) > 0:
        k2, b2 = np.polyfit(p[use], f[use], 1)
        if k2 > 0:
            c1 = -b2 / k2
            if abs(c1 - c0) <= max(np.max(np.diff(p)) * 2, 1e-6):
                return float(c1), float(k2)
    return c0, k


def stiffening_ratio(deflection_over_length):
    """Tangent over secant stiffness, (dF/d delta) / (F / delta), of the end-loaded elastica at delta / L.

    Independent of E I (the elastica has one load number); 1 in the linear range, several times more as the
    tip turns toward vertical.  Used to turn a measured secant stiffness into the loop's tangent gain.

    >>> round(float(stiffening_ratio(0.01)), 3)
    1.0
    >>> bool(stiffening_ratio(0.6) > 2)
    True
    """
    y = np.clip(np.asarray(deflection_over_length, float), 1e-4, _Y_MAX)
    return np.interp(y, _Y_GRID, _G_GRID)


def _stiffening_table():
    import mechanics

    y = np.linspace(1e-3, 0.995 * float(mechanics.tip_state_for_alpha(
        mechanics.alpha_for_tip_angle(np.deg2rad(88.0)))[1]), 300)
    f = mechanics.force_for_deflection(y, length_mm=1.0, ei_nmm2=1.0)
    g = y * np.gradient(f, y) / f
    return y, g


_Y_GRID, _G_GRID = _stiffening_table()
_Y_MAX = float(_Y_GRID[-1])


class AdaptiveForceController:
    """Incremental force controller whose gain follows the specimen's stiffness.

    The step is ``(gain * e + integral_gain * sum e) / k`` with e the force error and k the tangent stiffness:
    the secant F / delta, re-estimated every period, times the elastica's tangent-to-secant ratio at
    delta / L (:func:`stiffening_ratio`).  Across the tube range k varies by more than 100x and within one
    test the elastica stiffens several-fold and the material relaxes, so no fixed gain fits.  The integral
    term takes up creep (the deflection keeps growing at constant force), which a pure incremental loop
    would lag.

    Parameters
    ----------
    target_n : float, N
    gain : float
        Fraction of the estimated correction applied per period.
    integral_gain : float
        Per period, on the summed error (only near the target, to avoid wind-up during loading).
    max_step_mm : float, mm
        Largest step per period (speed limit times period).
    stiffness_n_per_mm : float, N/mm
        Initial estimate (from the approach).
    free_length_mm : float, mm
        Loaded length, for the stiffening ratio.
    """

    def __init__(self, *, target_n: float, gain: float, max_step_mm: float, stiffness_n_per_mm: float,
                 free_length_mm: float, integral_gain: float = 0.08):
        self.free_length_mm = float(free_length_mm)
        self.target_n = float(target_n)
        self.gain = float(gain)
        self.integral_gain = float(integral_gain)
        self.max_step_mm = float(max_step_mm)
        self.k = float(stiffness_n_per_mm)
        self._integral = 0.0

    def step(self, force_n: float, deflection_mm: float) -> float:
        """Carriage step (mm, positive = more deflection) for this period."""
        if deflection_mm > 1e-3 and force_n > 0.05 * self.target_n:
            k_sec = force_n / deflection_mm
            self.k = 0.5 * self.k + 0.5 * k_sec  # smoothed: the secant of noisy samples jitters
        e = self.target_n - force_n
        if abs(e) < 0.05 * self.target_n:
            self._integral += e
        else:
            self._integral = 0.0
        k_tan = self.k * float(stiffening_ratio(max(deflection_mm, 0.0) / self.free_length_mm))
        step = (self.gain * e + self.integral_gain * self._integral) / max(k_tan, 1e-6)
        return float(np.clip(step, -self.max_step_mm, self.max_step_mm))
