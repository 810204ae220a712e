"""Open the simulated rig: start the simulated devices a rig config's ``[sim]`` asks for, then the ordinary
session (:func:`rig.session.open_session`) on the addresses they are served at, with the simulator's hooks.

The drivers never know they are simulated: they talk to real servers.  What only a simulation has (loading
the specimen by hand, its ground truth, hands for the bring-up check, the world itself for tests) reaches the
session as :class:`rig.session.RigHooks`, the simulator's control channel.
"""

from __future__ import annotations

from functools import partial

from rig.config import LinkConfig, RigConfig
from rig.protocols import Clock
from rig.session import RigConnectError, RigHooks, RigSession, open_session
from rig.sim.camera import open_rig_camera
from rig.sim.clock import ScaledClock
from rig.sim.operator import SimOperator
from rig.sim.servers import Endpoint, SimServers
from rig.sim.world import SimWorld


def start_simulated_devices(config: RigConfig, *, clock: Clock | None = None) -> tuple[SimWorld, SimServers]:
    """The simulated world of ``config.sim`` and its devices, served (``bendlab sim`` serves only these).

    Parameters
    ----------
    config : RigConfig
        With a ``[sim]`` section.
    clock : Clock, optional
        Defaults to a ScaledClock at ``sim.time_scale``.

    Raises
    ------
    ValueError, OSError
        A link the simulator cannot serve, a port in use; nothing is left running.
    """
    if config.sim is None:
        raise ValueError(f"{config.source}: key 'sim': missing; the simulated devices need a [sim] section")
    clock = clock if clock is not None else ScaledClock(config.sim.time_scale)
    world = SimWorld(config.sim, steps_per_mm=config.vise.steps_per_mm, clock=clock,
                     clamp_length_mm=config.vise.clamp_length_mm)
    servers = SimServers(world, config)
    try:
        servers.start()
    except BaseException:
        servers.stop()
        raise
    return world, servers


def _served_at(link: LinkConfig, endpoint: Endpoint | None) -> LinkConfig:
    """``link`` moved to where the simulator serves its device."""
    if endpoint is None:
        return link
    if endpoint.transport == "tcp":
        return link.model_copy(update={"host": endpoint.host, "port": endpoint.port})
    return link.model_copy(update={"url": endpoint.path})


def open_simulated_rig(config: RigConfig, *, clock: Clock | None = None) -> RigSession:
    """Start the simulated rig of ``config`` and open a session on it; closing the session stops it.

    Parameters
    ----------
    config : RigConfig
        With a ``[sim]`` section.
    clock : Clock, optional
        Defaults to a ScaledClock at ``sim.time_scale``, shared by the world, the session and the procedure.

    Raises
    ------
    RigConnectError
        The simulated devices cannot start (key ``sim``), or a device does not answer (as
        :func:`rig.session.open_session`).
    """
    if clock is None and config.sim is not None:
        clock = ScaledClock(config.sim.time_scale)
    try:
        world, servers = start_simulated_devices(config, clock=clock)
    except (ValueError, OSError) as exc:  # a link the simulator cannot serve, a port in use
        raise RigConnectError(f"{config.source}: key 'sim': cannot start the simulated devices: {exc}",
                              path=config.source, key="sim") from None
    served = servers.endpoints
    hooks = RigHooks(
        links={section: _served_at(getattr(config, section).link, served.get(section))
               for section in ("vise", "force")},
        open_camera=partial(open_rig_camera, world=world), specimen_loader=world, truth=world.truth,
        bench_operator=SimOperator(world), sim=world,
        endpoints={name: ep.to_json_dict() for name, ep in served.items()}, close=servers.stop)
    try:
        return open_session(config, clock=clock, hooks=hooks)
    except BaseException:
        servers.stop()  # idempotent: a session that opened and failed on its camera has stopped it already
        raise
