"""Device interfaces of the rig as ``typing.Protocol``: a real device, the simulated one and a test double
are interchangeable.  A reading is a small frozen dataclass, never a bare float."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Monotonic time in s and a sleep in the same time base (the wall clock, or the simulator's scaled one)."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


@dataclass(frozen=True)
class Reading:
    """One measured value.

    Attributes
    ----------
    value : float
    unit : str
        For forces always "N" after the driver's unit check.
    timestamp_s : float, s
        On the session clock (monotonic; scaled in simulation).
    """

    value: float
    unit: str
    timestamp_s: float


@dataclass(frozen=True)
class ViseStatus:
    """State of the vise axis as its drive reports it."""

    position_mm: float
    busy: bool
    in_position: bool
    alarm: bool
    ready: bool
    alarm_code: int = 0


@runtime_checkable
class Vise(Protocol):
    """The screw-driven vise axis; positions in mm, positive toward the platform."""

    travel_mm: tuple[float, float]
    steps_per_mm: float

    def status(self) -> ViseStatus: ...

    def position_mm(self) -> float: ...

    def move_to(self, position_mm: float, *, speed_mm_s: float | None = None,
                accel_mm_s2: float | None = None) -> None: ...

    def move_by(self, delta_mm: float, *, speed_mm_s: float | None = None) -> None: ...

    def stop(self) -> None: ...

    def emergency_stop(self) -> None: ...

    #: where home() puts the axis, mm (within travel_mm, or home() refuses)
    home_mm: float

    def home(self) -> None: ...

    def zero(self) -> None: ...

    def wait_idle(self, *, timeout_s: float = 30.0) -> ViseStatus: ...

    def clear_alarm(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class ForceSensor(Protocol):
    """A force sensor under the platform; ``read()`` in N (unit checked, compression positive), ``tare()``
    zeroes it, ``connect()`` sets it up (a gauge's current mode) and returns the unit it reports."""

    def connect(self) -> str: ...

    def check_unit(self) -> str: ...

    def read(self) -> Reading: ...

    def tare(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class SpecimenLoader(Protocol):
    """Puts a specimen in the rig and says which one is in: on the simulator the world's specimen (the
    simulator's control channel); a real rig has none (the operator clamps the tube).

    ``tube`` is the ``mechanics.Tube`` in the vise (None before the first), ``sample_id`` its id."""

    tube: object | None
    sample_id: str | None

    def load_specimen(self, tube, *, sample_id: str | None = None) -> None: ...
