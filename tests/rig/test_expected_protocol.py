"""The drivers byte for byte against recorded request/reply pairs (tests/rig/expected_protocol.py).

The frames are written out from the vendors' documents as the profiles cite them (configs/profiles/*.toml):
Oriental Motor AZ direct data from 0x0058 as nine 32-bit values high word first, driver output status at
0x007E, feedback position at 0x00CC, P-PRESET at 0x018A written 1 then 0; the Laumas TLU's net weight at
40010/40011 in the manual's numbering (wire address 9); the Mark-10 Series 5's ``?C`` reading query and
``CUR`` mode command, CR-terminated, replies CR LF.  Nothing simulates a device here.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from rig.drivers.force import AsciiForceGauge, ModbusForceSensor
from rig.drivers.maps import ForceProfile, GaugeProfile, ViseProfile
from rig.drivers.vise import ModbusVise
from rig.errors import CommsError, DeviceExceptionReply, UnitError
from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink
from tests.rig.expected_protocol import ExpectedProtocol, crc16_modbus, rtu

PROFILES = Path(__file__).resolve().parents[2] / "configs" / "profiles"


def _profile(cls, name):
    return cls.model_validate(tomllib.loads((PROFILES / name).read_text()))


def _az_vise(path, *, retries=0):
    # the AZ's line is 8E1 (rig-az.toml); a Linux pty refuses parity (tcsetattr: EINVAL), so 8N1 here
    link = ModbusLink(transport="rtu", url=path, baudrate=115200, parity="N", timeout_s=0.3, retries=retries)
    vise = ModbusVise(link, device_id=1, profile=_profile(ViseProfile, "vise-az.toml"), steps_per_mm=100.0,
                      speed_mm_s=5.0, accel_mm_s2=50.0, travel_mm=(-5.0, 40.0))
    return link, vise


def _on_az(pairs, act, *, retries=0):
    """Run ``act(vise)`` on an AZ drive that answers ``pairs``; checks the wire, returns (link, act's result)."""
    wire = ExpectedProtocol(pairs)
    with wire as path:
        link, vise = _az_vise(path, retries=retries)
        with link:
            result = act(vise)
    wire.verify()
    return link, result


def test_the_crc_helper_gives_the_specifications_example():
    assert crc16_modbus(bytes.fromhex("01 03 00 00 00 0A")) == bytes.fromhex("C5 CD")


def test_az_absolute_move_is_one_direct_data_write_with_the_trigger_in_it():
    # 12.5 mm at 100 steps/mm = 1250 steps; 5 mm/s = 500 Hz; 50 mm/s^2 = 5000 Hz/s (0.001 kHz/s units)
    data = ("00000000" "00000001" "000004E2" "000001F4" "00001388" "00001388" "000003E8" "00000001" "00000000")
    request = rtu("01 10 0058 0012 24" + data)
    reply = rtu("01 10 0058 0012")
    _on_az([(request, reply)], lambda vise: vise.move_to(12.5))


def test_az_status_reads_status_then_position_and_decodes_a_negative_position():
    # R-OUT 0x4020: READY (bit 5) and IN-POS (bit 14); position -250 steps = FFFF FF06 (high word first)
    _, st = _on_az([(rtu("01 03 007E 0002"), rtu("01 03 04 0000 4020")),
                    (rtu("01 03 00CC 0002"), rtu("01 03 04 FFFF FF06"))], lambda vise: vise.status())
    assert st.position_mm == pytest.approx(-2.5)
    assert st.ready and st.in_position and not st.busy and not st.alarm


def test_az_alarm_bit_reads_the_present_alarm_code():
    # ALM-A (bit 7) set: the present alarm at 0x0080 is read as well (0x30: overload on the AZ)
    _, st = _on_az([(rtu("01 03 007E 0002"), rtu("01 03 04 0000 00A0")),
                    (rtu("01 03 00CC 0002"), rtu("01 03 04 0000 0000")),
                    (rtu("01 03 0080 0002"), rtu("01 03 04 0000 0030"))], lambda vise: vise.status())
    assert st.alarm and st.alarm_code == 0x30


def test_az_zero_writes_the_preset_edge_and_reads_the_position_back():
    _on_az([(rtu("01 10 018A 0002 04 00000001"), rtu("01 10 018A 0002")),
            (rtu("01 10 018A 0002 04 00000000"), rtu("01 10 018A 0002")),
            (rtu("01 03 00CC 0002"), rtu("01 03 04 0000 0000"))], lambda vise: vise.zero())


def test_an_exception_reply_is_a_device_error_and_is_not_retried():
    # 0x90 = function 16 with the error bit; code 2, illegal data address
    wire = ExpectedProtocol([(rtu("01 10 018A 0002 04 00000001"), rtu("01 90 02"))])
    with wire as path:
        link, vise = _az_vise(path, retries=2)
        with link, pytest.raises(DeviceExceptionReply, match="illegal data address") as info:
            vise.zero()
    wire.verify()
    assert info.value.exception_code == 2 and link.retries == 0


def test_a_reply_with_a_bad_crc_is_retried_and_counted():
    good = rtu("01 03 04 FFFF FF06")
    bad = good[:-1] + bytes([good[-1] ^ 0xFF])
    link, position_mm = _on_az([(rtu("01 03 00CC 0002"), bad), (rtu("01 03 00CC 0002"), good)],
                               lambda vise: vise.position_mm(), retries=1)
    assert position_mm == pytest.approx(-2.5)
    assert link.retries == 1


def test_a_silent_device_is_a_comms_error_after_the_configured_tries():
    wire = ExpectedProtocol([(rtu("01 03 00CC 0002"), None), (rtu("01 03 00CC 0002"), None)])
    with wire as path:
        link, vise = _az_vise(path, retries=1)
        with link, pytest.raises(CommsError, match="no valid reply after 2 tries"):
            vise.position_mm()
    wire.verify()


def test_laumas_net_weight_is_read_at_the_manuals_40010_as_wire_address_9():
    # 3730 counts at 4 decimals = 0.3730 N
    wire = ExpectedProtocol([(rtu("01 03 0009 0002"), rtu("01 03 04 0000 0E92"))])
    with wire as path:
        link = ModbusLink(transport="rtu", url=path, timeout_s=0.3, retries=0)
        sensor = ModbusForceSensor(link, device_id=1, profile=_profile(ForceProfile, "force-laumas-tlu.toml"),
                                   clock=lambda: 0.0)
        with link:
            r = sensor.read()
    wire.verify()
    assert r.value == pytest.approx(0.373) and r.unit == "N"


def test_mark10_series5_connect_selects_current_mode_then_reads_in_newtons():
    wire = ExpectedProtocol([(b"CUR\r", b""), (b"?C\r", b"0.373 N\r\n"), (b"?C\r", b"-0.012 N\r\n")])
    with wire as path:
        link = AsciiLink(path, timeout_s=0.5, retries=0)
        gauge = AsciiForceGauge(link, profile=_profile(GaugeProfile, "gauge-mark10-series5.toml"),
                                clock=lambda: 0.0)
        with link:
            assert gauge.connect() == "N"
            assert gauge.read().value == pytest.approx(-0.012)
    wire.verify()


def test_mark10_in_pounds_is_refused_with_the_unit_to_set():
    wire = ExpectedProtocol([(b"CUR\r", b""), (b"?C\r", b"0.084 lbF\r\n")])
    with wire as path:
        link = AsciiLink(path, timeout_s=0.5, retries=0)
        gauge = AsciiForceGauge(link, profile=_profile(GaugeProfile, "gauge-mark10-series5.toml"),
                                clock=lambda: 0.0)
        with link, pytest.raises(UnitError, match="set the gauge's unit to N"):
            gauge.connect()
    wire.verify()
