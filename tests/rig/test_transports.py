"""Drivers through real transports against the simulator: Modbus TCP, Modbus RTU on a pty, ASCII on a pty.

Exception replies, timeouts, corrupted frames, wrong units and a device that vanishes."""

import time

import pytest

from confkit import ConfigError
from rig.drivers.force import AsciiForceGauge, parse_gauge_reply
from rig.errors import CommsError, DeviceExceptionReply, UnitError
from rig.launch import open_rig
from rig.session import RigConnectError
from rig.sim.servers import free_tcp_port
from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink

from tests.rig.conftest import sim_config


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_vise_moves_through_the_wire(name):
    with open_rig(sim_config(name=name)) as s:
        ep = s.endpoints()["vise"]
        assert ep["transport"] == ("tcp" if name == "rig-sim.toml" else "rtu")
        st = s.vise.status()
        assert st.ready and not st.busy and st.position_mm == 0.0
        s.vise.move_to(2.5, speed_mm_s=10.0)
        assert s.vise.status().busy
        st = s.vise.wait_idle(timeout_s=10)
        assert st.in_position and st.position_mm == pytest.approx(2.5, abs=1 / 1600)
        # the world saw it: carriage trails the motor by the backlash when moving forward
        assert s.sim.axis.carriage_mm == pytest.approx(2.5 - 0.05, abs=1e-6)
        s.vise.move_by(-0.5)
        assert s.vise.wait_idle(timeout_s=10).position_mm == pytest.approx(2.0, abs=1 / 1600)
        s.vise.zero()
        assert s.vise.position_mm() == pytest.approx(0.0, abs=1 / 1600)
        s.vise.home()  # back to the home switch: the preset is undone
        assert s.vise.wait_idle(timeout_s=10).position_mm == pytest.approx(0.0, abs=1 / 1600)
        assert s.sim.axis.motor_mm == pytest.approx(0.0, abs=1e-9)


def test_stop_and_emergency_stop():
    with open_rig(sim_config()) as s:
        s.vise.move_to(50.0, speed_mm_s=5.0)
        s.clock.sleep(0.5)
        s.vise.emergency_stop()
        p = s.vise.status().position_mm
        s.clock.sleep(0.3)
        st = s.vise.status()
        assert not st.busy and st.position_mm == pytest.approx(p, abs=1e-3) and 1.0 < p < 5.0
        s.vise.move_to(50.0, speed_mm_s=5.0)
        s.clock.sleep(0.5)
        s.vise.stop()  # decelerating stop: a little further, then still
        st = s.vise.wait_idle(timeout_s=5)
        assert st.position_mm < 50.0 and not st.busy


def test_travel_limits_are_checked_before_anything_is_written():
    from rig.errors import TravelLimitError

    with open_rig(sim_config()) as s:
        before = s.links[next(iter(s.links))].requests
        with pytest.raises(TravelLimitError, match="travel limits"):
            s.vise.move_to(200.0)
        assert s.links[next(iter(s.links))].requests == before
        assert s.sim.axis.target_mm == 0.0


def test_overtravel_alarm_is_reported_and_cleared():
    # a config whose soft limits exceed the (simulated) hard limit: the drive stops with an alarm
    with open_rig(sim_config("vise.travel_mm=[0.0, 150.0]", "vise.speed_mm_s=20.0")) as s:
        s.vise.move_to(110.0)
        deadline = time.monotonic() + 10
        while not s.vise.status().alarm and time.monotonic() < deadline:
            time.sleep(0.01)
        st = s.vise.status()
        assert st.alarm and st.alarm_code == 0x66 and st.position_mm == pytest.approx(100.0, abs=1e-3)
        s.vise.clear_alarm()
        assert not s.vise.status().alarm


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_oriental_az_profile_through_the_wire(name):
    cfg = sim_config("vise.profile=profiles/vise-az.toml", name=name)
    with open_rig(cfg) as s:
        s.vise.move_to(1.25)
        assert s.vise.wait_idle(timeout_s=10).position_mm == pytest.approx(1.25, abs=1 / 1600)
        link, dev = s.vise.link, s.vise.device_id
        # feedback position at 0x00CC (Oriental's oml_mrtu.py), high word first: 1.25 mm = 2000 steps
        assert link.read_holding(0x00CC, 2, device_id=dev) == [0, 2000]
        # 0x0120, where the old profile read it (third-party code only), is not the AZ's feedback position
        with pytest.raises(DeviceExceptionReply):
            link.read_holding(0x0120, 2, device_id=dev)
        # the direct-data block holds what the driver wrote: absolute method, position, trigger and the
        # forwarding destination 0 (execution memory)
        block = link.read_holding(0x0058, 18, device_id=dev)
        assert block[2:4] == [0, 1] and block[4:6] == [0, 2000] and block[14:16] == [0, 1] and block[16:18] == [0, 0]
        s.vise.emergency_stop()
        s.vise.home()
        assert s.vise.wait_idle(timeout_s=10).position_mm == pytest.approx(0.0, abs=1 / 1600)


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_exception_replies_are_not_comms_faults(name):
    with open_rig(sim_config(name=name)) as s:
        link, dev = s.vise.link, s.vise.device_id
        retries = link.retries
        with pytest.raises(DeviceExceptionReply) as exc:
            link.read_holding(0x0100, 2, device_id=dev)  # no such register
        assert exc.value.exception_code == 2 and "illegal data address" in str(exc.value)
        with pytest.raises(DeviceExceptionReply):
            link.write_registers(0x0002, [0, 1], device_id=dev)  # the feedback position is read-only
        assert link.retries == retries  # an exception reply is an answer: no retry


