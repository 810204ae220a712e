"""Byte-level driver tests: a pseudo-terminal that answers recorded (request, reply) pairs, nothing else.

PyMeasure's ``expected_protocol`` idea over a real wire: the driver opens the pty's device path through its
own transport (pyserial; pymodbus' RTU client), and a thread on the master side checks every request byte
for byte and writes the recorded reply.  No simulator and no register model stands behind it, so these tests
pin the frames themselves (addresses, word order, scaling, CRC) to what the vendors' documents give.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty


def crc16_modbus(frame: bytes) -> bytes:
    """Modbus RTU CRC-16 (polynomial 0xA001 reflected, initial 0xFFFF), low byte first.

    >>> crc16_modbus(bytes.fromhex("01 03 00 00 00 0A")).hex(" ")  # the worked example of the spec
    'c5 cd'
    """
    crc = 0xFFFF
    for b in frame:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes((crc & 0xFF, crc >> 8))


def rtu(hex_frame: str) -> bytes:
    """An RTU frame from its hex (device id, function, data) with the CRC appended."""
    body = bytes.fromhex(hex_frame)
    return body + crc16_modbus(body)


class ExpectedProtocol:
    """A pty playing a device that answers ``pairs`` in order; context manager giving the device path.

    Parameters
    ----------
    pairs : list of (bytes, bytes or None)
        Each request the driver must send, byte for byte, and the reply to send back (None: stay silent,
        as a device that did not hear the request).
    timeout_s : float, s
        How long to wait for each request's bytes.

    After the ``with`` block, :meth:`verify` raises AssertionError naming the first difference, a request
    that never came, or bytes the driver sent beyond the recording.
    """

    def __init__(self, pairs, *, timeout_s: float = 2.0):
        self.pairs = list(pairs)
        self.timeout_s = timeout_s
        self.received: list[bytes] = []
        self.error: str | None = None
        self.extra = b""
        self._stop = threading.Event()

    def __enter__(self) -> str:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing before the driver's own port settings apply
        self.path = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._serve, name="expected-protocol", daemon=True)
        self._thread.start()
        return self.path

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        os.close(self._master)
        os.close(self._slave)

    def _read(self, n: int, deadline: float) -> bytes:
        buf = b""
        while len(buf) < n and not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            ready, _, _ = select.select([self._master], [], [], min(left, 0.05))
            if ready:
                buf += os.read(self._master, n - len(buf))
        return buf

    def _serve(self) -> None:
        for i, (request, reply) in enumerate(self.pairs):
            got = self._read(len(request), time.monotonic() + self.timeout_s)
            self.received.append(got)
            if got != request:
                self.error = (f"request {i + 1}: expected {request.hex(' ')}, got {got.hex(' ') or 'nothing'}")
                return
            if reply:
                os.write(self._master, reply)
        # anything after the recording is a request the device would not have been sent
        while not self._stop.is_set():
            more = self._read(1, time.monotonic() + 0.05)
            self.extra += more

    def verify(self) -> None:
        assert self.error is None, self.error
        assert len(self.received) == len(self.pairs), \
            f"{len(self.pairs) - len(self.received)} recorded request(s) never sent"
        assert not self.extra, f"unexpected bytes after the recording: {self.extra.hex(' ')}"
