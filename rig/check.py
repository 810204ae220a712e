"""``bendlab rig check``: the bring-up checklist a technician runs on a new bench, one result per step.

Steps, in order (each runs even when an earlier one failed, so one run shows every problem):

1. ``link``: both devices answered when the rig opened; which profile, address and unit.
2. ``status``: the drive is ready and reports no alarm.
3. ``zero``: after a tare the force reads zero, and its noise over 2 s leaves the contact threshold usable.
4. ``polarity``: the operator presses the platform lightly (the simulator does it): the force must rise
   with the positive sign, and come back to zero when released (a gauge left in a peak mode does not).
5. ``jog``: 1 mm out and back within the travel limits, position read back; a move past the limits is
   refused before anything is written.
6. ``home``: the home position lies within the limits; the axis homes there and reads it back.
7. ``ceiling``: an approach into a stiff specimen stops at the force ceiling (|F|) and retracts: the bend
   test's own safety path (:func:`rig.procedure.run_bend_test` with contact detection out of reach).

Who presses the platform and clamps the stiff specimen is an :class:`Operator`: the simulated rig's session
carries one that does both in the simulated world (``session.bench_operator``, a
``rig.sim.operator.SimOperator``); the CLI's console operator asks the technician.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

import mechanics
from rig.errors import RigError, TravelLimitError
from rig.procedure import (CONTACT_NOISE_SIGMAS, TARE_NOISE_SIGMAS, TARE_ROUNDING_N, TARE_SETTLE_S,
                           TARE_THRESHOLD_FRAC, run_bend_test)

#: step name -> title, in the order they run
STEPS = {
    "link": "link and identity",
    "status": "status and alarms",
    "zero": "force zero and noise",
    "polarity": "force polarity",
    "jog": "jog 1 mm each way",
    "home": "homing within limits",
    "ceiling": "force ceiling stop",
}

#: the stiff specimen of the ceiling step in simulation: a solid 14 mm rod, 40 mm long (30 mm free)
STIFF_SPECIMEN_MM = (14.0, 7.0, 40.0)


@dataclass(frozen=True)
class CheckStep:
    """One step's result: ``detail`` says what was measured, or what is wrong and what to do."""

    name: str
    ok: bool
    detail: str
    values: dict = field(default_factory=dict)

    @property
    def title(self) -> str:
        return STEPS[self.name]

    def to_json_dict(self) -> dict:
        return {"step": self.name, "title": self.title, "ok": self.ok, "detail": self.detail, **self.values}


@dataclass(frozen=True)
class CheckReport:
    steps: list

    @property
    def ok(self) -> bool:
        return len(self.steps) == len(STEPS) and all(s.ok for s in self.steps)

    def to_json_dict(self) -> dict:
        return {"ok": self.ok, "steps": [s.to_json_dict() for s in self.steps]}


class Operator(Protocol):
    """The person at the bench (or the simulator standing in)."""

    def press_platform(self, timeout_s: float) -> None:
        """Ask for a light press on the platform, released again, within ``timeout_s``."""

    def stiff_specimen(self) -> "mechanics.Tube | None":
        """Have a stiff specimen clamped for the ceiling step; its geometry, or None to skip the step."""


