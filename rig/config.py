"""The rig config: a TOML file validated into :class:`RigConfig` (``confkit.Strict``: unknown keys,
missing sections and wrong types are errors that name the file and the key).

Profiles (register maps, command tables) are referenced by path, relative to the config file, and inlined
before validation, so the resolved config recorded with every run carries the full register map, and
``--set vise.profile.registers.position.address=288`` reaches into it.  Every number has its range on its
field (``Field(gt=...)``), so ``--set hold.dwell_s=-5`` is refused naming the key and the bound.  Camera files (``[camera] path``,
``calibration``, ``background``) are relative to the config file too, and recorded as absolute paths.  A
``[sim]`` section makes the rig simulated: the session starts the simulated devices itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BeforeValidator, Field, PrivateAttr, model_validator

import confkit
from confkit import ConfigError, Strict
from rig.camera import CameraConfig
from rig.drivers.maps import AnyForceProfile, ForceProfile, GaugeProfile, ViseProfile

# TOML has arrays, not tuples; a pair is given as [a, b]
_as_tuple = BeforeValidator(lambda v: tuple(v) if isinstance(v, list) else v)
Pair = Annotated[tuple[float, float], _as_tuple]
Triple = Annotated[tuple[float, float, float], _as_tuple]


class LinkConfig(Strict):
    """Where a device is.  ``url = "sim"`` (RTU, ASCII) is the simulator's pty; ``port = 0`` (TCP) is a free
    loopback port picked by the simulator."""

    transport: Literal["tcp", "rtu", "ascii"]
    host: str = "127.0.0.1"
    port: int = Field(502, ge=0, le=65535)
    url: str = ""
    baudrate: int = Field(115200, gt=0)
    #: serial framing: parity "N", "E" or "O" and stop bits (Oriental Motor AZ default: even, 1)
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    #: Modbus unit id: 1..247 (0 is broadcast, which no device answers; 248..255 are reserved)
    device_id: int = Field(1, ge=1, le=247)
    #: wall-clock wait for each reply, s (the watchdog stops a test long before a minute of silence)
    timeout_s: float = Field(0.5, gt=0, le=60)
    #: extra tries after a comms fault (timeouts, CRC errors); counted in the record
    retries: int = Field(3, ge=0, le=100)

    @model_validator(mode="after")
    def _check(self):
        if self.transport in ("rtu", "ascii") and not self.url:
            raise ValueError(f"transport {self.transport!r} needs url (a serial device, pty or pyserial URL)")
        return self


class ViseConfig(Strict):
    """The vise axis: its drive (link + profile) and its mechanics."""

    link: LinkConfig
    profile: ViseProfile
    #: lead-screw pitch, mm per revolution
    lead_mm: float = Field(gt=0)
    steps_per_rev: int = Field(200, ge=1)
    microsteps: int = Field(16, ge=1)
    speed_mm_s: float = Field(10.0, gt=0)
    accel_mm_s2: float = Field(100.0, gt=0)
    #: allowed positions [min, max], mm (0 = home, positive toward the platform)
    travel_mm: Pair = (0.0, 95.0)
    #: lost motion on reversal, mm (the procedure corrects the deflection for it)
    backlash_mm: float = Field(0.0, ge=0)
    #: length of tube the jaws grip, mm (free length = tube length - this)
    clamp_length_mm: float = Field(10.0, gt=0)

    @property
    def steps_per_mm(self) -> float:
        return self.steps_per_rev * self.microsteps / self.lead_mm

    @model_validator(mode="after")
    def _check(self):
        if self.link.transport == "ascii":
            raise ValueError("vise.link.transport must be 'tcp' or 'rtu' (the vise drive speaks Modbus)")
        if self.travel_mm[0] >= self.travel_mm[1]:
            raise ValueError("travel_mm must be [min, max] with min < max")
        return self


class ForceConfig(Strict):
    """The force sensor under the platform: a Modbus transmitter or an ASCII gauge, each with its profile
    (a register map, or the gauge series' command table)."""

    kind: Literal["modbus", "ascii"]
    link: LinkConfig
    profile: AnyForceProfile
    #: the unit the sensor must report
    unit: str = "N"

    @model_validator(mode="after")
    def _check(self):
        if self.kind == "modbus" and not isinstance(self.profile, ForceProfile):
            raise ValueError("force.kind = 'modbus' needs force.profile to be a transmitter register map "
                             "(profiles/force-*.toml)")
        if self.kind == "ascii" and not isinstance(self.profile, GaugeProfile):
            raise ValueError("force.kind = 'ascii' needs force.profile to be a gauge command table "
                             "(profiles/gauge-*.toml)")
        if self.kind == "modbus" and self.link.transport == "ascii":
            raise ValueError("force.kind = 'modbus' needs link.transport 'tcp' or 'rtu'")
        if self.kind == "ascii" and self.link.transport != "ascii":
            raise ValueError("force.kind = 'ascii' needs link.transport = 'ascii'")
        return self


class ProcedureConfig(Strict):
    """The bend test: approach, force control, safety."""

    force_target_n: float = Field(0.373, gt=0)
    #: stop at once and retract above this force, N
    force_ceiling_n: float = Field(1.5, gt=0)
    #: filtered force that counts as contact, N (above 0: noise alone must not count)
    contact_threshold_n: float = Field(0.005, gt=0)
    #: fast approach: this far from home at fast speed (stay short of the platform), mm
    approach_fast_mm: float = Field(3.5, ge=0)
    approach_fast_speed_mm_s: float = Field(10.0, gt=0)
    approach_slow_speed_mm_s: float = Field(1.0, gt=0)
    #: no contact within this travel from home -> abort, mm
    approach_max_mm: float = Field(20.0, gt=0)
    #: loading speed limit, mm/s
    load_speed_mm_s: float = Field(10.0, gt=0)
    #: control period on the session clock, s (the loop runs no faster; over 1 s it no longer holds a force)
    control_period_s: float = Field(0.05, gt=0, le=1)
    #: moving-average window of the force filter, s (0: the last reading alone)
    filter_window_s: float = Field(0.1, ge=0)
    #: loop gain (fraction of the estimated correction applied per period), 0..1
    gain: float = Field(0.5, gt=0, le=1)
    #: integral gain per period on the summed error (takes up creep); 0 disables, above 1 it overshoots
    integral_gain: float = Field(0.02, ge=0, le=1)
    #: give up if the hold band is not reached within this time after contact, s
    settle_timeout_s: float = Field(60.0, gt=0)
    #: a device silent for longer than this (session clock) stops the test, s
    watchdog_s: float = Field(1.0, gt=0)
    #: where to retract to at the end, mm (inside vise.travel_mm, checked by the rig config)
    retract_to_mm: float = 0.0

    @model_validator(mode="after")
    def _check(self):
        if not self.force_target_n < self.force_ceiling_n:
            raise ValueError(f"need force_target_n < force_ceiling_n, got {self.force_target_n:g} N >= "
                             f"{self.force_ceiling_n:g} N")
        if not self.approach_fast_mm < self.approach_max_mm:
            raise ValueError(f"need approach_fast_mm < approach_max_mm (the fast part stays short of the "
                             f"platform), got {self.approach_fast_mm:g} mm >= {self.approach_max_mm:g} mm")
        return self


class HoldConfig(Strict):
    """Acceptance of the hold: filtered force within ``band_frac`` of the target for ``dwell_s``, the
    mean over the dwell within ``mean_tolerance_frac``, and the creep slowed down.

    ``max_creep_frac_per_s``: under a held force a viscoelastic tube keeps deflecting; the vise follows it.
    The dwell counts only once the vise's speed over it is below this fraction of the deflection per
    second (0 disables).  Without it the photo catches the material part-way through its creep, at a state
    that depends on how fast the controller settled, so the same tube gives different M from run to run;
    with it every test ends at the same point of the creep curve.
    """

    #: fractions of the target force: 0 would accept nothing, 1 or more anything
    band_frac: float = Field(0.01, gt=0, lt=1)
    #: how long the force stays in the band, s: 0 would accept a test that never held
    dwell_s: float = Field(3.0, gt=0)
    mean_tolerance_frac: float = Field(0.003, gt=0, lt=1)
    max_creep_frac_per_s: float = Field(0.001, ge=0)


class MaterialConfig(Strict):
    """One-term Prony series of the simulated material."""

    instant_modulus_mpa: float = Field(15.0, gt=0)
    #: a material relaxes, never stiffens: 0 < relaxed <= instant
    relaxed_modulus_mpa: float = Field(10.5, gt=0)
    tau_s: float = Field(4.0, gt=0)

    @model_validator(mode="after")
    def _check(self):
        if self.relaxed_modulus_mpa > self.instant_modulus_mpa:
            raise ValueError(f"need relaxed_modulus_mpa <= instant_modulus_mpa, got {self.relaxed_modulus_mpa:g} "
                             f"MPa > {self.instant_modulus_mpa:g} MPa")
        return self


class SimAxisConfig(Strict):
    backlash_mm: float = Field(0.05, ge=0)
    #: hard limits of the simulated axis, mm
    travel_mm: Pair = (-1.0, 100.0)
    max_speed_mm_s: float = Field(20.0, gt=0)
    max_accel_mm_s2: float = Field(200.0, gt=0)

    @model_validator(mode="after")
    def _check(self):
        if self.travel_mm[0] >= self.travel_mm[1]:
            raise ValueError("travel_mm must be [min, max] with min < max")
        return self


class LoadCellConfig(Strict):
    noise_n: float = Field(0.0005, ge=0)
    sample_rate_hz: float = Field(100.0, gt=0)
    #: zero offset that tare removes, N
    offset_n: float = 0.05
    #: unit the simulated ASCII gauge / transmitter reports ("N"; tests set another to check the driver)
    unit: str = "N"
    #: sign the simulated sensor gives compression (the platform pushed down): +1, or -1 as a gauge whose
    #: polarity is inverted in its menu
    polarity: Literal[1, -1] = 1
    #: display mode of the simulated serial gauge at power-on: "current" or "peak" (peak compression)
    gauge_mode: Literal["current", "peak"] = "current"
    #: decimals of the weight counts of a simulated vendor transmitter (its menu setting; the profile's
    #: ``decimals`` must match it); transmitters offer 0 to a few, and 10**9 counts overflow 32 bits
    decimals: int = Field(4, ge=0, le=8)


class FaultConfig(Strict):
    """Fault injection on the simulated devices' replies."""

    #: fraction of replies dropped (never sent); below 1, or nothing ever answers
    drop_rate: float = Field(0.0, ge=0, lt=1)
    #: fraction of replies damaged (broken CRC on RTU, wrong transaction id on TCP, garbled ASCII)
    corrupt_rate: float = Field(0.0, ge=0, lt=1)
    #: the force sensor stops answering this many s (session clock) after the specimen is loaded
    force_dead_after_s: float | None = Field(None, ge=0)

    @model_validator(mode="after")
    def _check(self):
        if self.drop_rate + self.corrupt_rate >= 1:
            raise ValueError("need drop_rate + corrupt_rate < 1 (some replies must get through)")
        return self


class SimConfig(Strict):
    """The simulated rig: physics and devices behind real servers."""

    #: simulated seconds per wall second (beyond 1000 the servers cannot answer within a control period)
    time_scale: float = Field(10.0, gt=0, le=1000)
    #: numpy's generators take seeds >= 0
    seed: int = Field(1, ge=0)
    #: largest physics step, s (simulated); steps above 0.1 s miss the material's creep and the contact
    dt_s: float = Field(0.005, gt=0, le=0.1)
    #: tip above the platform with the vise at home, mm (0 or less: the tube would start on the platform)
    gap_mm: float = Field(5.0, gt=0)
    jaw_height_mm: float = Field(12.0, gt=0)
    #: the default specimen loaded when the session opens (D, t, length), mm
    specimen_mm: Triple = (10.0, 2.0, 100.0)
    material: MaterialConfig = MaterialConfig()
    axis: SimAxisConfig = SimAxisConfig()
    load_cell: LoadCellConfig = LoadCellConfig()
    faults: FaultConfig = FaultConfig()

    @model_validator(mode="after")
    def _check(self):
        d, t, length = self.specimen_mm
        if not (0 < t < d / 2 and length > 0):
            raise ValueError(f"specimen_mm = [{d:g}, {t:g}, {length:g}]: need D, t, length > 0 with a bore "
                             "(t < D / 2)")
        return self


class RecordConfig(Strict):
    operator: str = ""
    material: str = ""
    printer: str = ""


class RigConfig(Strict):
    """A whole rig.  Sections: vise, force, procedure, hold, sim (simulated rig only), camera (optional)."""

    name: str = "bend rig"
    vise: ViseConfig
    force: ForceConfig
    procedure: ProcedureConfig = ProcedureConfig()
    hold: HoldConfig = HoldConfig()
    record: RecordConfig = RecordConfig()
    sim: SimConfig | None = None
    camera: CameraConfig | None = None

    _source: str = PrivateAttr(default="<config>")

    @property
    def source(self) -> str:
        """The file this config was loaded from (for error messages)."""
        return self._source

    @property
    def simulated(self) -> bool:
        return self.sim is not None

    @model_validator(mode="after")
    def _check(self):
        lo, hi = self.vise.travel_mm
        if not lo <= self.procedure.retract_to_mm <= hi:
            raise ValueError(f"procedure.retract_to_mm = {self.procedure.retract_to_mm:g} mm is outside "
                             f"vise.travel_mm [{lo:g}, {hi:g}]")
        return self


def _inline_profiles(data: dict, base: Path, source: str) -> dict:
    for section in ("vise", "force"):
        sec = data.get(section)
        if isinstance(sec, dict) and isinstance(sec.get("profile"), str):
            ref = Path(sec["profile"])
            path = ref if ref.is_absolute() else base / ref
            try:
                sec["profile"] = confkit.read_toml(path)
            except ConfigError as exc:
                raise ConfigError(f"{source}: key '{section}.profile': {exc}", path=source,
                                  key=f"{section}.profile") from None
    return data


#: camera files named in a rig config (``[camera] path, calibration, background``)
CAMERA_FILES = ("path", "calibration", "background")


def _resolve_files(data: dict, base: Path) -> dict:
    """Camera files given relative to the config file, made absolute (as the profiles are found)."""
    cam = data.get("camera")
    if isinstance(cam, dict):
        for key in CAMERA_FILES:
            ref = cam.get(key)
            if isinstance(ref, str) and ref and not Path(ref).is_absolute():
                cam[key] = str(base / ref)
    return data


def load_rig_config(path, overrides=()) -> RigConfig:
    """Read a rig config (TOML), inline its profiles, apply ``KEY=VALUE`` overrides and validate.

    Raises
    ------
    confkit.ConfigError
        Naming the file, the key and what was expected.
    """
    path = Path(path)
    data = confkit.read_toml(path)
    data = _inline_profiles(data, path.parent, str(path))
    # an override may name another profile file: those first, so that keys inside it can be overridden too
    parsed = [confkit.parse_override(o) if isinstance(o, str) else o for o in overrides]
    files = [o for o in parsed if o[0] in ("vise.profile", "force.profile") and isinstance(o[1], str)]
    data = _inline_profiles(confkit.apply_overrides(data, files), path.parent, str(path))
    data = confkit.apply_overrides(data, [o for o in parsed if o not in files])
    data = _resolve_files(data, path.parent)
    cfg = confkit.load_dict(RigConfig, data, source=str(path))
    cfg._source = str(path)
    return cfg


def rig_config_from_dict(data: dict, *, source: str = "<config>", base: Path | str = ".") -> RigConfig:
    """Validate an already-parsed rig config (profiles by path are resolved against ``base``)."""
    import copy

    data = _resolve_files(_inline_profiles(copy.deepcopy(data), Path(base), source), Path(base))
    cfg = confkit.load_dict(RigConfig, data, source=source)
    cfg._source = source
    return cfg
