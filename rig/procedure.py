"""The bend test: connect -> tare -> approach (fast, then slow) to contact -> closed-loop force control to
the target -> hold within the band for the dwell -> record -> capture hook -> unload and retract.

Safety is structural: every move is checked against the travel limits before it starts (the driver
refuses, nothing is written); a force whose magnitude |F| is above the ceiling stops the axis at once,
whatever sign the sensor gives it; contact is |F| above the threshold, and at contact the force must have
risen with the expected sign (compression positive after the profile's ``polarity``), or the test stops: a
sensor with inverted polarity would otherwise push on to ``approach_max_mm``; a device silent for longer
than ``procedure.watchdog_s`` stops the test; ``stop`` (Ctrl-C) stops it; and the retract runs in
``finally``, so an aborted test still returns its record, with status "aborted", the reason and its kind.

The force loop adapts to the specimen (see :class:`rig.control.AdaptiveForceController`): stiffness across
the tube range spans more than 100x, and the viscoelastic tube creeps at constant force, so the loop keeps
moving during the hold.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

import confkit
from recordkit import utc_now
from rig.config import HoldConfig, ProcedureConfig
from rig.control import AdaptiveForceController, Backlash, MovingAverage, estimate_contact
from rig.errors import CommsError, RigError, TravelLimitError
from rig.record import PHASE_CODES, BendRecord, HoldStats

log = logging.getLogger(__name__)


class _Abort(Exception):
    """Stop the test now; the message is the recorded reason, ``kind`` its class (see ``ABORT_KINDS``)."""

    def __init__(self, message: str, *, kind: str):
        super().__init__(message)
        self.kind = kind


#: ``BendRecord.abort_kind`` values.  "polarity" and "tare" are set-up faults that a retry does not fix.
ABORT_KINDS = ("operator", "interrupted", "ceiling", "watchdog", "polarity", "tare", "no_contact",
               "settle_timeout", "travel_limit", "drive_alarm", "device", "error")


#: The axis counts as at the start position within this, mm: well under one motor step of any profile.
AT_START_TOLERANCE_MM = 1e-3
#: Wait after the tare command before reading zeros, s: the sensor's tare takes a moment to apply.
TARE_SETTLE_S = 0.05
#: Readings of the zero after the tare: enough for a noise estimate, short enough to stay a bring-up step.
ZERO_SAMPLES = 16
#: The zero is read twice as fast as the loop runs (a fraction of ``control_period_s``): it is a short step.
ZERO_PERIOD_FRAC = 0.5
#: The zero is off when its mean is beyond this many noise sigmas (chance alone stays inside) ...
TARE_NOISE_SIGMAS = 5.0
#: ... and beyond this fraction of the contact threshold (a quiet sensor must still tolerate a small offset).
TARE_THRESHOLD_FRAC = 0.5
#: Slack on that bound, N: a mean at the bound to float rounding is not an offset.
TARE_ROUNDING_N = 1e-9
#: Contact needs the filtered |F| above this many noise sigmas too (noise alone must never count).
CONTACT_NOISE_SIGMAS = 6.0
#: Floor of the noise given to the contact fit, N: a noiseless simulated sensor would divide by zero.
MIN_FIT_NOISE_N = 1e-6
#: Floor of the travel past contact used for the first stiffness guess, mm: contact found at the carriage
#: itself would divide by zero.
MIN_GUESS_TRAVEL_MM = 0.05
#: The loop never commands the carriage more than this above the contact, mm (it may back off, not leave).
MAX_BACKOFF_MM = 1.0
#: A loop command closer than this many motor steps to the last one sent is not sent (it cannot move).
MIN_MOVE_STEPS = 0.5
#: Unload to this short of contact before the fast retract, mm: the tube is off the platform by then.
UNLOAD_CLEARANCE_MM = 0.5
#: A move that takes longer than this stops the test, s (session clock): the axis is stuck or not answering.
MOVE_TIMEOUT_S = 60.0
#: The retract after an abort gives up after this, s of wall time: the shutdown must end even if the
#: session clock misbehaves.
SHUTDOWN_WALL_S = 30.0
#: Poll period of the vise during that retract, s (wall).
SHUTDOWN_POLL_S = 0.002


class _BendTest:
    """One bend test in progress: its state, the samples it has taken, and its stages (:meth:`run`)."""

    def __init__(self, session, tube, hold, progress, capture, stop, procedure=None):
        config = session.config
        self.session, self.config = session, config
        self.procedure = procedure or config.procedure
        self.hold = hold or config.hold
        self.tube, self.progress, self.capture, self.stop = tube, progress, capture, stop
        self.clock = session.clock
        self.started_s = self.clock.now()
        self.traces = {"time_s": [], "force_n": [], "force_filtered_n": [], "position_mm": [], "phase": []}
        self.events: list[tuple[float, str]] = []
        self.phase = "connect"
        self.backlash = Backlash(backlash_mm=config.vise.backlash_mm)
        self.force_filter = MovingAverage(window_s=self.procedure.filter_window_s)
        self.last_answer_s = {"force": 0.0, "vise": 0.0}
        self.force_n = self.filtered_n = float("nan")
        self.motor_mm = float("nan")
        self.busy = False
        self.retries_at_start = session.retries
        self.watch_force = True
        self.baseline_n = 0.0  # residual zero after the device's tare, removed in software
        self.hold_stats = None
        self.deflection_mm = self.position_mm = self.settle_time_s = self.loop_rate_hz = None
        self.contact_at_s = None
        self.sim_truth = None
        self.photo = None

    # -- bookkeeping ----------------------------------------------------------------------------------------
    def now(self) -> float:
        return self.clock.now() - self.started_s

    def event(self, text: str) -> None:
        self.events.append((round(self.now(), 4), text))
        log.info("%s", text)

    def set_phase(self, phase: str) -> None:
        self.phase = phase
        self.event(f"phase {phase}")

    def _silent(self, device: str, exc: Exception) -> None:
        quiet = self.now() - self.last_answer_s[device]
        watchdog_s = self.procedure.watchdog_s
        if quiet > watchdog_s:
            raise _Abort(f"{device} not answering for {quiet:.2f} s (watchdog {watchdog_s} s): {exc}",
                         kind="watchdog")
        self.event(f"{device} read failed, still within the watchdog: {exc}")

    def read_force(self) -> None:
        try:
            reading = self.session.force.read()
        except CommsError as exc:
            if self.watch_force:
                self._silent("force", exc)
            return
        self.last_answer_s["force"] = self.now()
        self.force_n = reading.value - self.baseline_n
        self.filtered_n = self.force_filter.add(self.now(), self.force_n)

    def read_vise(self) -> None:
        try:
            status = self.session.vise.status()
        except CommsError as exc:
            self._silent("vise", exc)
            return
        self.last_answer_s["vise"] = self.now()
        self.motor_mm, self.busy = status.position_mm, status.busy
        self.backlash.update(status.position_mm)
        if status.alarm:
            raise _Abort(f"vise drive alarm (code 0x{status.alarm_code:X})", kind="drive_alarm")

    def sample(self, *, force: bool = True) -> None:
        if self.stop is not None and self.stop.is_set():
            raise _Abort("stopped by the operator", kind="operator")
        if force:
            self.read_force()
        self.read_vise()
        t = self.now()
        self.traces["time_s"].append(t)
        self.traces["force_n"].append(self.force_n)
        self.traces["force_filtered_n"].append(self.filtered_n)
        self.traces["position_mm"].append(self.motor_mm)
        self.traces["phase"].append(PHASE_CODES[self.phase])
        # |F|: a sensor with inverted polarity reports the same push as a negative force
        ceiling_n = self.procedure.force_ceiling_n
        if force and abs(self.force_n) > ceiling_n:
            self._estop()
            raise _Abort(f"force ceiling exceeded: |{self.force_n:.4f} N| > {ceiling_n} N", kind="ceiling")
        if self.progress is not None:
            self.progress(self.phase, float(self.filtered_n), float(self.motor_mm))

    def move_to(self, motor_mm: float, speed_mm_s: float) -> None:
        try:
            self.session.vise.move_to(motor_mm, speed_mm_s=speed_mm_s)
        except TravelLimitError as exc:
            raise _Abort(str(exc), kind="travel_limit") from None
        except CommsError as exc:
            raise _Abort(f"vise not answering: {exc}", kind="device") from None

    def _estop(self) -> None:
        try:
            self.session.vise.emergency_stop()
            self.event("emergency stop")
        except RigError as exc:
            self.event(f"emergency stop failed: {exc}")

    def wait_move(self, *, force: bool = True, timeout_s: float = MOVE_TIMEOUT_S, until=None) -> bool:
        """Sample every period until the axis is idle (True) or ``until()`` holds (False)."""
        t_end = self.now() + timeout_s
        period = self.procedure.control_period_s
        while True:
            t_next = self.now() + period
            self.sample(force=force)
            if until is not None and until():
                return False
            if not self.busy:
                return True
            if self.now() > t_end:
                raise _Abort(f"vise move did not finish within {timeout_s} s", kind="device")
            self.clock.sleep(t_next - self.now())

    # -- the test, stage by stage ---------------------------------------------------------------------------
    def run(self) -> None:
        self._connect()
        noise_n, threshold_n = self._tare()
        contact_mm, stiffness_n_per_mm = self._approach(noise_n, threshold_n)
        self.set_phase("load")
        self._load_and_hold(contact_mm, stiffness_n_per_mm)
        self._take_photo()
        self._unload_and_retract(contact_mm)

    def _connect(self) -> None:
        """Clear a left-over alarm and bring the axis to the start (``retract_to_mm``)."""
        procedure, vise = self.procedure, self.session.vise
        self.set_phase("connect")
        status = vise.status()
        if status.alarm:  # left over from an earlier stop; cleared before anything moves
            vise.clear_alarm()
            self.event(f"cleared a drive alarm (code 0x{status.alarm_code:X})")
        self.sample()
        if abs(self.motor_mm - procedure.retract_to_mm) > AT_START_TOLERANCE_MM:
            self.move_to(procedure.retract_to_mm, procedure.approach_fast_speed_mm_s)
            self.wait_move()
        self.backlash = Backlash(backlash_mm=self.config.vise.backlash_mm, carriage_mm=self.motor_mm)

    def _tare(self) -> tuple[float, float]:
        """Tare, read the zero and its noise; (noise, contact threshold), N.

        Raises ``_Abort`` (kind "tare") when the zero is off: the tube touching the platform, say.
        """
        procedure = self.procedure
        self.set_phase("tare")
        try:
            self.session.force.tare()
        except CommsError as exc:
            raise _Abort(f"force not answering at tare: {exc}", kind="device") from None
        self.clock.sleep(TARE_SETTLE_S)
        zeros = []
        for _ in range(ZERO_SAMPLES):
            t_next = self.now() + ZERO_PERIOD_FRAC * procedure.control_period_s
            self.sample()
            zeros.append(self.force_n)
            self.clock.sleep(t_next - self.now())
        noise_n = float(np.std(zeros))
        offset_bound_n = max(TARE_NOISE_SIGMAS * noise_n, TARE_THRESHOLD_FRAC * procedure.contact_threshold_n)
        if abs(float(np.mean(zeros))) > offset_bound_n + TARE_ROUNDING_N:
            raise _Abort(f"force not zero after tare ({np.mean(zeros):.4f} N): is the tube touching the platform?",
                         kind="tare")
        self.baseline_n = float(np.mean(zeros))
        threshold_n = max(procedure.contact_threshold_n, CONTACT_NOISE_SIGMAS * noise_n)
        self.force_filter.reset()
        self.event(f"tared; noise {noise_n:.2e} N, contact threshold {threshold_n:.4f} N")
        return noise_n, threshold_n

    def _approach(self, noise_n: float, threshold_n: float) -> tuple[float, float]:
        """Fast, then slow, to contact; (carriage position at contact, mm; initial stiffness, N/mm).

        Raises ``_Abort`` for no contact within ``approach_max_mm`` and for a force that fell at contact
        (the sensor's polarity is not the profile's).
        """
        procedure = self.procedure

        def touching():
            return abs(self.filtered_n) > threshold_n

        self.set_phase("approach_fast")
        self.move_to(procedure.approach_fast_mm, procedure.approach_fast_speed_mm_s)
        if not self.wait_move(until=touching):
            self.session.vise.stop()
            self.event("contact during the fast approach (approach_fast_mm is too long for this tube)")
        self.set_phase("approach_slow")
        approach: list[tuple[float, float]] = []  # (carriage mm, force N) on the way in
        if not touching():
            self.move_to(procedure.approach_max_mm, procedure.approach_slow_speed_mm_s)

            def touching_logged():
                approach.append((self.backlash.carriage_mm, self.force_n))
                return touching()

            if self.wait_move(until=touching_logged):
                raise _Abort(f"no contact within approach_max_mm = {procedure.approach_max_mm} mm",
                             kind="no_contact")
        if self.filtered_n < 0:  # pushed down, the sensor went negative: its polarity is not the profile's
            self._estop()
            raise _Abort(
                f"force fell instead of rising at contact ({self.filtered_n:.4f} N at carriage "
                f"{self.backlash.carriage_mm:.3f} mm): the force sensor reports compression as negative; set "
                "force.profile.polarity = -1 in the rig config (or the sensor's polarity setting) and run "
                "`bendlab rig check`", kind="polarity")
        contact_mm, stiffness = estimate_contact([a for a, _ in approach] or [self.backlash.carriage_mm],
                                                 [f for _, f in approach] or [self.force_n],
                                                 noise_n=max(noise_n, MIN_FIT_NOISE_N))
        contact_mm = min(contact_mm, self.backlash.carriage_mm)
        if not math.isfinite(stiffness):
            stiffness = (max(self.filtered_n, threshold_n)
                         / max(self.backlash.carriage_mm - contact_mm, MIN_GUESS_TRAVEL_MM))
        self.contact_at_s = self.now()
        self.event(f"contact at carriage {contact_mm:.4f} mm, initial stiffness {stiffness:.4g} N/mm")
        return contact_mm, stiffness

    def _load_and_hold(self, contact_mm: float, stiffness_n_per_mm: float) -> None:
        """Force control to the target, until the hold is accepted (:meth:`_accept`) or times out."""
        procedure, hold = self.procedure, self.hold
        target_n = procedure.force_target_n
        period_s = procedure.control_period_s
        free_length_mm = float(self.tube.length_mm - self.config.vise.clamp_length_mm)
        controller = AdaptiveForceController(target_n=target_n, gain=procedure.gain,
                                             max_step_mm=procedure.load_speed_mm_s * period_s,
                                             stiffness_n_per_mm=stiffness_n_per_mm,
                                             integral_gain=procedure.integral_gain, free_length_mm=free_length_mm)
        band_n = hold.band_frac * target_n
        min_move_mm = MIN_MOVE_STEPS / self.session.vise.steps_per_mm
        commanded_mm = self.backlash.carriage_mm
        last_motor_mm = None
        first_in_band_s = None
        history = _HoldHistory()
        cycles, loop_started_s = 0, self.now()
        while True:
            t_next = self.now() + period_s
            self.sample()
            cycles += 1
            t = self.now()
            history.add(t, self.force_n, self.filtered_n, self.backlash.carriage_mm - contact_mm)
            if abs(self.filtered_n - target_n) <= band_n:
                if first_in_band_s is None:
                    first_in_band_s = t
                    self.set_phase("hold")
                    self.event(f"in band {t - self.contact_at_s:.2f} s after contact")
                if t - first_in_band_s >= hold.dwell_s and self._accept(history, t, target_n, band_n):
                    break
            if t - self.contact_at_s > procedure.settle_timeout_s:
                raise _Abort(f"no stable hold within settle_timeout_s = {procedure.settle_timeout_s} s after "
                             "contact", kind="settle_timeout")
            step_mm = controller.step(self.filtered_n, self.backlash.carriage_mm - contact_mm)
            commanded_mm = max(contact_mm - MAX_BACKOFF_MM, commanded_mm + step_mm)
            motor_mm = self.backlash.motor_for(commanded_mm)
            if last_motor_mm is None or abs(motor_mm - last_motor_mm) >= min_move_mm:
                self.move_to(motor_mm, procedure.load_speed_mm_s)
                last_motor_mm = motor_mm
            self.clock.sleep(t_next - self.now())
        self.loop_rate_hz = cycles / max(self.now() - loop_started_s, 1e-9)
        self.deflection_mm = float(self.backlash.carriage_mm - contact_mm)
        self.position_mm = float(self.motor_mm)
        self.sim_truth = self.session.truth()
        self.event(f"hold accepted: mean {self.hold_stats.mean_n:.5f} N, deflection {self.deflection_mm:.3f} mm")

    def _accept(self, history: "_HoldHistory", t: float, target_n: float, band_n: float) -> bool:
        """The hold is accepted: over the last dwell, filtered force in the band, mean within tolerance and
        the creep slowed down (``HoldConfig``); sets ``hold_stats`` and ``settle_time_s``."""
        hold = self.hold
        t_arr = np.asarray(history.time_s)
        # the window starts at the last sample at or before t - dwell, so it spans the whole dwell even
        # when a dropped reply left a gap
        start = int(np.searchsorted(t_arr, t - hold.dwell_s, side="right")) - 1
        if start < 0:
            return False
        window = np.zeros(t_arr.size, bool)
        window[start:] = True
        filtered = np.asarray(history.filtered_n)[window]
        force = np.asarray(history.force_n)[window]
        max_error_n = float(np.max(np.abs(filtered - target_n)))
        mean_n = float(np.mean(force))
        if max_error_n > band_n or abs(mean_n - target_n) > hold.mean_tolerance_frac * target_n:
            return False
        if hold.max_creep_frac_per_s > 0:
            tw, cw = t_arr[window], np.asarray(history.travel_mm)[window]
            if tw[-1] - tw[0] > 0 and cw[-1] > 0:
                rate = float(np.polyfit(tw - tw[0], cw, 1)[0])  # mm/s, least squares over the dwell
                if abs(rate) > hold.max_creep_frac_per_s * cw[-1]:
                    return False
        self.hold_stats = HoldStats(mean_n=mean_n, max_abs_error_n=max_error_n,
                                    duration_s=float(t_arr[window][-1] - t_arr[window][0]))
        self.settle_time_s = float(t_arr[window][0] - self.contact_at_s)
        return True

    def _take_photo(self) -> None:
        """The capture hook, once, with the vise still at the hold position."""
        if self.capture is not None:
            self.set_phase("capture")
            self.photo = self.capture(self.session)
            self.event("photo taken" if self.photo is not None else "capture returned no photo")

    def _unload_and_retract(self, contact_mm: float) -> None:
        procedure = self.procedure
        self.set_phase("unload")
        self.move_to(max(procedure.retract_to_mm, self.backlash.motor_for(contact_mm - UNLOAD_CLEARANCE_MM)),
                     procedure.load_speed_mm_s)
        self.wait_move()
        self.set_phase("retract")
        self.move_to(procedure.retract_to_mm, procedure.approach_fast_speed_mm_s)
        self.wait_move(force=False)

    # -- shutdown -------------------------------------------------------------------------------------------
    def retract_after_abort(self) -> None:
        """Stop and retract using only the vise (the force sensor may be the reason we stopped)."""
        vise = self.session.vise
        self.phase = "aborted"
        self.watch_force = False
        try:
            vise.stop()
        except RigError as exc:
            self.event(f"stop failed: {exc}")
        try:
            deadline = time.monotonic() + SHUTDOWN_WALL_S  # wall clock: see SHUTDOWN_WALL_S
            status = vise.status()
            while status.busy and time.monotonic() < deadline:
                time.sleep(SHUTDOWN_POLL_S)
                status = vise.status()
            if status.alarm:
                vise.clear_alarm()
            vise.move_to(self.procedure.retract_to_mm, speed_mm_s=self.procedure.approach_fast_speed_mm_s)
            status = vise.status()
            while status.busy and time.monotonic() < deadline:
                time.sleep(SHUTDOWN_POLL_S)
                status = vise.status()
            self.event(f"retracted to {status.position_mm:.3f} mm")
            self.motor_mm = status.position_mm
        except RigError as exc:
            self.event(f"retract failed: {exc}")


class _HoldHistory:
    """The load phase's samples the hold is judged on: time, force, filtered force, travel past contact."""

    def __init__(self):
        self.time_s: list[float] = []
        self.force_n: list[float] = []
        self.filtered_n: list[float] = []
        self.travel_mm: list[float] = []

    def add(self, time_s: float, force_n: float, filtered_n: float, travel_mm: float) -> None:
        self.time_s.append(time_s)
        self.force_n.append(force_n)
        self.filtered_n.append(filtered_n)
        self.travel_mm.append(travel_mm)