class _Checks:
    def __init__(self, session, operator, press_timeout_s, release_timeout_s):
        self.session, self.operator = session, operator
        self.procedure = session.config.procedure
        self.press_timeout_s, self.release_timeout_s = press_timeout_s, release_timeout_s
        self.noise_n = None
        self.tol_mm = max(2.0 / session.vise.steps_per_mm, 0.005)

    # -- helpers -------------------------------------------------------------------------------------------
    def read_n(self) -> float:
        return self.session.force.read().value

    def sample(self, duration_s: float) -> np.ndarray:
        clock, period = self.session.clock, self.procedure.control_period_s
        t_end, out = clock.now() + duration_s, []
        while clock.now() < t_end:
            t_next = clock.now() + period
            out.append(self.read_n())
            clock.sleep(t_next - clock.now())
        return np.asarray(out)

    def wait_force(self, until, timeout_s: float) -> tuple[bool, float, float]:
        """Read every period until ``until(F)``; (reached, last F, F of largest magnitude seen)."""
        clock, period = self.session.clock, self.procedure.control_period_s
        t_end, extreme, f = clock.now() + timeout_s, 0.0, float("nan")
        while clock.now() < t_end:
            t_next = clock.now() + period
            f = self.read_n()
            extreme = f if abs(f) > abs(extreme) else extreme
            if until(f):
                return True, f, extreme
            clock.sleep(t_next - clock.now())
        return False, f, extreme

    def move(self, target_mm: float) -> float:
        v = self.session.vise
        v.move_to(target_mm, speed_mm_s=self.procedure.approach_slow_speed_mm_s)
        return v.wait_idle(timeout_s=30.0).position_mm

    # -- steps ---------------------------------------------------------------------------------------------
    def link(self) -> CheckStep:
        s, cfg = self.session, self.session.config
        st = s.vise.status()
        unit = s.force.check_unit()
        vp, fp = cfg.vise.profile, cfg.force.profile
        return CheckStep("link", True,
                         f"vise {vp.name} on {s.vise.link} id {s.vise.device_id} (at {st.position_mm:.3f} mm); "
                         f"force {fp.name} on {s.force.link}, unit {unit}; {s.retries} retries so far",
                         {"vise_profile": vp.name, "force_profile": fp.name, "unit": unit, "retries": s.retries})

    def status(self) -> CheckStep:
        st = self.session.vise.status()
        values = {"ready": st.ready, "alarm": st.alarm, "alarm_code": st.alarm_code, "position_mm": st.position_mm}
        if st.alarm:
            return CheckStep("status", False,
                             f"drive alarm 0x{st.alarm_code:X}: read its meaning in the drive's manual (0x66 is "
                             "overtravel: a limit switch tripped or the soft limits exceed the hard ones), fix the "
                             "cause and clear it (the bend test clears a left-over alarm at start)", values)
        if not st.ready:
            return CheckStep("status", False, "drive not ready: check its main power and that no STOP or FREE "
                             "input is held on", values)
        return CheckStep("status", True, f"ready, no alarm, at {st.position_mm:.3f} mm", values)

    def zero(self) -> CheckStep:
        self.session.force.tare()
        self.session.clock.sleep(TARE_SETTLE_S)
        f = self.sample(2.0)
        mean, sd = float(np.mean(f)), float(np.std(f))
        self.noise_n = sd
        values = {"zero_n": mean, "noise_n": sd, "readings": int(f.size)}
        thr = self.procedure.contact_threshold_n
        # the bend test's own criteria (rig.procedure): a zero it would refuse, a contact threshold it would raise
        if abs(mean) > max(TARE_THRESHOLD_FRAC * thr, TARE_NOISE_SIGMAS * sd) + TARE_ROUNDING_N:
            return CheckStep("zero", False, f"not zero after the tare ({mean:+.4f} N): is something touching the "
                             "platform, or is the tare command of force.profile the device's?", values)
        if CONTACT_NOISE_SIGMAS * sd > 2 * thr:
            return CheckStep("zero", False, f"noisy: s.d. {sd:.2e} N over 2 s, so contact could only be seen above "
                             f"{CONTACT_NOISE_SIGMAS * sd:.4f} N (contact_threshold_n {thr} N): check the cable shield and ground, "
                             "and the sensor's filter setting", values)
        return CheckStep("zero", True, f"zero {mean:+.5f} N, noise {sd:.2e} N s.d. over 2 s ({f.size} readings)",
                         values)

    def polarity(self) -> CheckStep:
        sd = self.noise_n if self.noise_n is not None else float(np.std(self.sample(0.5)))
        seen = max(2 * self.procedure.contact_threshold_n, 10 * sd)
        back = max(0.5 * self.procedure.contact_threshold_n, 5 * sd)
        base = float(np.mean(self.sample(0.2)))
        self.operator.press_platform(self.press_timeout_s)
        pressed, _, first = self.wait_force(lambda f: abs(f - base) > seen, self.press_timeout_s)
        values = {"press_n": first - base, "threshold_n": seen}
        if not pressed:
            return CheckStep("polarity", False, f"no press seen within {self.press_timeout_s:g} s (|F| stayed "
                             f"below {seen:.4f} N): press the platform lightly when asked; check that the platform "
                             "rests on the sensor", values)
        # follow the press to its top: its sign is read there, not at the first reading over the threshold
        _, _, top = self.wait_force(lambda f: abs(f - base) < 0.5 * abs(first - base), 0.5)
        extreme = first if abs(first - base) >= abs(top - base) else top
        values["press_n"] = extreme - base
        released, last, _ = self.wait_force(lambda f: abs(f - base) < back, self.release_timeout_s)
        values["after_release_n"] = last - base
        if extreme - base < 0:
            return CheckStep("polarity", False, f"pressing the platform read {extreme - base:+.4f} N: the sensor "
                             "reports compression as negative; set force.profile.polarity = -1 (or invert the "
                             "sensor's polarity setting)", values)
        if not released:
            return CheckStep("polarity", False, f"the force stayed at {last - base:+.4f} N after the press: the gauge "
                             "holds a peak (set it to current mode; a Series 5 profile reads ?C and sends CUR), or "
                             "the platform is still pressed", values)
        return CheckStep("polarity", True, f"press read {extreme - base:+.4f} N (compression positive) and came back "
                         "to zero", values)

    def jog(self) -> CheckStep:
        v = self.session.vise
        lo, hi = v.travel_mm
        p0 = v.status().position_mm
        out = p0 + 1.0 if p0 + 1.0 <= hi else p0 - 1.0
        values = {"from_mm": p0}
        if not lo <= out <= hi:
            return CheckStep("jog", False, f"no room for a 1 mm jog from {p0:.3f} mm within travel_mm "
                             f"[{lo}, {hi}]", values)
        link = getattr(v, "link", None)
        before = getattr(link, "requests", 0)
        try:
            v.move_to(hi + 1.0)
            v.stop()  # not reached: the driver refuses before writing (the check is that it does)
            refused = False
        except TravelLimitError:
            refused = getattr(link, "requests", 0) == before
        got_out = self.move(out)
        got_back = self.move(p0)
        values.update(out_mm=got_out, back_mm=got_back, limit_refused=refused)
        errs = [abs(got_out - out), abs(got_back - p0)]
        if not refused:
            return CheckStep("jog", False, "a move past travel_mm was not refused before it was written", values)
        if max(errs) > self.tol_mm:
            return CheckStep("jog", False, f"position read back {got_out:.4f} / {got_back:.4f} mm, asked {out:.4f} / "
                             f"{p0:.4f} mm: check steps_per_rev, microsteps and lead_mm against the drive's "
                             "resolution setting, and the feedback-position register", values)
        return CheckStep("jog", True, f"{p0:.3f} -> {got_out:.3f} -> {got_back:.3f} mm (within {self.tol_mm:.4f} mm); "
                         "a move past the limits was refused with nothing written", values)

    def home(self) -> CheckStep:
        v = self.session.vise
        prof = self.session.config.vise.profile
        how = ("an absolute move at vise.speed_mm_s" if prof.home_by == "move" else
               f"the drive's own homing at {prof.home_speed_steps_s / v.steps_per_mm:.2f} mm/s")
        values = {"home_mm": v.home_mm, "home_by": prof.home_by}
        v.home()  # refuses (TravelLimitError) a home position outside the limits or a too fast homing
        got = v.wait_idle(timeout_s=60.0).position_mm
        values["position_mm"] = got
        if abs(got - v.home_mm) > self.tol_mm:
            return CheckStep("home", False, f"homed to {got:.4f} mm, expected {v.home_mm:.4f} mm "
                             "(vise.profile.home_position_steps)", values)
        return CheckStep("home", True, f"home {v.home_mm:.3f} mm is within travel_mm; reached by {how}", values)

    def ceiling(self) -> CheckStep:
        p = self.procedure
        tube = self.operator.stiff_specimen()
        if tube is None:
            return CheckStep("ceiling", False, "skipped: no stiff specimen was clamped")
        # contact detection out of reach: only the ceiling can stop the approach
        proc = p.model_copy(update={"contact_threshold_n": 10.0 * p.force_ceiling_n})
        r = run_bend_test(self.session, tube, procedure=proc)
        f = np.abs(np.asarray(r.traces["force_n"], float))
        peak = float(np.nanmax(f)) if f.size and np.isfinite(f).any() else float("nan")
        end_mm = float(self.session.vise.status().position_mm)
        values = {"ceiling_n": p.force_ceiling_n, "peak_n": peak, "retracted_to_mm": end_mm,
                  "reason": r.reason}
        margin = max(0.2 * p.force_ceiling_n, 0.05)
        if r.abort_kind != "ceiling":
            return CheckStep("ceiling", False, f"the approach did not stop at the ceiling: {r.reason}", values)
        if not peak <= p.force_ceiling_n + margin:
            return CheckStep("ceiling", False, f"stopped, but at |F| {peak:.3f} N, more than {margin:.2f} N past the "
                             f"ceiling {p.force_ceiling_n} N: lower approach_slow_speed_mm_s or control_period_s",
                             values)
        if abs(end_mm - p.retract_to_mm) > self.tol_mm:
            return CheckStep("ceiling", False, f"stopped at the ceiling but did not retract ({end_mm:.3f} mm)", values)
        return CheckStep("ceiling", True, f"stopped at |F| {peak:.3f} N (ceiling {p.force_ceiling_n} N) and retracted "
                         f"to {end_mm:.3f} mm", values)


def run_checks(session, *, operator: Operator, press_timeout_s: float = 30.0, release_timeout_s: float = 5.0,
               on_step: Callable[[CheckStep], None] | None = None) -> CheckReport:
    """Run the bring-up checklist on an open rig.

    Parameters
    ----------
    session : RigSession
    operator : Operator
        Presses the platform and clamps the stiff specimen (``session.bench_operator`` in simulation).
    press_timeout_s, release_timeout_s : float, s (session clock)
        How long to wait for the press, and for the reading to come back after it.
    on_step : callable (CheckStep), optional
        Called as each step finishes.

    Returns
    -------
    CheckReport
        ``ok`` only when every step passed.
    """
    checks = _Checks(session, operator, press_timeout_s, release_timeout_s)
    steps = []
    for name in STEPS:
        try:
            step = getattr(checks, name)()
        except (RigError, TimeoutError) as exc:
            step = CheckStep(name, False, f"{type(exc).__name__}: {exc}")
        steps.append(step)
        if on_step is not None:
            on_step(step)
    return CheckReport(steps)


def failed_to_open(message: str) -> CheckReport:
    """The report when the rig could not be opened: the link step failed, the others did not run."""
    return CheckReport([CheckStep("link", False, message)])
