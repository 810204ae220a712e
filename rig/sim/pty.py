"""Pseudo-terminals for the simulated serial devices.

A device on a pty answers on the master side; the driver opens the slave path like any serial port.  For
RTU the pymodbus server needs a port path of its own, so two ptys are bridged (as ``socat`` would): the
server opens one slave, the driver the other.  The simulator keeps its own handle on each slave open, so a
driver can close and reopen the port without the master seeing an error.
"""

from __future__ import annotations

import os
import tty


class Pty:
    """One pty: ``master`` fd (non-blocking), ``path`` of the slave, raw mode."""

    def __init__(self):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave  # held open (see module doc)
        os.set_blocking(self.master, False)

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def pump(src: int, dst: int, tamper=None) -> None:
    """Copy what is readable on fd ``src`` to ``dst`` (optionally through ``tamper(bytes) -> bytes``)."""
    try:
        data = os.read(src, 4096)
    except (BlockingIOError, OSError):
        return
    if tamper is not None:
        data = tamper(data)
    if data:
        try:
            os.write(dst, data)
        except (BlockingIOError, OSError):
            pass
