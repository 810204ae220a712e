"""Open a rig: start the simulated devices if the config says so, connect the links and the drivers.

``open_rig(config)`` is a context manager; leaving it stops the axis (best effort), closes every port and
stops the simulator.  One link per port: devices on the same TCP address or serial line share it (and its
lock), as devices on one RS-485 bus must.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from confkit import ConfigError
from rig.config import LinkConfig, RigConfig
from rig.drivers.force import AsciiForceGauge, ModbusForceSensor
from rig.drivers.vise import ModbusVise
from rig.errors import CommsError, RigError
from rig.clock import WallClock
from rig.sim.clock import ScaledClock
from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink

log = logging.getLogger(__name__)


class RigConnectError(ConfigError, RigError):
    """A configured device cannot be reached; names the config file and the link's key."""


@dataclass
class RigSession:
    """An open rig.  ``vise`` and ``force`` follow :mod:`rig.protocols`; ``sim`` is the SimWorld or None."""

    config: RigConfig
    clock: object
    vise: ModbusVise
    force: object
    camera: object | None = None
    sim: object | None = None
    servers: object | None = None
    links: dict = field(default_factory=dict)

    @property
    def retries(self) -> int:
        """Comms retries so far, over every link."""
        return sum(link.retries for link in self.links.values())

    def endpoints(self) -> dict:
        return {} if self.servers is None else {k: e.to_json_dict() for k, e in self.servers.endpoints.items()}

    def close(self) -> None:
        if self.camera is not None:
            try:
                self.camera.close()
            except Exception:  # the camera must not keep the rig open
                log.exception("closing the camera failed")
        for link in self.links.values():
            link.close()
        if self.servers is not None:
            self.servers.stop()

    def __enter__(self) -> "RigSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _resolve(link: LinkConfig, endpoint) -> LinkConfig:
    if endpoint is None:
        return link
    if endpoint.transport == "tcp":
        return link.model_copy(update={"host": endpoint.host, "port": endpoint.port})
    return link.model_copy(update={"url": endpoint.path})


def _link_key(link: LinkConfig) -> tuple:
    return ("tcp", link.host, link.port) if link.transport == "tcp" else (link.transport, link.url)


def _open_link(link: LinkConfig):
    if link.transport == "ascii":
        return AsciiLink(link.url, baudrate=link.baudrate, parity=link.parity, stopbits=link.stopbits,
                         timeout_s=link.timeout_s, retries=link.retries)
    return ModbusLink(transport=link.transport, host=link.host, port=link.port, url=link.url,
                      baudrate=link.baudrate, parity=link.parity, stopbits=link.stopbits,
                      timeout_s=link.timeout_s, retries=link.retries)


def open_rig(config: RigConfig, *, clock=None) -> RigSession:
    """Connect to the rig described by ``config`` (starting its simulator if it has a ``[sim]`` section).

    Parameters
    ----------
    config : RigConfig
    clock : Clock, optional
        Defaults to a ScaledClock at ``sim.time_scale`` for a simulated rig, the wall clock otherwise.

    Raises
    ------
    RigConnectError
        (a ``confkit.ConfigError``) when a device cannot be reached or reports the wrong unit, naming the
        file and key; nothing has moved.
    """
    if clock is None:
        clock = ScaledClock(config.sim.time_scale) if config.sim is not None else WallClock()
    world = servers = None
    links: dict = {}
    try:
        if config.sim is not None:
            from rig.sim.servers import SimServers
            from rig.sim.world import SimWorld

            world = SimWorld(config.sim, steps_per_mm=config.vise.steps_per_mm, clock=clock,
                             clamp_length_mm=config.vise.clamp_length_mm)
            servers = SimServers(world, config)
            try:
                servers.start()
            except (ValueError, OSError) as exc:  # a link the simulator cannot serve, a port in use
                raise RigConnectError(f"{config.source}: key 'sim': cannot start the simulated devices: {exc}",
                                      path=config.source, key="sim") from None
        ep = servers.endpoints if servers is not None else {}
        vlink = _resolve(config.vise.link, ep.get("vise"))
        flink = _resolve(config.force.link, ep.get("force"))

        def link_for(section: str, lc: LinkConfig):
            key = _link_key(lc)
            if key not in links:
                link = _open_link(lc)
                try:
                    link.connect()
                except CommsError as exc:
                    raise RigConnectError(
                        f"{config.source}: key '{section}.link': {exc}; expected a reachable "
                        f"{lc.transport} device", path=config.source, key=f"{section}.link") from None
                links[key] = link
            return links[key]

        v = config.vise
        vise = ModbusVise(link_for("vise", vlink), device_id=vlink.device_id, profile=v.profile,
                          steps_per_mm=v.steps_per_mm, speed_mm_s=v.speed_mm_s, accel_mm_s2=v.accel_mm_s2,
                          travel_mm=v.travel_mm)
        if config.force.kind == "modbus":
            force = ModbusForceSensor(link_for("force", flink), device_id=flink.device_id,
                                      profile=config.force.profile, unit=config.force.unit, clock=clock.now)
        else:
            force = AsciiForceGauge(link_for("force", flink), profile=config.force.profile,
                                    unit=config.force.unit, clock=clock.now)
        # both devices must answer (the force sensor set up and in the right unit) before anything moves
        for section, probe in (("vise", vise.status), ("force", force.connect)):
            try:
                probe()
            except RigError as exc:
                raise RigConnectError(f"{config.source}: key '{section}': {exc}", path=config.source,
                                      key=section) from None
        session = RigSession(config=config, clock=clock, vise=vise, force=force, sim=world, servers=servers,
                             links=links)
    except BaseException:
        for link in links.values():
            link.close()
        if servers is not None:
            servers.stop()
        raise
    if config.camera is not None:
        from rig.camera import CameraConfigError, CameraError, open_camera  # imported late on purpose

        try:
            if world is not None:
                from rig.sim.camera import open_rig_camera

                session.camera = open_rig_camera(config.camera, world=world)
            else:
                session.camera = open_camera(config.camera)
        except BaseException as exc:
            session.close()
            # the commands report config errors (exit 2) and devices that do not answer (exit 3) by key
            if isinstance(exc, CameraConfigError):
                raise ConfigError(f"{config.source}: key 'camera': {exc}", path=config.source, key="camera") from None
            if isinstance(exc, CameraError):
                raise RigConnectError(f"{config.source}: key 'camera': {exc}", path=config.source,
                                      key="camera") from None
            raise
    return session
