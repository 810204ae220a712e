"""The simulator's hands for ``bendlab rig check``: an :class:`rig.check.Operator` acting in the simulated
world.  The simulated rig's session carries one (``session.bench_operator``); a real rig's check asks a
person."""

from __future__ import annotations

import mechanics
from rig.check import STIFF_SPECIMEN_MM


class SimOperator:
    """Presses the platform with ``press_n`` for ``press_s`` (session s), clamps a solid rod for the ceiling
    step.  ``world`` is the ``rig.sim.world.SimWorld``."""

    def __init__(self, world, *, press_n: float = 0.1, press_s: float = 1.0):
        self.world, self.press_n, self.press_s = world, press_n, press_s

    def press_platform(self, timeout_s: float) -> None:
        self.world.press(self.press_n, duration_s=self.press_s)

    def stiff_specimen(self):
        tube = mechanics.Tube.uniform(*STIFF_SPECIMEN_MM)
        self.world.load_specimen(tube, sample_id="rig-check stiff rod")
        return tube
