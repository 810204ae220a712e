"""The record of one bend test: start, configuration, events, stop; traces with units."""

from __future__ import annotations

from dataclasses import dataclass, field

from recordkit import software_version



#: phase codes used in ``traces["phase"]``
PHASE_NAMES = ("connect", "tare", "approach_fast", "approach_slow", "load", "hold", "capture", "unload",
               "retract", "done", "aborted")
PHASE_CODES = {name: i for i, name in enumerate(PHASE_NAMES)}


@dataclass(frozen=True)
class HoldStats:
    """Force over the accepted dwell: mean (N), max |filtered - target| (N), duration (s)."""

    mean_n: float
    max_abs_error_n: float
    duration_s: float

    def to_json_dict(self) -> dict:
        return {"mean_n": self.mean_n, "max_abs_error_n": self.max_abs_error_n, "duration_s": self.duration_s}


@dataclass(frozen=True)
class BendRecord:
    """One bend test as run.

    Attributes
    ----------
    status : {"ok", "aborted"}
    reason : str
        Why it stopped ("hold complete", "force ceiling 1.5 N exceeded ...", ...).
    abort_kind : str or None
        The class of the reason when aborted (``rig.procedure.ABORT_KINDS``: "ceiling", "polarity",
        "watchdog", ...); None when ok.  "polarity" and "tare" are set-up faults a retry does not fix.
    force_target_n : float, N
    hold : HoldStats or None
        None when the test never reached a valid hold.
    deflection_mm : float or None, mm
        Vise travel from first contact to the end of the dwell, backlash-corrected.
    position_mm : float or None, mm
        Vise (motor feedback) position at the end of the dwell.
    specimen : dict
        diameter_mm, thickness_mm, length_mm, free_length_mm (and sample_id when known).
    retries : int
        Comms retries during the test.
    sim : dict or None
        The simulator's truth at the end of the dwell.
    traces : dict of (N,) arrays
        ``time_s`` (s from start), ``force_n`` (N, tared raw), ``force_filtered_n`` (N), ``position_mm`` (mm,
        motor feedback), ``phase`` (int codes into ``phase_names``).
    phase_names : tuple of str
    events : list of (time_s, str)
    settle_time_s : float or None, s
        From contact to the start of the accepted dwell.
    loop_rate_hz : float or None
        Control-loop rate on the session clock during load and hold.
    photo : rig.camera.Photo or None
    config : dict
        The resolved rig config.
    config_hash : str
    started_at, finished_at : str
        ISO 8601 UTC.
    """

    status: str
    reason: str
    force_target_n: float
    hold: HoldStats | None
    deflection_mm: float | None
    position_mm: float | None
    specimen: dict
    retries: int
    sim: dict | None
    traces: dict
    events: list
    settle_time_s: float | None
    loop_rate_hz: float | None
    config: dict
    config_hash: str
    started_at: str
    finished_at: str
    photo: object | None = field(default=None, compare=False)
    abort_kind: str | None = None
    phase_names: tuple = PHASE_NAMES
    software_version: str = field(default_factory=software_version)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json_dict(self) -> dict:
        """The CLI's ``--json`` object: exactly the fields the issue lists (``sim`` only in simulation)."""
        out = {
            "status": self.status,
            "reason": self.reason,
            "force_target_n": self.force_target_n,
            "hold": None if self.hold is None else self.hold.to_json_dict(),
            "deflection_mm": self.deflection_mm,
            "specimen": {k: self.specimen.get(k) for k in ("diameter_mm", "thickness_mm", "length_mm",
                                                           "free_length_mm")},
            "retries": self.retries,
        }
        if self.sim is not None:
            out["sim"] = self.sim
        return out

    def summary_dict(self) -> dict:
        """Everything but the traces, photo and config: for logs and the readable summary."""
        out = self.to_json_dict()
        out.update(abort_kind=self.abort_kind, position_mm=self.position_mm, settle_time_s=self.settle_time_s, loop_rate_hz=self.loop_rate_hz,
                   config_hash=self.config_hash, started_at=self.started_at, finished_at=self.finished_at,
                   software_version=self.software_version, sample_id=self.specimen.get("sample_id"))
        return out
