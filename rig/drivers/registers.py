"""Register maps as config: one register's address, type and word order, and the codec for its words.

The codec is plain ``struct`` (no pymodbus), so the simulator's servers and the drivers share it and a
test can check words against a device manual.

Examples
--------
>>> spec = Register(address=0x0120, type="int32", word_order="big")
>>> encode(-2, spec)
[65535, 65534]
>>> decode([65535, 65534], spec)
-2
>>> decode(encode(0.373, Register(address=0, type="float32", word_order="little")),
...        Register(address=0, type="float32", word_order="little"))  # doctest: +ELLIPSIS
0.37299999...
"""

from __future__ import annotations

import struct
from typing import Literal

from pydantic import Field, model_validator

from confkit import Strict

RegisterType = Literal["uint16", "int16", "uint32", "int32", "float32"]
#: Modbus register tables: holding (function 3 read, 16 write) and input (function 4, read only)
RegisterTable = Literal["holding", "input"]

_FORMATS = {"uint16": ">H", "int16": ">h", "uint32": ">I", "int32": ">i", "float32": ">f"}


class Register(Strict):
    """One register (or a pair for 32-bit values) in a device's holding-register space."""

    #: first register address (0-based, as on the wire; or a Modicon number, see ForceProfile.numbering):
    #: Modbus addresses are 16-bit
    address: int = Field(ge=0, le=65535)
    type: RegisterType = "uint16"
    #: for 32-bit types: "big" = high word first (Oriental Motor, most transmitters), "little" = low first
    word_order: Literal["big", "little"] = "big"
    #: which table the register is in (input registers are read with function 4 and cannot be written)
    table: RegisterTable = "holding"
    #: informative: what the value means and its unit on the device
    doc: str = ""

    @property
    def count(self) -> int:
        return 1 if self.type.endswith("16") else 2

    @model_validator(mode="after")
    def _check(self):
        if self.address + self.count - 1 > 0xFFFF:
            raise ValueError(f"a {self.type} at address {self.address} runs past the last register, 65535")
        return self


def check_value(value: int, spec: Register, what: str) -> None:
    """Refuse a command value that the register ``spec`` cannot carry (a uint16 takes 0..65535, ...)."""
    try:
        encode(value, spec)
    except (struct.error, OverflowError):
        raise ValueError(f"{what}: {value} does not fit the {spec.type} register at {spec.address}") from None


def encode(value, spec: Register) -> list[int]:
    """Words (list of int in 0..65535) that carry ``value`` in register ``spec``."""
    fmt = _FORMATS[spec.type]
    if spec.type != "float32":
        value = int(round(value))
    raw = struct.pack(fmt, value)
    words = [int.from_bytes(raw[i:i + 2], "big") for i in range(0, len(raw), 2)]
    return words[::-1] if spec.word_order == "little" else words


def decode(words, spec: Register):
    """The value that ``words`` (as read from ``spec.address`` on) carry."""
    words = list(words)[: spec.count]
    if len(words) != spec.count:
        raise ValueError(f"register at 0x{spec.address:04X} ({spec.type}) needs {spec.count} words")
    if spec.word_order == "little":
        words = words[::-1]
    raw = b"".join(int(w).to_bytes(2, "big") for w in words)
    return struct.unpack(_FORMATS[spec.type], raw)[0]


def span(specs) -> tuple[int, int]:
    """(first address, count) of the smallest block covering all ``specs``."""
    specs = list(specs)
    lo = min(s.address for s in specs)
    hi = max(s.address + s.count for s in specs)
    return lo, hi - lo


def contiguous_runs(words_at: dict[int, int]) -> list[tuple[int, list[int]]]:
    """Group {address: word} into [(start, [words...])] runs of consecutive addresses, ascending."""
    runs: list[tuple[int, list[int]]] = []
    for addr in sorted(words_at):
        if runs and runs[-1][0] + len(runs[-1][1]) == addr:
            runs[-1][1].append(words_at[addr])
        else:
            runs.append((addr, [words_at[addr]]))
    return runs


def read_words(link, start: int, count: int, *, table: str = "holding", device_id: int) -> list[int]:
    """``count`` words from ``start`` of ``table`` through ``link`` (a :class:`rig.transport.ModbusLink`)."""
    fn = link.read_input if table == "input" else link.read_holding
    return fn(start, count, device_id=device_id)


def read_value(link, spec: Register, *, device_id: int):
    """The value of register ``spec`` (its wire address and table) read through ``link``."""
    return decode(read_words(link, spec.address, spec.count, table=spec.table, device_id=device_id), spec)


def write_sequence(link, writes, spec_for, *, device_id: int) -> None:
    """Run a command sequence: each write (``.reg``, ``.value``) in order, one request each.

    ``spec_for(name)`` gives the register (wire address) a write goes to.  Order matters: an edge-triggered
    command is a 1 and then a 0.
    """
    for w in writes:
        spec = spec_for(w.reg)
        if spec.table != "holding":
            raise ValueError(f"command writes {w.reg!r}, an input register (read only)")
        link.write_registers(spec.address, encode(w.value, spec), device_id=device_id)