def test_modbus_force_transmitter_tare_and_units():
    with open_rig(sim_config()) as s:
        r = s.force.read()
        assert r.unit == "N" and r.value == pytest.approx(0.05, abs=0.003)  # the load cell's offset
        s.force.tare()
        s.clock.sleep(0.05)
        assert abs(s.force.read().value) < 0.003
        assert s.force.check_unit() == "N"


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_wrong_units_are_refused(name):
    cfg = sim_config("sim.load_cell.unit='lbf'" if name == "rig-sim.toml" else "sim.load_cell.unit='lbF'",
                     name=name)
    with pytest.raises(RigConnectError) as exc:
        open_rig(cfg)
    msg = str(exc.value)
    assert name in msg and "key 'force'" in msg and "expects 'N'" in msg


def test_gauge_reply_parsing():
    assert parse_gauge_reply("0.373 N", unit="N") == 0.373
    with pytest.raises(UnitError):
        parse_gauge_reply("0.084 lbF", unit="N")
    with pytest.raises(ValueError):
        parse_gauge_reply("0#373 N", unit="N")


def test_ascii_gauge_on_a_pty():
    with open_rig(sim_config(name="rig-sim-serial.toml")) as s:
        assert isinstance(s.force, AsciiForceGauge)
        path = s.endpoints()["force"]["path"]
        assert path.startswith("/dev/pts/")
        s.force.tare()
        s.clock.sleep(0.05)
        r = s.force.read()
        assert r.unit == "N" and abs(r.value) < 0.003
        # a second client on the same pty sees the same protocol: CR out, CR LF back
        raw = s.force.link._port
        raw.write(b"?\r")
        line = raw.read_until(b"\r\n")
        assert line.endswith(b" N\r\n")


def test_corrupted_frames_are_retried_and_counted():
    for name in ("rig-sim.toml", "rig-sim-serial.toml"):
        with open_rig(sim_config("sim.faults.corrupt_rate=0.3", "vise.link.retries=8", "force.link.retries=8",
                                 name=name)) as s:
            before = s.retries
            for _ in range(30):
                s.vise.status()
                s.force.read()
            assert s.retries - before > 5, name


def test_timeouts_are_comms_errors():
    with open_rig(sim_config("sim.faults.drop_rate=0.5", "vise.link.retries=10", "force.link.retries=10")) as s:
        s.vise.link.retries_allowed = 0
        with pytest.raises(CommsError, match="no valid reply"):
            for _ in range(40):
                s.vise.status()


def test_vanishing_force_sensor():
    with open_rig(sim_config("sim.faults.force_dead_after_s=0.5", "force.link.retries=1")) as s:
        s.force.read()
        s.clock.sleep(0.6)
        with pytest.raises(CommsError):
            s.force.read()
        assert s.vise.status().ready  # the other device on the same line still answers


def test_vanishing_ascii_gauge():
    # opening a serial gauge takes a little simulated time (its connect command waits for a reply)
    with open_rig(sim_config("sim.faults.force_dead_after_s=3.0", "force.link.retries=1",
                             name="rig-sim-serial.toml")) as s:
        s.force.read()
        s.clock.sleep(s.sim.test_started_s + 3.1 - s.clock.now())
        with pytest.raises(CommsError, match="no valid reply"):
            s.force.read()


