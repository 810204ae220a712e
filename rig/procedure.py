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


class _Run:
    def __init__(self, session, tube, hold, progress, capture, stop, procedure=None):
        cfg = session.config
        self.s, self.cfg, self.p = session, cfg, procedure or cfg.procedure
        self.h = hold or cfg.hold
        self.tube, self.progress, self.capture, self.stop = tube, progress, capture, stop
        self.clock = session.clock
        self.t0 = self.clock.now()
        self.tr = {"time_s": [], "force_n": [], "force_filtered_n": [], "position_mm": [], "phase": []}
        self.events: list[tuple[float, str]] = []
        self.phase = "connect"
        self.backlash = Backlash(backlash_mm=cfg.vise.backlash_mm)
        self.filter = MovingAverage(window_s=self.p.filter_window_s)
        self.last_ok = {"force": 0.0, "vise": 0.0}
        self.force_n = self.filtered_n = float("nan")
        self.motor_mm = float("nan")
        self.busy = False
        self.retries0 = session.retries
        self.force_watch = True
        self.baseline_n = 0.0  # residual zero after the device's tare, removed in software
        self.hold_stats = None
        self.deflection = self.position = self.settle = self.loop_rate = None
        self.sim_truth = None
        self.photo = None

    # -- bookkeeping ----------------------------------------------------------------------------------------
    def now(self) -> float:
        return self.clock.now() - self.t0

    def event(self, text: str) -> None:
        self.events.append((round(self.now(), 4), text))
        log.info("%s", text)

    def set_phase(self, phase: str) -> None:
        self.phase = phase
        self.event(f"phase {phase}")

    def _silent(self, device: str, exc: Exception) -> None:
        quiet = self.now() - self.last_ok[device]
        if quiet > self.p.watchdog_s:
            raise _Abort(f"{device} not answering for {quiet:.2f} s (watchdog {self.p.watchdog_s} s): {exc}",
                         kind="watchdog")
        self.event(f"{device} read failed, still within the watchdog: {exc}")

    def read_force(self) -> None:
        try:
            r = self.s.force.read()
        except CommsError as exc:
            if self.force_watch:
                self._silent("force", exc)
            return
        self.last_ok["force"] = self.now()
        self.force_n = r.value - self.baseline_n
        self.filtered_n = self.filter.add(self.now(), self.force_n)

    def read_vise(self) -> None:
        try:
            st = self.s.vise.status()
        except CommsError as exc:
            self._silent("vise", exc)
            return
        self.last_ok["vise"] = self.now()
        self.motor_mm, self.busy = st.position_mm, st.busy
        self.backlash.update(st.position_mm)
        if st.alarm:
            raise _Abort(f"vise drive alarm (code 0x{st.alarm_code:X})", kind="drive_alarm")

    def sample(self, *, force: bool = True) -> None:
        if self.stop is not None and self.stop.is_set():
            raise _Abort("stopped by the operator", kind="operator")
        if force:
            self.read_force()
        self.read_vise()
        t = self.now()
        self.tr["time_s"].append(t)
        self.tr["force_n"].append(self.force_n)
        self.tr["force_filtered_n"].append(self.filtered_n)
        self.tr["position_mm"].append(self.motor_mm)
        self.tr["phase"].append(PHASE_CODES[self.phase])
        # |F|: a sensor with inverted polarity reports the same push as a negative force
        if force and abs(self.force_n) > self.p.force_ceiling_n:
            self._estop()
            raise _Abort(f"force ceiling exceeded: |{self.force_n:.4f} N| > {self.p.force_ceiling_n} N",
                         kind="ceiling")
        if self.progress is not None:
            self.progress(self.phase, float(self.filtered_n), float(self.motor_mm))

    def move_to(self, motor_mm: float, speed_mm_s: float) -> None:
        try:
            self.s.vise.move_to(motor_mm, speed_mm_s=speed_mm_s)
        except TravelLimitError as exc:
            raise _Abort(str(exc), kind="travel_limit") from None
        except CommsError as exc:
            raise _Abort(f"vise not answering: {exc}", kind="device") from None

    def _estop(self) -> None:
        try:
            self.s.vise.emergency_stop()
            self.event("emergency stop")
        except RigError as exc:
            self.event(f"emergency stop failed: {exc}")

    def wait_move(self, *, force: bool = True, timeout_s: float = 60.0, until=None) -> bool:
        """Sample every period until the axis is idle (True) or ``until()`` holds (False)."""
        t_end = self.now() + timeout_s
        period = self.p.control_period_s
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

    # -- the test -------------------------------------------------------------------------------------------
    def run(self) -> None:
        p, vise = self.p, self.s.vise
        b = self.cfg.vise.backlash_mm
        self.set_phase("connect")
        st = vise.status()
        if st.alarm:  # left over from an earlier stop; cleared before anything moves
            vise.clear_alarm()
            self.event(f"cleared a drive alarm (code 0x{st.alarm_code:X})")
        self.sample()
        if abs(self.motor_mm - p.retract_to_mm) > 1e-3:
            self.move_to(p.retract_to_mm, p.approach_fast_speed_mm_s)
            self.wait_move()
        self.backlash = Backlash(backlash_mm=b, carriage_mm=self.motor_mm)

        self.set_phase("tare")
        try:
            self.s.force.tare()
        except CommsError as exc:
            raise _Abort(f"force not answering at tare: {exc}", kind="device") from None
        self.clock.sleep(0.05)
        zeros = []
        for _ in range(16):
            t_next = self.now() + 0.5 * p.control_period_s
            self.sample()
            zeros.append(self.force_n)
            self.clock.sleep(t_next - self.now())
        noise = float(np.std(zeros))
        if abs(float(np.mean(zeros))) > max(5 * noise, 0.5 * p.contact_threshold_n) + 1e-9:
            raise _Abort(f"force not zero after tare ({np.mean(zeros):.4f} N): is the tube touching the platform?",
                         kind="tare")
        self.baseline_n = float(np.mean(zeros))
        threshold = max(p.contact_threshold_n, 6 * noise)
        self.filter.reset()
        self.event(f"tared; noise {noise:.2e} N, contact threshold {threshold:.4f} N")

        def touching():
            return abs(self.filtered_n) > threshold

        self.set_phase("approach_fast")
        self.move_to(p.approach_fast_mm, p.approach_fast_speed_mm_s)
        if not self.wait_move(until=touching):
            vise.stop()
            self.event("contact during the fast approach (approach_fast_mm is too long for this tube)")
        self.set_phase("approach_slow")
        approach: list[tuple[float, float]] = []
        if not touching():
            self.move_to(p.approach_max_mm, p.approach_slow_speed_mm_s)

            def touching_logged():
                approach.append((self.backlash.carriage_mm, self.force_n))
                return touching()

            if self.wait_move(until=touching_logged):
                raise _Abort(f"no contact within approach_max_mm = {p.approach_max_mm} mm", kind="no_contact")
        if self.filtered_n < 0:  # pushed down, the sensor went negative: its polarity is not the profile's
            self._estop()
            raise _Abort(
                f"force fell instead of rising at contact ({self.filtered_n:.4f} N at carriage "
                f"{self.backlash.carriage_mm:.3f} mm): the force sensor reports compression as negative; set "
                "force.profile.polarity = -1 in the rig config (or the sensor's polarity setting) and run "
                "`bendlab rig check`", kind="polarity")
        contact, k0 = estimate_contact([a for a, _ in approach] or [self.backlash.carriage_mm],
                                       [f for _, f in approach] or [self.force_n], noise_n=max(noise, 1e-6))
        contact = min(contact, self.backlash.carriage_mm)
        if not math.isfinite(k0):
            k0 = max(self.filtered_n, threshold) / max(self.backlash.carriage_mm - contact, 0.05)
        self.t_contact = self.now()
        self.event(f"contact at carriage {contact:.4f} mm, initial stiffness {k0:.4g} N/mm")

        self.set_phase("load")
        self.loop(contact, k0, self.t_contact)

        self.set_phase("unload")
        self.move_to(max(p.retract_to_mm, self.backlash.motor_for(contact - 0.5)), p.load_speed_mm_s)
        self.wait_move()
        self.set_phase("retract")
        self.move_to(p.retract_to_mm, p.approach_fast_speed_mm_s)
        self.wait_move(force=False)

    def loop(self, contact: float, k0: float, t_contact: float) -> None:
        p, h = self.p, self.h
        target = p.force_target_n
        period = p.control_period_s
        ctl = AdaptiveForceController(target_n=target, gain=p.gain, max_step_mm=p.load_speed_mm_s * period,
                                      stiffness_n_per_mm=k0, integral_gain=p.integral_gain,
                                      free_length_mm=float(self.tube.length_mm - self.cfg.vise.clamp_length_mm))
        band = h.band_frac * target
        half_step = 0.5 / self.s.vise.steps_per_mm
        c_cmd = self.backlash.carriage_mm
        last_motor = None
        first_in_band = None
        t_hist, f_hist, ff_hist, c_hist = [], [], [], []
        cycles, t_loop0 = 0, self.now()
        while True:
            t_next = self.now() + period
            self.sample()
            cycles += 1
            t = self.now()
            t_hist.append(t); f_hist.append(self.force_n); ff_hist.append(self.filtered_n)
            c_hist.append(self.backlash.carriage_mm - contact)
            if abs(self.filtered_n - target) <= band:
                if first_in_band is None:
                    first_in_band = t
                    self.set_phase("hold")
                    self.event(f"in band {t - t_contact:.2f} s after contact")
                if t - first_in_band >= h.dwell_s and self._accept(t_hist, f_hist, ff_hist, c_hist, t, target, band):
                    break
            if t - t_contact > p.settle_timeout_s:
                raise _Abort(f"no stable hold within settle_timeout_s = {p.settle_timeout_s} s after contact",
                             kind="settle_timeout")
            step = ctl.step(self.filtered_n, self.backlash.carriage_mm - contact)
            c_cmd = max(contact - 1.0, c_cmd + step)
            motor = self.backlash.motor_for(c_cmd)
            if last_motor is None or abs(motor - last_motor) >= half_step:
                self.move_to(motor, p.load_speed_mm_s)
                last_motor = motor
            self.clock.sleep(t_next - self.now())
        self.loop_rate = cycles / max(self.now() - t_loop0, 1e-9)
        self.deflection = float(self.backlash.carriage_mm - contact)
        self.position = float(self.motor_mm)
        self.sim_truth = self.s.truth()
        self.event(f"hold accepted: mean {self.hold_stats.mean_n:.5f} N, deflection {self.deflection:.3f} mm")
        if self.capture is not None:
            self.set_phase("capture")
            self.photo = self.capture(self.s)
            self.event("photo taken" if self.photo is not None else "capture returned no photo")

    def _accept(self, t_hist, f_hist, ff_hist, c_hist, t, target, band) -> bool:
        t_arr = np.asarray(t_hist)
        # the window starts at the last sample at or before t - dwell, so it spans the whole dwell even
        # when a dropped reply left a gap
        start = int(np.searchsorted(t_arr, t - self.h.dwell_s, side="right")) - 1
        if start < 0:
            return False
        w = np.zeros(t_arr.size, bool)
        w[start:] = True
        ff = np.asarray(ff_hist)[w]
        f = np.asarray(f_hist)[w]
        err = float(np.max(np.abs(ff - target)))
        mean = float(np.mean(f))
        if err > band or abs(mean - target) > self.h.mean_tolerance_frac * target:
            return False
        if self.h.max_creep_frac_per_s > 0:
            tw, cw = t_arr[w], np.asarray(c_hist)[w]
            if tw[-1] - tw[0] > 0 and cw[-1] > 0:
                rate = float(np.polyfit(tw - tw[0], cw, 1)[0])  # mm/s, least squares over the dwell
                if abs(rate) > self.h.max_creep_frac_per_s * cw[-1]:
                    return False
        self.hold_stats = HoldStats(mean_n=mean, max_abs_error_n=err, duration_s=float(t_arr[w][-1] - t_arr[w][0]))
        self.settle = float(t_arr[w][0] - self.t_contact)
        return True

    # -- shutdown -------------------------------------------------------------------------------------------
    def retract_after_abort(self) -> None:
        """Stop and retract using only the vise (the force sensor may be the reason we stopped)."""
        self.phase = "aborted"
        self.force_watch = False
        try:
            self.s.vise.stop()
        except RigError as exc:
            self.event(f"stop failed: {exc}")
        try:
            deadline = time.monotonic() + 30.0  # wall clock: the shutdown must end even if the clock misbehaves
            st = self.s.vise.status()
            while st.busy and time.monotonic() < deadline:
                time.sleep(0.002)
                st = self.s.vise.status()
            if st.alarm:
                self.s.vise.clear_alarm()
            self.s.vise.move_to(self.p.retract_to_mm, speed_mm_s=self.p.approach_fast_speed_mm_s)
            st = self.s.vise.status()
            while st.busy and time.monotonic() < deadline:
                time.sleep(0.002)
                st = self.s.vise.status()
            self.event(f"retracted to {st.position_mm:.3f} mm")
            self.motor_mm = st.position_mm
        except RigError as exc:
            self.event(f"retract failed: {exc}")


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
    run = _Run(session, tube, hold, progress, capture, stop, procedure)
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
    traces = {k: np.asarray(v, dtype=np.int16 if k == "phase" else float) for k, v in run.tr.items()}
    return BendRecord(
        status=status, reason=reason, abort_kind=kind, force_target_n=float(run.p.force_target_n),
        hold=run.hold_stats,
        deflection_mm=run.deflection, position_mm=run.position, specimen=specimen,
        retries=int(session.retries - run.retries0), sim=run.sim_truth, traces=traces, events=run.events,
        settle_time_s=run.settle, loop_rate_hz=run.loop_rate, config=cfg.model_dump(mode="json"),
        config_hash=confkit.config_hash(cfg), started_at=started, finished_at=utc_now(timespec="milliseconds"), photo=run.photo,
    )
