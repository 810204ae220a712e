"""Device profiles: register maps and command tables, validated from ``configs/profiles/*.toml``.

A profile says *where* a device keeps each value and *how* a command is written; the driver code is the
same for every device of a kind.  Three kinds:

* :class:`ViseProfile`: a stepper/servo drive (the simulator's own drive, Oriental Motor AZ).
* :class:`ForceProfile`: a Modbus weighing transmitter (the simulator's own, Laumas TLU, Dini Argeo DGT4X).
* :class:`GaugeProfile`: a serial ASCII force gauge's command table (Mark-10 Series 4, Series 5).

``device`` names the product family a profile is written for.  The simulator emulates that product from
its own model (``rig/sim/devices.py``), written from the vendor's documents independently of the profile, so
a wrong address or command code in a profile fails the tests; an empty ``device`` is one of the
simulator's own devices, served exactly as its profile says.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import pydantic
from pydantic import Discriminator, Tag, model_validator

from confkit import Strict
from rig.drivers.registers import Register, check_value

#: a bit of a register (32-bit values are the widest the codec reads)
Bit = Annotated[int, pydantic.Field(ge=0, le=31)]


class Write(Strict):
    """One register write of a command sequence."""

    reg: str
    value: int


class StatusBits(Strict):
    """Bit numbers (0 = least significant) of the vise status register."""

    ready: Bit
    busy: Bit
    in_position: Bit
    alarm: Bit

    @model_validator(mode="after")
    def _check(self):
        bits = [self.ready, self.busy, self.in_position, self.alarm]
        if len(set(bits)) != len(bits):
            raise ValueError(f"ready, busy, in_position and alarm must be different bits, got {bits}")
        return self


def _check_sequences(commands: dict[str, list[Write]], registers, spec_for=None) -> None:
    """Each command writes known registers, with values their type can carry (``spec_for(name)``: the
    register, default ``registers[name]``)."""
    spec_for = spec_for or registers.__getitem__
    for name, seq in commands.items():
        if not seq:
            raise ValueError(f"command {name!r} has no writes")
        for w in seq:
            if w.reg not in registers:
                raise ValueError(f"command {name!r} writes unknown register {w.reg!r}")
            check_value(w.value, spec_for(w.reg), f"command {name!r} writes {w.reg!r}")


class ViseProfile(Strict):
    """Register map of a stepper/servo drive moving the vise.

    ``registers`` must name ``status``, ``position`` (feedback, steps), ``target`` (steps), ``speed``
    (steps/s), ``accel`` (steps/s^2) and ``trigger``; optionally ``decel``, ``alarm_code`` and any other
    register a command or ``move_fixed`` writes.  A move writes ``move_fixed``, target, speed, accel and decel
    and then ``trigger_value`` into ``trigger`` (contiguous registers go in one request, trigger last).

    Commands are sequences of writes, run in order: a drive whose command registers act on a change from 0
    to 1 (edge-triggered, as the AZ maintenance commands) needs the 1 *and* the 0 back, or the next command
    finds the register still at 1 and does nothing.
    """

    name: str
    description: str = ""
    #: product family the map is for (the simulator emulates it); "" = the simulator serves this map as is
    device: str = ""
    registers: dict[str, Register]
    #: values written with every move (for example the operation method of a direct-data block)
    move_fixed: dict[str, int] = {}
    trigger_value: int = 1
    status_bits: StatusBits
    #: command name -> sequence of writes; names: stop, estop, home (with home_by = "command"), zero,
    #: clear_alarm
    commands: dict[str, list[Write]]
    #: how ``home()`` gets there: "command" (the drive's own homing, at the drive's own speed) or "move"
    #: (an absolute move to the home position at the vise's speed, checked like any move)
    home_by: Literal["command", "move"] = "command"
    #: the drive's position after homing, steps (checked against vise.travel_mm before homing)
    home_position_steps: int = 0
    #: speed of the drive's own homing, steps/s (home_by = "command": checked against vise.speed_mm_s)
    home_speed_steps_s: int | None = pydantic.Field(None, gt=0)
    #: the position the zero (preset) command gives the present position, steps (read back after zero())
    preset_position_steps: int = 0

    @model_validator(mode="after")
    def _check(self):
        need = {"status", "position", "target", "speed", "accel", "trigger"}
        missing = need - set(self.registers)
        if missing:
            raise ValueError(f"vise profile registers lack {sorted(missing)}")
        needed_cmds = ["stop", "estop", "zero", "clear_alarm"] + (["home"] if self.home_by == "command" else [])
        for cmd in needed_cmds:
            if cmd not in self.commands:
                raise ValueError(f"vise profile commands lack {cmd!r}")
        if self.home_by == "command" and self.home_speed_steps_s is None:
            raise ValueError("home_by = 'command' needs home_speed_steps_s (the drive's own homing speed, "
                             "steps/s) so it can be checked against vise.speed_mm_s; or use home_by = 'move'")
        _check_sequences(self.commands, self.registers)
        for reg, value in self.move_fixed.items():
            if reg not in self.registers:
                raise ValueError(f"move_fixed names unknown register {reg!r}")
            check_value(value, self.registers[reg], f"move_fixed writes {reg!r}")
        check_value(self.trigger_value, self.registers["trigger"], "trigger_value")
        return self


class Field(Strict):
    """A value packed in part of a register: ``(raw & mask) >> shift``."""

    reg: str
    #: a non-empty mask of a 32-bit value (the widest register the codec reads)
    mask: int = pydantic.Field(0xFFFFFFFF, ge=1, le=0xFFFFFFFF)
    shift: Bit = 0

    def extract(self, raw: int) -> int:
        return (int(raw) & self.mask) >> self.shift


class DecimalsField(Field):
    """Where the instrument says how many decimals its weight counts have; ``codes`` maps the field's value
    to the number of decimals when it is a code rather than the count itself."""

    codes: dict[str, int] = {}

    def decimals(self, raw: int) -> int:
        v = self.extract(raw)
        if not self.codes:
            return v
        try:
            return self.codes[str(v)]
        except KeyError:
            raise ValueError(f"decimals code {v} (register {self.reg!r}) is not in the profile's codes "
                             f"{self.codes}") from None


class SignBit(Strict):
    """The weight register holds a magnitude; this bit of ``reg`` set means negative."""

    reg: str
    bit: Bit


_MODICON = {"holding": 40001, "input": 30001}


class ForceProfile(Strict):
    """Register map of a Modbus weighing transmitter: net value, its scaling, sign and unit, and commands.

    The value in the device's unit is ``counts * scale / 10**decimals`` (``decimals`` fixed, or read from
    the instrument), negated when ``sign`` says so, times ``polarity`` (+1 when the transmitter reports
    compression, the platform pushed down, as positive).

    ``numbering``: "wire" = addresses as sent on the wire (0-based, holding unless ``table = "input"``);
    "modicon" = addresses as the manuals number them: 40001.. holding registers (40001 is wire address 0),
    30001.. input registers.

    ``commands``: ``tare`` (net to zero) and ``zero`` (gross zero), each a sequence of writes; the codes
    differ between products (DGT4X: 1 zero, 2 tare), so they are never assumed.  Without ``tare`` the
    driver tares in software (it removes the net reading at tare time).
    """

    name: str
    description: str = ""
    device: str = ""
    numbering: Literal["wire", "modicon"] = "wire"
    registers: dict[str, Register] = {}
    net: Register
    #: value per count (in the device's unit) before the decimals; > 0 (polarity is where the sign goes)
    scale: float = pydantic.Field(1.0, gt=0)
    #: decimals of the counts: fixed (the instrument's setting, 0 to 8 as transmitters offer) or read from
    #: a register
    decimals: Annotated[int, pydantic.Field(ge=0, le=8)] | DecimalsField = 0
    sign: SignBit | None = None
    #: where the unit code is (``unit_codes`` maps it), or None with ``unit_fixed``
    unit: Field | None = None
    unit_codes: dict[str, str] = {}
    #: the unit the instrument is set to, when it cannot be read over the wire (then it is not checked)
    unit_fixed: str | None = None
    commands: dict[str, list[Write]] = {}
    #: readings averaged for a software tare (no ``tare`` command); at 1000 the tare alone takes minutes
    software_tare_samples: int = pydantic.Field(8, ge=1, le=1000)
    #: +1: compression reads positive; -1: the transmitter reports compression as negative
    polarity: Literal[1, -1] = 1

    @model_validator(mode="after")
    def _check(self):
        names = {"net", *self.registers}
        refs = [f.reg for f in (self.unit, self.sign) if f is not None]
        if isinstance(self.decimals, DecimalsField):
            refs.append(self.decimals.reg)
        for r in refs:
            if r not in names:
                raise ValueError(f"the profile refers to register {r!r}, which registers does not define")
        if (self.unit is None) == (self.unit_fixed is None):
            raise ValueError("give exactly one of unit (a field with unit_codes) and unit_fixed")
        unknown = set(self.commands) - {"tare", "zero"}
        if unknown:
            raise ValueError(f"force profile commands may be 'tare' and 'zero', not {sorted(unknown)}")
        for name in names:
            self.wire(name)  # numbering errors now, not at the first read
        _check_sequences(self.commands, names, self.spec)
        return self

    def spec(self, name: str) -> Register:
        """The register ``name`` as the profile writes it."""
        return self.net if name == "net" else self.registers[name]

    def wire(self, name: str) -> Register:
        """The register ``name`` with its wire address and table (``numbering`` applied)."""
        spec = self.spec(name)
        if self.numbering == "wire":
            return spec
        for table, base in _MODICON.items():
            if base <= spec.address < base + 9999:
                if "table" in spec.model_fields_set and spec.table != table:
                    raise ValueError(f"register {name!r}: {spec.address} is a {table} register number but "
                                     f"table = {spec.table!r}")
                return spec.model_copy(update={"address": spec.address - base, "table": table})
        raise ValueError(f"register {name!r}: {spec.address} is not a Modicon register number (40001..49999 "
                         "holding, 30001..39999 input); use numbering = 'wire' for wire addresses")


class GaugeProfile(Strict):
    """Command table of a serial ASCII force gauge (one profile per series: the command sets differ).

    ``read`` is the query whose reply ("<value> <unit>") feeds the test; ``connect`` commands are sent once
    when the rig opens (to put the gauge in current mode, for example); ``zero`` is the gauge's own zero
    command, or None when the series has none (the driver then tares in software).  Any line a command that
    is not a query answers is read and checked against ``error_replies``, never left to be taken for the next
    reading.
    """

    name: str
    description: str = ""
    device: str = ""
    read: str
    connect: list[str] = []
    zero: str | None = None
    #: reply -> meaning, for the gauge's error codes
    error_replies: dict[str, str] = {}
    #: how long a command that is not a query may take to answer, wall s (its reply is consumed)
    command_reply_s: float = pydantic.Field(0.1, gt=0, le=10)
    #: readings averaged for a software tare
    software_tare_samples: int = pydantic.Field(8, ge=1, le=1000)
    polarity: Literal[1, -1] = 1

    @model_validator(mode="after")
    def _check(self):
        if not self.read:
            raise ValueError("read must be the gauge's reading query (for example '?C')")
        return self


def _force_profile_kind(value) -> str:
    if isinstance(value, GaugeProfile) or (isinstance(value, dict) and "read" in value):
        return "ascii"
    return "modbus"


#: ``force.profile``: a transmitter register map or a gauge command table (told apart by ``read``)
AnyForceProfile = Annotated[Union[Annotated[ForceProfile, Tag("modbus")], Annotated[GaugeProfile, Tag("ascii")]],
                            Discriminator(_force_profile_kind)]

Kind = Literal["modbus", "ascii"]