def test_unreachable_port_names_file_and_key():
    port = free_tcp_port()
    cfg = sim_config()
    real = cfg.model_copy(update={"sim": None, "vise": cfg.vise.model_copy(
        update={"link": cfg.vise.link.model_copy(update={"port": port})})})
    real._source = cfg.source
    with pytest.raises(ConfigError) as exc:
        open_rig(real)
    msg = str(exc.value)
    assert "rig-sim.toml" in msg and "key 'vise.link'" in msg and str(port) in msg


def test_links_directly():
    with pytest.raises(CommsError, match="cannot open serial port"):
        AsciiLink("/dev/does-not-exist").connect()
    with pytest.raises(CommsError, match="cannot reach"):
        ModbusLink(transport="tcp", port=free_tcp_port(), timeout_s=0.2).connect()


def _crc16(data: bytes) -> bytes:
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc.to_bytes(2, "little")


def test_rtu_frames_byte_for_byte():
    """Hand-built RTU frames (Modbus spec: function 3, CRC-16 low byte first) on the simulator's pty."""
    import serial

    assert _crc16(bytes.fromhex("010300000002")) == bytes.fromhex("C40B")  # the spec's textbook frame
    with open_rig(sim_config(name="rig-sim-serial.toml")) as s:
        path = s.endpoints()["vise"]["path"]
        s.vise.link.close()  # one owner per port: the raw client takes it over
        with serial.serial_for_url(path, baudrate=115200, timeout=1.0) as port:
            port.write(bytes.fromhex("010300000004") + _crc16(bytes.fromhex("010300000004")))
            reply = port.read(5 + 8)
            assert reply[:3] == bytes.fromhex("010308") and _crc16(reply[:-2]) == reply[-2:]
            assert reply[3:5] == bytes.fromhex("0005")  # status: ready | in position
            # exception reply: function | 0x80, code 2 (illegal data address)
            req = bytes.fromhex("010301000002")
            port.write(req + _crc16(req))
            reply = port.read(5)
            assert reply[:3] == bytes.fromhex("018302") and _crc16(reply[:3]) == reply[3:]


@pytest.mark.parametrize("order", ["big", "little"])
def test_float32_transmitter_in_either_word_order(order):
    cfg = sim_config("force.profile.net.type='float32'", "force.profile.scale=1.0",
                     f"force.profile.net.word_order='{order}'")
    with open_rig(cfg) as s:
        words = s.force.link.read_holding(0, 2, device_id=s.force.device_id)
        value = s.force.read().value
        assert value == pytest.approx(0.05, abs=0.003)
        hi_first = words if order == "big" else words[::-1]
        assert hi_first[0] >> 8 == 0x3D  # 0.05 as float32 is 0x3D4CCCCD: the high word carries the exponent


def test_unreachable_force_sensor_moves_nothing():
    """The vise answers (a simulated drive) but the force sensor's port is dead: open_rig refuses."""
    from rig.sim.clock import ScaledClock
    from rig.sim.servers import SimServers
    from rig.sim.world import SimWorld

    cfg = sim_config("vise.link.port=0", "force.kind='ascii'", "force.link.transport='ascii'",
                     "force.link.url='sim'", "force.link.retries=0",
                     "force.profile=profiles/gauge-mark10-series5.toml")
    world = SimWorld(cfg.sim, steps_per_mm=cfg.vise.steps_per_mm, clock=ScaledClock(10.0))
    with SimServers(world, cfg) as servers:
        ep = servers.endpoints["vise"]
        real = cfg.model_copy(update={
            "sim": None,
            "vise": cfg.vise.model_copy(update={"link": cfg.vise.link.model_copy(update={"port": ep.port})}),
            "force": cfg.force.model_copy(update={"link": cfg.force.link.model_copy(
                update={"url": "/dev/bendlab-no-such-gauge"})}),
        })
        real._source = "rig-test.toml"
        with pytest.raises(ConfigError) as exc:
            open_rig(real)
        assert "rig-test.toml" in str(exc.value) and "key 'force.link'" in str(exc.value)
        assert world.axis.motor_mm == 0.0 and world.axis.target_mm == 0.0 and not world.axis.busy


def test_simulated_link_must_be_the_simulators():
    with pytest.raises(ConfigError, match=r"key 'sim': cannot start .* link.url must be 'sim'"):
        open_rig(sim_config("vise.link.url='/dev/ttyUSB0'", name="rig-sim-serial.toml"))
