"""The simulated devices as real servers: pymodbus servers (TCP on loopback, RTU on a pty) serving the
same register-map profiles the drivers use, and a Mark-10-style ASCII gauge on a pty.

All servers run in one asyncio event loop on a background thread, behind a plain API (``start()``,
``stop()``, ``endpoints``).  Every request first steps the :class:`~rig.sim.world.SimWorld` to the present.

Fault injection (``sim.faults``) acts on the replies as they leave: dropped (never sent), damaged (RTU: CRC
broken; TCP: transaction id changed, which a client must reject; ASCII: garbled), and the force sensor
going silent ``force_dead_after_s`` into a test.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
from dataclasses import dataclass, field

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from rig.drivers.maps import ForceProfile, ViseProfile
from rig.drivers.registers import Register, decode, encode
from rig.sim.pty import Pty, pump
from rig.sim.world import UNIT_PER_N, SimWorld

log = logging.getLogger(__name__)


@dataclass
class Endpoint:
    """Where a simulated device answers, and what it serves (for ``bendlab sim --json``)."""

    device: str
    transport: str
    device_id: int | None
    host: str | None = None
    port: int | None = None
    path: str | None = None
    profile: str | None = None
    registers: dict = field(default_factory=dict)

    def to_json_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items()}


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port nothing listens on right now (the OS picks it)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _register_blocks(specs: dict[str, Register], readonly: set[str]) -> list[SimData]:
    out = []
    for name, spec in sorted(specs.items(), key=lambda kv: kv[1].address):
        out.append(SimData(spec.address, count=spec.count, values=0, datatype=DataType.REGISTERS,
                           readonly=name in readonly))
    return out


def _unique(specs: dict[str, Register]) -> dict[str, Register]:
    """Drop aliases (two names for one address), keeping the first."""
    seen, out = set(), {}
    for name, spec in specs.items():
        if spec.address not in seen:
            seen.add(spec.address)
            out[name] = spec
    return out


def _put(regs: list[int], start: int, spec: Register, value) -> None:
    for i, w in enumerate(encode(value, spec)):
        regs[spec.address - start + i] = w


def _get(regs: list[int], start: int, spec: Register):
    return decode(regs[spec.address - start: spec.address - start + spec.count], spec)


def _covers(address: int, count: int, spec: Register) -> bool:
    return address <= spec.address and spec.address + spec.count <= address + count


def vise_device(world: SimWorld, profile: ViseProfile, device_id: int) -> SimDevice:
    """A drive serving ``profile`` over the simulated axis."""
    regs = profile.registers
    bits = profile.status_bits
    readonly = {"status", "position", "alarm_code"}
    order = ["estop", "stop", "home", "zero", "clear_alarm"]

    async def action(fc, start, address, count, current, set_values):
        with world.lock:
            world.advance()
            ax = world.axis
            if set_values is None:
                st = (1 << bits.ready) * (not ax.alarm_code) | (1 << bits.busy) * ax.busy \
                    | (1 << bits.in_position) * ax.in_position | (1 << bits.alarm) * bool(ax.alarm_code)
                _put(current, start, regs["status"], st)
                _put(current, start, regs["position"], ax.position_steps)
                if "alarm_code" in regs:
                    _put(current, start, regs["alarm_code"], ax.alarm_code)
                return None
            for i, v in enumerate(set_values):
                current[address - start + i] = v
            trig = regs["trigger"]
            if _covers(address, count, trig) and _get(current, start, trig) == profile.trigger_value:
                ax.move_to_steps(_get(current, start, regs["target"]),
                                 speed_steps_s=_get(current, start, regs["speed"]),
                                 accel_steps_s2=_get(current, start, regs["accel"]))
                return None
            for name in order:
                first = profile.commands[name][0]
                spec = regs[first.reg]
                if _covers(address, count, spec) and _get(current, start, spec) == first.value:
                    getattr(ax, name)()
                    break
        return None

    return SimDevice(device_id, simdata=_register_blocks(_unique(regs), readonly), action=action)


def force_device(world: SimWorld, profile: ForceProfile, device_id: int) -> SimDevice:
    """A weighing transmitter serving ``profile`` over the simulated load cell."""
    unit = world.config.load_cell.unit
    code = next((int(c) for c, u in profile.unit_codes.items() if u == unit), 0xFF)
    factor = UNIT_PER_N.get(unit, 1.0)
    specs = {"net": profile.net, "unit": profile.unit, **profile.registers}
    tare_spec = profile.spec(profile.tare.reg)

    async def action(fc, start, address, count, current, set_values):
        if set_values is None:
            value = world.sensor_n() * factor / profile.scale
            _put(current, start, profile.net, value)
            _put(current, start, profile.unit, code)
            return None
        for i, v in enumerate(set_values):
            current[address - start + i] = v
        if _covers(address, count, tare_spec):
            if _get(current, start, tare_spec) != profile.tare.value:
                return ExcCodes.ILLEGAL_VALUE
            world.tare()
        return None

    return SimDevice(device_id, simdata=_register_blocks(_unique(specs), {"net", "unit"}), action=action)


class _Faults:
    """Decides, reply by reply, what the wire does to it (seeded)."""

    def __init__(self, world: SimWorld, force_ids: set[int]):
        self.world, self.cfg, self.force_ids = world, world.config.faults, force_ids
        self.rng = world.fault_rng
        self.dropped = self.corrupted = 0

    def verdict(self, device_id: int | None, *, is_force: bool = False) -> str:
        if (is_force or device_id in self.force_ids) and self.world.force_dead():
            return "dead"
        r = self.rng.random()
        if r < self.cfg.drop_rate:
            self.dropped += 1
            return "drop"
        if r < self.cfg.drop_rate + self.cfg.corrupt_rate:
            self.corrupted += 1
            return "corrupt"
        return "ok"

    def rtu(self, sending: bool, data: bytes) -> bytes:
        if not sending or not data:
            return data
        v = self.verdict(data[0])
        if v in ("dead", "drop"):
            return b""
        if v == "corrupt":
            return data[:-1] + bytes([data[-1] ^ 0x5A])  # CRC no longer matches
        return data

    def tcp(self, sending: bool, data: bytes) -> bytes:
        if not sending or len(data) < 7:
            return data
        v = self.verdict(data[6])
        if v in ("dead", "drop"):
            return b""
        if v == "corrupt":
            return bytes([data[0] ^ 0xFF, data[1] ^ 0xFF]) + data[2:]
        return data


class SimServers:
    """Start the simulated devices a rig config asks for.

    Devices whose links share a TCP port (or the RTU bus pty, ``url = "sim"``) share one server, as
    devices on one RS-485 line would.  ``port = 0`` picks a free loopback port.
    """

    def __init__(self, world: SimWorld, config):
        self.world, self.config = world, config
        self.endpoints: dict[str, Endpoint] = {}
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="bendlab-sim", daemon=True)
        self._servers = []
        self._ptys: list[Pty] = []
        self.faults = _Faults(world, set())  # the ASCII gauge's; each Modbus server gets its own below

    def __enter__(self) -> "SimServers":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> dict[str, Endpoint]:
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(self._start(), self._loop)
        fut.result(timeout=30)
        return self.endpoints

    def _modbus_devices(self):
        cfg = self.config
        out = [("vise", cfg.vise.link, vise_device(self.world, cfg.vise.profile, cfg.vise.link.device_id),
                cfg.vise.profile)]
        if cfg.force.kind == "modbus":
            out.append(("force", cfg.force.link,
                        force_device(self.world, cfg.force.profile, cfg.force.link.device_id), cfg.force.profile))
        return out

    async def _start(self) -> None:
        groups: dict[tuple, list] = {}
        for name, link, dev, profile in self._modbus_devices():
            if link.transport == "tcp":
                key = ("tcp", link.host, link.port)
            else:
                if link.url != "sim":
                    raise ValueError(f"simulated {name}: link.url must be 'sim' (the simulator's pty), "
                                     f"got {link.url!r}")
                key = ("rtu",)
            groups.setdefault(key, []).append((name, link, dev, profile))
        for key, members in groups.items():
            devices = [m[2] for m in members]
            # the force sensor's silence applies to its own id on its own line only
            faults = _Faults(self.world, {m[1].device_id for m in members if m[0] == "force"})
            if key[0] == "tcp":
                host, port = key[1], key[2] or free_tcp_port(key[1])
                server = ModbusTcpServer(devices, address=(host, port), trace_packet=faults.tcp)
                where = {"host": host, "port": port}
            else:
                a, b = Pty(), Pty()
                self._ptys += [a, b]
                self._loop.add_reader(a.master, pump, a.master, b.master)
                self._loop.add_reader(b.master, pump, b.master, a.master)
                server = ModbusSerialServer(devices, port=a.path, baudrate=members[0][1].baudrate,
                                            trace_packet=faults.rtu)
                where = {"path": b.path}
            await server.serve_forever(background=True)
            self._servers.append(server)
            for name, link, _, profile in members:
                regs = profile.registers if name == "vise" else {"net": profile.net, "unit": profile.unit,
                                                                 **profile.registers}
                self.endpoints[name] = Endpoint(
                    device=name, transport=key[0], device_id=link.device_id, profile=profile.name,
                    registers={k: r.model_dump() for k, r in regs.items()}, **where)
        if self.config.force.kind == "ascii":
            if self.config.force.link.url != "sim":
                raise ValueError("simulated force gauge: force.link.url must be 'sim'")
            p = Pty()
            self._ptys.append(p)
            gauge = _AsciiGauge(self.world, p.master, self.faults)
            self._loop.add_reader(p.master, gauge.on_readable)
            self.endpoints["force"] = Endpoint(
                device="force", transport="ascii", device_id=None, path=p.path, profile="mark10-ascii",
                registers={"?": "reading '<value> <unit>' CR LF", "Z": "zero (no reply)"})

    def stop(self) -> None:
        if not self._thread.is_alive():
            return

        async def shutdown():
            for s in self._servers:
                try:
                    await s.shutdown()
                except Exception:  # already closed
                    pass
            for p in self._ptys:
                self._loop.remove_reader(p.master)

        try:
            asyncio.run_coroutine_threadsafe(shutdown(), self._loop).result(timeout=10)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)
            for p in self._ptys:
                p.close()
            self._loop.close()


class _AsciiGauge:
    """Mark-10-style command set on a pty master: ``?`` -> ``'0.3730 N'``, ``Z`` zeroes."""

    def __init__(self, world: SimWorld, fd: int, faults: _Faults):
        self.world, self.fd, self.faults = world, fd, faults
        self.buf = b""

    def on_readable(self) -> None:
        import os

        try:
            self.buf += os.read(self.fd, 1024)
        except (BlockingIOError, OSError):
            return
        while b"\r" in self.buf:
            line, self.buf = self.buf.split(b"\r", 1)
            reply = self.handle(line.strip().decode("ascii", "replace"))
            if reply is None:
                continue
            v = self.faults.verdict(None, is_force=True)
            if v in ("dead", "drop"):
                continue
            if v == "corrupt":
                reply = reply.replace(".", "#", 1)
            try:
                os.write(self.fd, reply.encode("ascii") + b"\r\n")
            except OSError:
                pass

    def handle(self, cmd: str) -> str | None:
        unit = self.world.config.load_cell.unit
        if cmd == "?":
            return f"{self.world.sensor_n() * UNIT_PER_N.get(unit, 1.0):.4f} {unit}"
        if cmd == "Z":
            if not self.world.force_dead():
                self.world.tare()
            return None
        if not cmd:
            return None
        return "E"
