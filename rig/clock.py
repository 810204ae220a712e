"""The wall clock: the session clock of a real rig (the simulator's scaled clock is :mod:`rig.sim.clock`).

The session, the procedure and (in simulation) the world share one clock that satisfies
:class:`rig.protocols.Clock`.  Comms timeouts stay in wall time.
"""

from __future__ import annotations

import time


class WallClock:
    """Real time (``time.monotonic``)."""

    time_scale = 1.0

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
