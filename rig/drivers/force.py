"""Force sensors: a Modbus weighing transmitter (register map) and a Mark-10-style ASCII gauge.

Units are checked, not assumed: the transmitter's unit register and the unit suffix of every gauge reply
must equal the configured unit ("N"), or a :class:`~rig.errors.UnitError` says which unit to set.
"""

from __future__ import annotations

import re
import time
from typing import Callable

from rig.drivers.maps import ForceProfile
from rig.drivers.registers import decode, encode
from rig.errors import UnitError
from rig.protocols import Reading
from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink

_READING = re.compile(r"^\s*([-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)\s*([A-Za-z]+)\s*$")


class _OnSessionLink:
    """Lifecycle of a force device whose link the session owns: closing the device leaves the link open."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """The link belongs to the session."""


class ModbusForceSensor(_OnSessionLink):
    """Weighing transmitter on RS-485/TCP Modbus.

    Parameters
    ----------
    link : ModbusLink
    device_id : int
    profile : ForceProfile
    unit : str
        The unit the transmitter must report (checked at connect and on every ``check_unit()``).
    clock : callable () -> float, s
        Time stamps of readings.
    """

    def __init__(self, link: ModbusLink, *, device_id: int, profile: ForceProfile, unit: str = "N",
                 clock: Callable[[], float] = time.monotonic):
        self.link, self.device_id, self.profile, self.unit, self._now = link, device_id, profile, unit, clock

    def __repr__(self) -> str:
        return f"ModbusForceSensor({self.profile.name} on {self.link} id {self.device_id})"

    def check_unit(self) -> str:
        spec = self.profile.unit
        code = decode(self.link.read_holding(spec.address, spec.count, device_id=self.device_id), spec)
        unit = self.profile.unit_codes.get(str(code))
        if unit is None:
            raise UnitError(f"{self}: unit code {code} is not in the profile's unit_codes "
                            f"{self.profile.unit_codes}")
        if unit != self.unit:
            raise UnitError(f"{self}: the transmitter reports {unit!r} but the config expects {self.unit!r}; "
                            f"set the transmitter's unit to {self.unit} (or force.unit)")
        return unit

    def read(self) -> Reading:
        spec = self.profile.net
        raw = decode(self.link.read_holding(spec.address, spec.count, device_id=self.device_id), spec)
        return Reading(float(raw) * self.profile.scale, self.unit, self._now())

    def tare(self) -> None:
        w = self.profile.tare
        spec = self.profile.spec(w.reg)
        self.link.write_registers(spec.address, encode(w.value, spec), device_id=self.device_id)


def parse_gauge_reply(line: str, *, unit: str) -> float:
    """Value of a gauge reply such as ``"0.373 N"``; ValueError if garbled, UnitError if the unit differs.

    >>> parse_gauge_reply("0.373 N", unit="N")
    0.373
    >>> parse_gauge_reply("-0.010 N", unit="N")
    -0.01
    """
    m = _READING.match(line)
    if not m:
        raise ValueError(f"gauge reply {line!r} is not '<number> <unit>'")
    if m.group(2) != unit:
        raise UnitError(f"force gauge reports {m.group(2)!r} but the config expects {unit!r}; set the gauge's "
                        f"unit to {unit} (or force.unit)")
    return float(m.group(1))


class AsciiForceGauge(_OnSessionLink):
    """Mark-10-style gauge: ``?`` -> ``0.373 N``, ``Z`` zeroes (no reply); CR out, CR LF back."""

    def __init__(self, link: AsciiLink, *, unit: str = "N", clock: Callable[[], float] = time.monotonic):
        self.link, self.unit, self._now = link, unit, clock

    def __repr__(self) -> str:
        return f"AsciiForceGauge({self.link.url})"

    def check_unit(self) -> str:
        self.read()
        return self.unit

    def read(self) -> Reading:
        value = self.link.query("?", lambda line: parse_gauge_reply(line, unit=self.unit))
        return Reading(value, self.unit, self._now())

    def tare(self) -> None:
        self.link.send("Z")
