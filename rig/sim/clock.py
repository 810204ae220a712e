"""The simulated rig's clock: a scaled clock, so a simulated test runs faster through the same wires.

The session, the procedure and the simulated world share one clock (:class:`rig.protocols.Clock`; a real
rig's is :class:`rig.clock.WallClock`).  Comms timeouts stay in wall time.
"""

from __future__ import annotations

import time


class ScaledClock:
    """Simulated time running ``time_scale`` times faster than the wall clock.

    Examples
    --------
    >>> c = ScaledClock(time_scale=100.0)
    >>> t0 = c.now(); c.sleep(0.5); 0.5 <= c.now() - t0 < 5.0
    True
    """

    def __init__(self, time_scale: float = 1.0):
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = float(time_scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.time_scale

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.time_scale)
