"""Open the rig a config describes: the one place that chooses between the real rig and the simulator.

Simulation is chosen in configuration: a rig config with a ``[sim]`` section is served by the simulator
(:func:`rig.sim.session.open_simulated_rig`), one without is a real rig (:func:`rig.session.open_session`).
Everything else (the procedure, the campaign, the commands) takes the session this returns and uses its
hooks, never asking which it got.  This module is outside rig's core (``pyproject.toml``'s import
contracts): it is the only one that may import both.
"""

from __future__ import annotations

from rig.config import RigConfig
from rig.protocols import Clock
from rig.session import RigSession, open_session


def open_rig(config: RigConfig, *, clock: Clock | None = None) -> RigSession:
    """Connect to the rig described by ``config``, starting its simulator if it has a ``[sim]`` section.

    Parameters
    ----------
    config : RigConfig
    clock : Clock, optional
        Defaults to a ScaledClock at ``sim.time_scale`` for a simulated rig, the wall clock otherwise.

    Returns
    -------
    RigSession
        A context manager; leaving it stops the axis (best effort), closes every port and stops the simulator.

    Raises
    ------
    RigConnectError
        (a ``confkit.ConfigError``) when a device cannot be reached or reports the wrong unit, naming the
        file and key; nothing has moved.
    """
    if config.sim is not None:
        # imported here: a real rig never loads the simulator (its servers, the renderer and OpenCV)
        from rig.sim.session import open_simulated_rig

        return open_simulated_rig(config, clock=clock)
    return open_session(config, clock=clock)
