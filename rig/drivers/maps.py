"""Device profiles: register maps and command tables, validated from ``configs/profiles/*.toml``.

A profile says *where* a device keeps each value and *how* a command is written; the driver code is the
same for every device of a kind.  The simulator serves the same profile, so both profiles below are tested
through the wire.
"""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from confkit import Strict
from rig.drivers.registers import Register


class Write(Strict):
    """One register write of a command sequence."""

    reg: str
    value: int


class StatusBits(Strict):
    """Bit numbers (0 = least significant) of the vise status register."""

    ready: int
    busy: int
    in_position: int
    alarm: int


class ViseProfile(Strict):
    """Register map of a stepper/servo drive moving the vise.

    ``registers`` must name ``status``, ``position`` (feedback, steps), ``target`` (steps), ``speed``
    (steps/s), ``accel`` (steps/s^2) and ``trigger``; optionally ``decel``, ``alarm_code`` and any other
    register a command or ``move_fixed`` writes.  A move writes ``move_fixed``, target, speed, accel and decel
    and then ``trigger_value`` into ``trigger`` (contiguous registers go in one request, trigger last).
    """

    name: str
    description: str = ""
    registers: dict[str, Register]
    #: values written with every move (for example the operation method of a direct-data block)
    move_fixed: dict[str, int] = {}
    trigger_value: int = 1
    status_bits: StatusBits
    #: command name -> sequence of writes; names: stop, estop, home, zero, clear_alarm
    commands: dict[str, list[Write]]

    @model_validator(mode="after")
    def _check(self):
        need = {"status", "position", "target", "speed", "accel", "trigger"}
        missing = need - set(self.registers)
        if missing:
            raise ValueError(f"vise profile registers lack {sorted(missing)}")
        for cmd in ("stop", "estop", "home", "zero", "clear_alarm"):
            if cmd not in self.commands:
                raise ValueError(f"vise profile commands lack {cmd!r}")
        for name, seq in self.commands.items():
            for w in seq:
                if w.reg not in self.registers:
                    raise ValueError(f"command {name!r} writes unknown register {w.reg!r}")
        for reg in self.move_fixed:
            if reg not in self.registers:
                raise ValueError(f"move_fixed names unknown register {reg!r}")
        return self


class ForceProfile(Strict):
    """Register map of a Modbus weighing transmitter (net value, tare, unit code).

    ``net`` is read as ``type``/``word_order`` of its Register and multiplied by ``scale`` to get the value
    in the unit ``unit_codes[unit register]``.
    """

    name: str
    description: str = ""
    net: Register
    #: value per count of ``net`` (in the device's unit)
    scale: float = 1.0
    unit: Register
    unit_codes: dict[str, str]
    tare: Write
    registers: dict[str, Register] = {}

    @model_validator(mode="after")
    def _check(self):
        if self.tare.reg not in self.registers and self.tare.reg not in ("net", "unit"):
            raise ValueError(f"tare writes register {self.tare.reg!r}, which registers does not define")
        return self

    def spec(self, name: str) -> Register:
        if name == "net":
            return self.net
        if name == "unit":
            return self.unit
        return self.registers[name]


Kind = Literal["modbus", "ascii"]