def run_bend_test(session, tube, *, hold: HoldConfig | None = None, procedure: ProcedureConfig | None = None,
                  progress=None, capture=None, stop=None) -> BendRecord:
    """Run one bend test on an open rig and return its record (also when it aborts).

    Parameters
    ----------
    session : RigSession
        From :func:`rig.launch.open_rig`.
    tube : mechanics.Tube
        The specimen in the vise (a session with a ``specimen_loader``, the simulator's, has it loaded
        unless it already is).
    hold : HoldConfig, optional
        Overrides ``config.hold``.
    procedure : ProcedureConfig, optional
        Overrides ``config.procedure`` (``bendlab rig check`` runs its ceiling-stop step this way).
    progress : callable (phase: str, force_n: float, position_mm: float), optional
        Called every control period.
    capture : callable (session) -> Photo or None, optional
        Called once during the hold, after the dwell is accepted, with the vise still at the hold position.
    stop : threading.Event, optional
        When set (Ctrl-C), the test stops and the vise retracts; status "aborted".

    Returns
    -------
    BendRecord
    """
    cfg = session.config
    loader = session.specimen_loader
    if loader is not None and loader.tube is not tube:
        loader.load_specimen(tube)
    started = utc_now(timespec="milliseconds")
    run = _BendTest(session, tube, hold, progress, capture, stop, procedure)
    status, reason, kind = "ok", "hold complete", None
    try:
        run.run()
        run.set_phase("done")
    except _Abort as exc:
        status, reason, kind = "aborted", str(exc), exc.kind
        run.event(f"abort: {reason}")
    except KeyboardInterrupt:
        status, reason, kind = "aborted", "interrupted (Ctrl-C)", "interrupted"
        run.event(f"abort: {reason}")
    except RigError as exc:  # a device refused or failed in a way the steps above did not expect
        status, reason, kind = "aborted", f"{type(exc).__name__}: {exc}", "device"
        run.event(f"abort: {reason}")
    except Exception as exc:  # a bug or an unexpected device reply: still stop safely and keep the record
        log.exception("bend test failed")
        status, reason, kind = "aborted", f"{type(exc).__name__}: {exc}", "error"
        run.event(f"abort: {reason}")
    finally:
        if status != "ok":
            run.retract_after_abort()
        if run.sim_truth is None:
            run.sim_truth = session.truth()  # the state the test ended in (None on a real rig)
    free_len = float(tube.length_mm - cfg.vise.clamp_length_mm)
    free = tube.free_part(cfg.vise.clamp_length_mm)
    specimen = {
        "diameter_mm": float(np.median(free.outer_diameter_mm)),
        "thickness_mm": None if tube.thickness_mm is None else float(np.median(free.thickness_mm)),
        "length_mm": float(tube.length_mm),
        "free_length_mm": free_len,
        "sample_id": None if loader is None else loader.sample_id,
    }
    traces = {k: np.asarray(v, dtype=np.int16 if k == "phase" else float) for k, v in run.traces.items()}
    return BendRecord(
        status=status, reason=reason, abort_kind=kind, force_target_n=float(run.procedure.force_target_n),
        hold=run.hold_stats,
        deflection_mm=run.deflection_mm, position_mm=run.position_mm, specimen=specimen,
        retries=int(session.retries - run.retries_at_start), sim=run.sim_truth, traces=traces, events=run.events,
        settle_time_s=run.settle_time_s, loop_rate_hz=run.loop_rate_hz, config=cfg.model_dump(mode="json"),
        config_hash=confkit.config_hash(cfg), started_at=started, finished_at=utc_now(timespec="milliseconds"), photo=run.photo,
    )
