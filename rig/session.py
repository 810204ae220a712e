"""Open a rig session: connect the links and the drivers of the devices a rig config names.

``open_session(config)`` is a context manager; leaving it stops the axis (best effort) and closes every port.
One link per port: devices on the same TCP address or serial line share it (and its lock), as devices on one
RS-485 bus must.

This is the real rig's path and the core of every rig: it never starts the simulator.  A config with a
``[sim]`` section is opened by :func:`rig.sim.session.open_simulated_rig`, which starts the simulated devices
and then calls :func:`open_session` with :class:`RigHooks` (where the devices are served, the simulated
camera, the simulator's specimen loader and ground truth).  :func:`rig.launch.open_rig` picks one of the two
from the config; callers use that.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Mapping

from confkit import ConfigError
from rig.camera import Camera, CameraConfig, CameraConfigError, CameraError, open_camera
from rig.clock import WallClock
from rig.config import LinkConfig, RigConfig
from rig.drivers.force import AsciiForceGauge, ModbusForceSensor
from rig.drivers.vise import ModbusVise
from rig.errors import CommsError, RigError
from rig.protocols import Clock, ForceSensor, SpecimenLoader, Vise
from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink

log = logging.getLogger(__name__)


class RigConnectError(ConfigError, RigError):
    """A configured device cannot be reached; names the config file and the link's key."""


@dataclass(frozen=True)
class RigHooks:
    """What the backend of a rig adds to its session; the defaults are a real rig's.

    The simulator passes its own (:func:`rig.sim.session.open_simulated_rig`), so that nothing above the
    session asks whether the rig is simulated: it calls the hooks, or does without when they are None (the
    way the bend test's ``capture`` hook is injected).

    Attributes
    ----------
    links : mapping of section ("vise", "force") to LinkConfig
        Where a device really is, when not where its config says (the simulator's servers).
    open_camera : callable (CameraConfig) -> Camera
        Opens the ``[camera]`` table's camera.
    specimen_loader : SpecimenLoader, optional
        Puts the tube in the rig (the simulated world); None on a real rig, where the operator does.
    truth : callable () -> dict, optional
        The simulator's ground truth, recorded with a test (``BendRecord.sim``).
    bench_operator : rig.check.Operator, optional
        Hands for ``bendlab rig check`` (press the platform, clamp a stiff rod); None: a person.
    sim : object, optional
        The simulator's control channel (the ``rig.sim.world.SimWorld``) for tests and simulation tools;
        client code uses the hooks above, never this.
    endpoints : mapping of device -> dict
        Where the simulated devices are served (JSON-ready), for ``session.endpoints()``.
    close : callable (), optional
        Called when the session closes, after the links (stops the simulator).
    """

    links: Mapping[str, LinkConfig] = field(default_factory=dict)
    open_camera: Callable[[CameraConfig], Camera] = open_camera
    specimen_loader: SpecimenLoader | None = None
    truth: Callable[[], dict] | None = None
    bench_operator: object | None = None
    sim: object | None = None
    endpoints: Mapping[str, dict] = field(default_factory=dict)
    close: Callable[[], None] | None = None


@dataclass
class RigSession:
    """An open rig: devices typed by :mod:`rig.protocols`, and the hooks of its backend (:class:`RigHooks`).

    ``specimen_loader`` (None on a real rig) puts a tube in the rig, ``truth()`` gives the simulator's ground
    truth (None on a real rig), ``sim`` is the simulator's control channel for tests (None on a real rig).
    """

    config: RigConfig
    clock: Clock
    vise: Vise
    force: ForceSensor
    camera: Camera | None = None
    hooks: RigHooks = field(default_factory=RigHooks)
    links: dict = field(default_factory=dict)

    @property
    def specimen_loader(self) -> SpecimenLoader | None:
        return self.hooks.specimen_loader

    @property
    def bench_operator(self):
        return self.hooks.bench_operator

    @property
    def sim(self):
        return self.hooks.sim

    def truth(self) -> dict | None:
        """The simulator's ground truth now (material, geometry, state), or None on a real rig."""
        return None if self.hooks.truth is None else self.hooks.truth()

    @property
    def retries(self) -> int:
        """Comms retries so far, over every link."""
        return sum(link.retries for link in self.links.values())

    def endpoints(self) -> dict:
        """Where the simulated devices are served, by device (empty on a real rig)."""
        return dict(self.hooks.endpoints)

    def close(self) -> None:
        if self.camera is not None:
            try:
                self.camera.close()
            except Exception:  # the camera must not keep the rig open
                log.exception("closing the camera failed")
        for link in self.links.values():
            link.close()
        if self.hooks.close is not None:
            self.hooks.close()

    def __enter__(self) -> "RigSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _link_key(link: LinkConfig) -> tuple:
    return ("tcp", link.host, link.port) if link.transport == "tcp" else (link.transport, link.url)


def _open_link(link: LinkConfig):
    if link.transport == "ascii":
        return AsciiLink(link.url, baudrate=link.baudrate, parity=link.parity, stopbits=link.stopbits,
                         timeout_s=link.timeout_s, retries=link.retries)
    return ModbusLink(transport=link.transport, host=link.host, port=link.port, url=link.url,
                      baudrate=link.baudrate, parity=link.parity, stopbits=link.stopbits,
                      timeout_s=link.timeout_s, retries=link.retries)


def open_session(config: RigConfig, *, clock: Clock | None = None, hooks: RigHooks | None = None) -> RigSession:
    """Connect to the devices ``config`` names (or ``hooks.links`` moves) and open its camera.

    Parameters
    ----------
    config : RigConfig
    clock : Clock, optional
        The session clock; the wall clock by default.
    hooks : RigHooks, optional
        A backend's additions (the simulator's); a real rig's by default.

    Raises
    ------
    RigConnectError
        (a ``confkit.ConfigError``) when a device cannot be reached or reports the wrong unit, naming the
        file and key; nothing has moved.
    confkit.ConfigError
        A ``[camera]`` table that cannot work.
    ValueError
        A simulated rig's config without the simulator's hooks (open it with :func:`rig.launch.open_rig`).
    """
    hooks = hooks or RigHooks()
    if config.sim is not None and hooks.sim is None:
        raise ValueError(f"{config.source}: a rig config with [sim] is opened by rig.launch.open_rig "
                         "(the simulator serves its devices)")
    clock = clock if clock is not None else WallClock()
    links: dict = {}
    try:
        vlink = hooks.links.get("vise", config.vise.link)
        flink = hooks.links.get("force", config.force.link)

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
        session = RigSession(config=config, clock=clock, vise=vise, force=force, hooks=hooks, links=links)
    except BaseException:
        for link in links.values():
            link.close()
        raise
    if config.camera is not None:
        try:
            session.camera = hooks.open_camera(config.camera)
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
