"""Transports: Modbus (TCP, RTU over a pyserial URL) and line-based serial ASCII.  Raw frames at DEBUG."""

from rig.transport.ascii import AsciiLink
from rig.transport.modbus import ModbusLink

__all__ = ["AsciiLink", "ModbusLink"]
