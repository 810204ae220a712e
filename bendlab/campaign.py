"""The calibration campaign: for each planned tube, insert it, run the bend test, photograph and measure it,
store everything, go on.  The one place that composes ``rig``, ``vision`` and ``dataset``.

Resumable: the campaign file records every attempt, so running the same plan again skips the samples that
are done and redoes the one that was in flight (a kill loses at most the test being run; see
:mod:`dataset.store`).  A sample is *done* when it has an ok test, or when the operator (or the
``on_failure`` policy) chose to skip it after a failure, or when it failed ``max_attempts`` times.  Failed
and aborted tests are always stored, with their status and reason; an attempt cut short by the operator
(Ctrl-C, the ``stop`` event) is stored as ``aborted`` with ``interrupted`` set and does not count as a
failure of the sample.  A set-up fault (:data:`SETUP_FAULTS`: the force sensor's polarity) stops the campaign
after storing its test, whatever the failure policy: every later sample would fail the same way.

An attempt *reaches the tube* when the bend test starts on it: the tube is in the rig (loaded into the
simulator, or the operator answered the "insert" prompt) and :func:`rig.procedure.run_bend_test` is called.
From there on the vise may move with the tube in it, and the attempt is stored and counts, whatever its end
(the procedure returns a record for every abort).  Before that point nothing happened to the tube, so an
attempt that ends there is not a test of the sample: nothing is stored, the sample stays to do, and the
campaign stops (:class:`OperatorAbort` -- the operator's prompt got no answer, or Ctrl-C at it -- ends it
as aborted by the operator; any other error there, as a set-up problem that the next sample would hit too).
Stored tests that never reached the tube (campaigns written before this rule stored an unanswered prompt as a
failed test) do not count either: see :func:`reached_tube`.

Photos are measured with what the rig config says about its camera (:class:`PhotoMeasurer`): its scale or
calibration and, on a cluttered bench, its empty-rig photo, both loaded once per campaign.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, Protocol

import dataset
import recordkit
from dataset import CampaignWriter, PlannedSample, TestEntry

log = logging.getLogger(__name__)

OnFailure = Literal["retry", "skip", "ask"]


class OperatorAbort(Exception):
    """The operator did not answer a prompt of the campaign (end of input, stdin not a terminal, Ctrl-C at the
    prompt): the campaign stops as aborted by the operator.  Raised by the ``insert`` and ``ask`` callbacks;
    the message says what happened."""


class _NotStarted(Exception):
    """An attempt that ended before it reached the tube (see the module docstring); nothing is stored."""

    def __init__(self, reason: str, *, by_operator: bool):
        super().__init__(reason)
        self.by_operator = by_operator
#: What the operator answers after a failed test.
Decision = Literal["retry", "skip", "stop"]


class CampaignReporter(Protocol):
    """What a campaign tells its user (the CLI draws a rich progress bar from it)."""

    def started(self, *, total: int, done: int) -> None: ...

    def sample_started(self, sample: PlannedSample, attempt: int) -> None: ...

    def phase(self, phase: str, force_n: float, position_mm: float) -> None: ...

    def sample_finished(self, entry: TestEntry, *, done: bool) -> None: ...


#: ``BendRecord.abort_kind`` values that stop the campaign instead of retrying: faults of the rig's set-up,
#: not of the sample (an inverted force sensor aborts every test at contact), so a retry or the next sample
#: would only abort the same way.
SETUP_FAULTS = ("polarity",)


@dataclass(frozen=True)
class CampaignSummary:
    """How a campaign run ended.  ``stopped``: the operator stopped it, or a set-up fault did (resume to go
    on); ``stop_reason`` says why when it was not the operator's Ctrl-C during a test.
    ``aborted_by_operator``: a prompt of the campaign got no answer (:class:`OperatorAbort`); the attempt it
    was asked for was not stored and its sample is still to do."""

    path: str
    n_planned: int
    n_ok: int
    n_skipped: int
    n_pending: int
    n_tests_run: int
    stopped: bool
    wall_s: float
    stop_reason: str = ""
    aborted_by_operator: bool = False

    def to_json_dict(self) -> dict:
        return dataclasses.asdict(self)


def reached_tube(entry: TestEntry) -> bool:
    """Whether a stored test reached the tube (see the module docstring).

    Every attempt that reached the tube is stored with its free length (the rig's clamp gives it, also when
    the test aborted at once); only an attempt that failed before the bend test started has none: campaigns
    written before such attempts were left unstored recorded an unanswered operator prompt this way (reason
    "Abort: ").  Those are not tests of the sample.

    >>> ok = dict(sample_id="S01", attempt=1, diameter_mm=6.0, thickness_mm=1.0, length_mm=100.0)
    >>> reached_tube(TestEntry(**ok, status="failed", reason="Abort: ", free_length_mm=math.nan))
    False
    >>> reached_tube(TestEntry(**ok, status="aborted", reason="force ceiling", free_length_mm=90.0))
    True
    """
    return entry.status == "ok" or not math.isnan(entry.free_length_mm)


def sample_state(entries: Iterable[TestEntry], skipped: Iterable[str]) -> dict[str, dict]:
    """Per sample: ``ok`` (has an ok test), ``failures`` (failed/aborted tests that reached the tube, not
    interrupted), ``skipped``.

    A skip is decided after a stored test; one decided after stored tests none of which reached the tube
    does not count (older campaigns skipped samples whose every "failure" was an unanswered prompt, see
    :func:`reached_tube`).
    """
    state: dict[str, dict] = {}
    tested: set[str] = set()
    for e in entries:
        s = state.setdefault(e.sample_id, {"ok": False, "failures": 0, "skipped": False})
        s["ok"] |= e.status == "ok"
        s["failures"] += e.status != "ok" and not e.interrupted and reached_tube(e)
        if reached_tube(e):
            tested.add(e.sample_id)
    for sid in set(skipped):
        untested = sid in state and sid not in tested
        state.setdefault(sid, {"ok": False, "failures": 0, "skipped": False})["skipped"] = not untested
    return state


def pending_samples(plan: list[PlannedSample], entries: Iterable[TestEntry], *, skipped: Iterable[str] = (),
                    max_attempts: int = 3) -> list[PlannedSample]:
    """The planned samples still to test, in plan order.

    >>> from dataset import make_plan
    >>> plan = make_plan(material="m", n_random=0, grid=(1, 3))
    >>> def test(sid, status="ok", attempt=1, interrupted=False):
    ...     return TestEntry(sample_id=sid, attempt=attempt, status=status, diameter_mm=6.0, thickness_mm=1.0,
    ...                      length_mm=100.0, free_length_mm=90.0, reason="" if status == "ok" else "why",
    ...                      interrupted=interrupted)
    >>> [s.sample_id for s in pending_samples(plan, [test("S01"), test("S02", "failed")])]
    ['S02', 'S03']
    >>> [s.sample_id for s in pending_samples(plan, [test("S01")], skipped=["S02"])]
    ['S03']
    >>> failed_thrice = [test("S02", "aborted", k) for k in (1, 2, 3)]
    >>> [s.sample_id for s in pending_samples(plan, [test("S01"), *failed_thrice], max_attempts=3)]
    ['S03']
    >>> [s.sample_id for s in pending_samples(plan, [test("S01", "aborted", 1, interrupted=True)])]
    ['S01', 'S02', 'S03']

    Attempts that never reached the tube (no free length: an unanswered prompt stored by an older campaign)
    leave the sample to do:

    >>> never = [dataclasses.replace(test("S01", "failed", k), free_length_mm=math.nan) for k in (1, 2, 3)]
    >>> [s.sample_id for s in pending_samples(plan, never, skipped=["S01"])]
    ['S01', 'S02', 'S03']
    """
    state = sample_state(entries, skipped)
    out = []
    for s in plan:
        st = state.get(s.sample_id, {"ok": False, "failures": 0, "skipped": False})
        if not (st["ok"] or st["skipped"] or st["failures"] >= max_attempts):
            out.append(s)
    return out


def _get(obj: Any, key: str, default=math.nan):
    """A field of a record part that may be a dataclass or a dict."""
    if obj is None:
        return default
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


def _storable(d: dict | None) -> dict | None:
    """Numbers, strings, arrays and nested dicts only (what a test file's HDF5 attributes and datasets hold;
    not JSON: arrays stay arrays)."""
    if d is None:
        return None
    import numpy as np

    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _storable(v)
        elif isinstance(v, (str, bool, int, float, np.ndarray, np.generic)):
            out[k] = v
        elif isinstance(v, (list, tuple)):
            try:
                out[k] = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                out[k] = str(v)
    return out


def measurement_dict(m) -> dict:
    """A vision Measurement as the plain dict stored under ``/entry/vision`` (edge points left out)."""
    out = {}
    for f in dataclasses.fields(m):
        if f.name == "edges_px":
            continue
        out[f.name] = getattr(m, f.name)
    return out


def entry_from_record(sample: PlannedSample, attempt: int, record, *, measurement=None, failure: str = "",
                      interrupted: bool = False, truth: dict | None = None) -> TestEntry:
    """Build the stored entry from a rig ``BendRecord`` and (when the photo was measured) a vision Measurement.

    ``failure`` makes an otherwise ok test ``failed`` with that reason (for example the photo could not be
    measured).  M = phi / s uses the photo's slope angle and measured arc length.
    """
    status, reason = record.status, record.reason or ""
    if status == "ok" and failure:
        status, reason = "failed", failure
    if interrupted:
        reason = "interrupted by the operator" + (f" ({reason})" if reason else "")
    if status not in dataset.schema.STATUSES:
        status, reason = "failed", f"rig status {record.status!r}: {reason}"
    spec, hold = record.specimen, record.hold
    photo = record.photo
    phi = s = metric = math.nan
    vision = None
    if measurement is not None:
        phi, s = float(measurement.phi_rad), float(measurement.arc_length_mm)
        metric = phi / s
        vision = measurement_dict(measurement)
    traces = {k: v for k, v in (record.traces or {}).items() if k != "phase_names"}
    phase_names = tuple((record.traces or {}).get("phase_names", getattr(record, "phase_names", ())) or ())
    sim = dict(record.sim or truth or {}) or None
    if photo is not None and photo.truth:
        sim = {**(sim or {}), "photo_truth": {k: v for k, v in photo.truth.items()
                                              if k in ("phi_rad", "deflection_mm", "arc_length_mm", "diameter_mm")}}
    return TestEntry(
        sample_id=sample.sample_id, attempt=attempt, status=status, reason=reason, interrupted=interrupted,
        diameter_mm=float(_get(spec, "diameter_mm", sample.diameter_mm)),
        thickness_mm=float(_get(spec, "thickness_mm", sample.thickness_mm)),
        length_mm=float(_get(spec, "length_mm", sample.length_mm)),
        free_length_mm=float(_get(spec, "free_length_mm")),
        force_target_n=float(record.force_target_n), force_n=float(_get(hold, "mean_n")),
        hold_max_error_n=float(_get(hold, "max_abs_error_n")), hold_duration_s=float(_get(hold, "duration_s")),
        deflection_mm=float(record.deflection_mm) if record.deflection_mm is not None else math.nan,
        phi_rad=phi, arc_length_mm=s, metric_per_mm=metric,
        started_at=record.started_at or "", finished_at=record.finished_at or "",
        traces=traces, phase_names=phase_names,
        photo=None if photo is None else photo.image,
        photo_info={} if photo is None else {k: v for k, v in (("mm_per_px", photo.mm_per_px),
                                                                ("taken_at", photo.taken_at),
                                                                ("source", photo.source)) if v is not None},
        vision=vision, config=record.config, config_hash=record.config_hash or "", sim=_storable(sim),
        notes=_record_notes(sample, record), retries=int(record.retries or 0),
    )


def decide(entry: TestEntry, *, failures: int, on_failure: OnFailure, max_attempts: int,
           ask: Callable[[TestEntry], Decision] | None = None) -> str:
    """What to do after a stored test: "done", "retry", "skip" or "stop".

    ``failures`` counts the sample's failed tests so far, this one included.  A sample that has failed
    ``max_attempts`` times is skipped whatever the policy (and the operator is not asked again).

    >>> ok = TestEntry(sample_id="S01", attempt=1, status="ok", diameter_mm=6.0, thickness_mm=1.0,
    ...                length_mm=100.0, free_length_mm=90.0)
    >>> bad = TestEntry(sample_id="S01", attempt=1, status="aborted", reason="force ceiling", diameter_mm=6.0,
    ...                 thickness_mm=1.0, length_mm=100.0, free_length_mm=90.0)
    >>> decide(ok, failures=0, on_failure="retry", max_attempts=3)
    'done'
    >>> [decide(bad, failures=k, on_failure="retry", max_attempts=3) for k in (1, 2, 3)]
    ['retry', 'retry', 'skip']
    >>> decide(bad, failures=1, on_failure="skip", max_attempts=3)
    'skip'
    >>> decide(bad, failures=1, on_failure="ask", max_attempts=3, ask=lambda e: "stop")
    'stop'
    """
    if entry.status == "ok":
        return "done"
    if failures >= max_attempts:
        log.warning("%s failed %d times; leaving it failed", entry.sample_id, failures)
        return "skip"
    if on_failure == "ask":
        if ask is None:
            raise ValueError("on_failure='ask' needs an ask callback")
        answer = ask(entry)
        if answer not in ("retry", "skip", "stop"):
            raise ValueError(f"the operator's answer must be retry, skip or stop, got {answer!r}")
        return answer
    if on_failure not in ("retry", "skip"):
        raise ValueError(f"on_failure must be retry, skip or ask, got {on_failure!r}")
    return on_failure


@functools.lru_cache(maxsize=1)
def _tip_table():
    """(phi, y/L) of the end-loaded elastica over load numbers up to 30 (tip slope about 80 degrees)."""
    import mechanics
    import numpy as np

    phi, y_over_l, _ = mechanics.tip_state_for_alpha(np.linspace(0.0, 30.0, 6001))
    return phi, y_over_l


def slope_mismatch(phi_rad: float, deflection_mm: float, free_length_mm: float, *, rel_tol: float = 0.03,
                   deflection_tol_mm: float = 0.15) -> str:
    """Why the photo's tip slope cannot belong to the vise's deflection, or ``""`` when it can.

    For a uniform cantilever under a vertical tip load (the rig's load case) the elastica ties the tip
    slope to the tip deflection alone, whatever the material and the force: phi = g(delta / L)
    (:func:`mechanics.tip_state_for_alpha`).  So the slope measured on the photo can be checked against the
    deflection the vise measured, independently of both.  Allowed: the deflection within
    ``deflection_tol_mm`` (contact detection, backlash) and the slope within ``rel_tol``.  A real miss
    (a wrong edge, a mis-fitted tip) is tens of percent; good measurements agree to a few tenths of one.

    >>> slope_mismatch(0.0851, 5.06, 90.0)
    ''
    >>> slope_mismatch(-0.034, 5.06, 90.0)
    'photo slope -0.0340 rad disagrees with the 0.0844 rad that the elastica gives for the vise deflection 5.06 mm over 90 mm (allowed ... rad): the photo measurement is suspect'
    """
    import numpy as np

    phi_t, y_t = _tip_table()
    lo_y = max(deflection_mm - deflection_tol_mm, 0.0) / free_length_mm
    hi_y = (deflection_mm + deflection_tol_mm) / free_length_mm
    if hi_y > y_t[-1]:
        return ""  # beyond the table (a deflection the rig cannot reach): nothing to compare with
    lo = float(np.interp(lo_y, y_t, phi_t)) * (1 - rel_tol)
    hi = float(np.interp(hi_y, y_t, phi_t)) * (1 + rel_tol)
    if lo <= phi_rad <= hi:
        return ""
    expected = float(np.interp(deflection_mm / free_length_mm, y_t, phi_t))
    return (f"photo slope {phi_rad:.4f} rad disagrees with the {expected:.4f} rad that the elastica gives for "
            f"the vise deflection {deflection_mm:.2f} mm over {free_length_mm:g} mm (allowed {lo:.4f} to "
            f"{hi:.4f} rad): the photo measurement is suspect")


def _record_notes(sample: PlannedSample, record) -> dict:
    """What the record says beyond the stored columns: its events and loop figures, and the plan's notes."""
    notes: dict = {}
    if sample.notes:
        notes["plan_notes"] = sample.notes
    events = getattr(record, "events", None)
    if events:
        notes["events"] = [[float(t), str(msg)] for t, msg in events]
    for key in ("settle_time_s", "loop_rate_hz", "position_mm", "software_version"):
        value = getattr(record, key, None)
        if value is not None:
            notes[key] = value
    return notes


def failed_entry(sample: PlannedSample, attempt: int, reason: str, *, started_at: str,
                 clamp_length_mm: float) -> TestEntry:
    """An attempt that reached the tube but ended in an exception before the rig produced a record.

    Its free length is the planned tube's length less the clamp's (``vise.clamp_length_mm``): the tube was
    in the rig, and a stored test without a free length is one that never reached the tube
    (:func:`reached_tube`).
    """
    return TestEntry(sample_id=sample.sample_id, attempt=attempt, status="failed", reason=reason,
                     diameter_mm=sample.diameter_mm, thickness_mm=sample.thickness_mm,
                     length_mm=sample.length_mm, free_length_mm=float(sample.length_mm - clamp_length_mm),
                     started_at=started_at, finished_at=recordkit.utc_now())


@dataclass(frozen=True)
class PhotoMeasurer:
    """How photos from the rig's camera are measured: its calibration and empty-rig photo, loaded once.

    Attributes
    ----------
    calibration : vision.calibration.Calibration or None
        ``[camera] calibration`` (takes precedence over a photo's ``mm_per_px``).
    background : (H, W) or (H, W, 3) array or None
        ``[camera] background``: the same view without a tube.
    """

    calibration: Any = None
    background: Any = None

    @classmethod
    def from_config(cls, camera, *, source: str = "<config>") -> "PhotoMeasurer":
        """Load the files a ``[camera]`` table (``rig.camera.CameraConfig`` or None) names.

        Raises
        ------
        confkit.ConfigError
            A calibration or background file that is missing or unreadable, naming the config file and key.
        """
        import vision
        from confkit import ConfigError
        from vision.calibration import load_calibration

        if camera is None:
            return cls()
        loaded = {}
        def background(path):
            return vision.read_image(path, max_megapixels=camera.max_megapixels)

        for key, load in (("calibration", load_calibration), ("background", background)):
            path = getattr(camera, key)
            if path is None:
                continue
            try:
                loaded[key] = load(path)
            except (vision.VisionError, OSError, ValueError) as exc:
                raise ConfigError(f"{source}: key 'camera.{key}': {exc}", path=source, key=f"camera.{key}") from None
        return cls(**loaded)

    def measure(self, photo, *, diameter_mm: float | None = None):
        """Measure one :class:`rig.camera.Photo` (``diameter_mm``: the tube's, picks it among tube-like bands).

        Raises
        ------
        vision.VisionError
            The photo cannot be measured (the message says why).
        """
        import vision

        return vision.measure_photo(photo.image, mm_per_px=photo.mm_per_px, calibration=self.calibration,
                                    background=self.background, diameter_mm=diameter_mm)

    def mismatch(self, photo) -> str:
        """Why this camera's photos cannot be measured against the empty-rig photo at all, or ``""``."""
        if self.background is None or self.background.shape[:2] == photo.image.shape[:2]:
            return ""
        h, w = photo.image.shape[:2]
        bh, bw = self.background.shape[:2]
        return (f"camera.background is {bw} x {bh} px but the camera's photos are {w} x {h} px: take the empty-rig "
                "photo with this camera, as it is set up now")


def open_campaign(out: str | Path, plan: list[PlannedSample], *, simulated: bool, operator: str = "",
                  printer: str = "") -> CampaignWriter:
    """Create the campaign at ``out`` or reopen it to resume; refuses a plan that contradicts what is stored."""
    out = Path(out)
    materials = sorted({s.material for s in plan})
    if len(materials) != 1:
        raise dataset.CampaignError(f"a campaign is one material; the plan has {', '.join(materials)}")
    ids = [s.sample_id for s in plan]
    folder = dataset.tests_dir(out)
    # a campaign whose campaign.json is lost is still one: the writer restores it from the index's copy
    if not (folder / "campaign.json").exists() and not (folder.is_dir() and out.is_file()
                                                         and dataset.store.index_metadata(out) is not None):
        return CampaignWriter.create(out, material=materials[0], operator=operator, printer=printer,
                                     simulated=simulated, plan=ids, extra={"skipped": {}})
    writer = CampaignWriter.open(out)
    try:
        meta = writer.meta
        if meta["material"] != materials[0]:
            raise dataset.CampaignError(f"{out} is a campaign of {meta['material']!r}, the plan is of "
                                        f"{materials[0]!r}; choose another --out")
        by_id = {s.sample_id: s for s in plan}
        for e in writer.entries():
            s = by_id.get(e.sample_id)
            if s is not None and (abs(s.diameter_mm - e.diameter_mm) > 1e-9 or abs(s.thickness_mm - e.thickness_mm) > 1e-9):
                raise dataset.CampaignError(
                    f"{out}: sample {e.sample_id} was tested as D {e.diameter_mm:g} mm, t {e.thickness_mm:g} mm "
                    f"but the plan now says D {s.diameter_mm:g} mm, t {s.thickness_mm:g} mm; give the changed "
                    "tube a new sample id")
        new = [i for i in ids if i not in meta.get("plan", [])]
        if new:
            writer.update_meta(plan=list(meta.get("plan", [])) + new)
        return writer
    except BaseException:
        writer.close()
        raise


def run_campaign(plan: list[PlannedSample], *, rig_config, out: str | Path, on_failure: OnFailure = "ask",
                 max_attempts: int = 3, operator: str = "", printer: str = "",
                 stop: threading.Event | None = None, reporter: CampaignReporter | None = None,
                 ask: Callable[[PlannedSample, TestEntry], Decision] | None = None,
                 insert: Callable[[PlannedSample], None] | None = None, slope_check: bool = True,
                 clock=None) -> CampaignSummary:
    """Run (or resume) the campaign of ``plan`` on the rig of ``rig_config``, storing into ``out``.

    Parameters
    ----------
    plan : list of PlannedSample
    rig_config : rig.config.RigConfig
    out : path of the campaign file (``.h5``)
    on_failure : "retry", "skip" or "ask"
        After a failed or aborted test: try the sample again (up to ``max_attempts`` tests), move on, or
        call ``ask(sample, entry)`` for the operator's decision ("retry", "skip" or "stop").
    stop : threading.Event, optional
        Set it (Ctrl-C) to abort the test in flight (the rig retracts) and end the run; resume later.
    reporter : CampaignReporter, optional
        Progress display.
    insert : callable, optional
        Called before each test on a real rig to have the operator insert the tube; on the simulator the
        tube is loaded automatically.  It (and ``ask``) raises :class:`OperatorAbort` when the operator's
        prompt gets no answer: the campaign stops, ``aborted_by_operator``, and the attempt is not stored.
    slope_check : bool
        Fail (and so retry or skip) a test whose photo slope disagrees with the vise deflection
        (:func:`slope_mismatch`), instead of storing a wrong measurement as ok.

    A test aborted by a set-up fault (:data:`SETUP_FAULTS`), or photos that cannot match the configured
    empty-rig photo, stop the campaign after that test is stored: ``stopped`` with the reason in
    ``stop_reason``.  An attempt that fails before it reaches the tube (an error loading or inserting it)
    stops the campaign too, with nothing stored for it (the module docstring says why).

    Raises
    ------
    confkit.ConfigError
        The camera's calibration or background file is missing or unreadable (before anything is created
        or moved).
    dataset.CampaignError
        A planned tube the rig cannot hold (no longer than the vise grips), or a plan that contradicts the
        stored campaign (before anything is created or moved).
    """
    import mechanics
    from rig.procedure import run_bend_test
    from rig.launch import open_rig

    if on_failure == "ask" and ask is None:
        raise ValueError("on_failure='ask' needs an ask callback (or choose retry or skip)")
    clamp_mm = rig_config.vise.clamp_length_mm
    short = [s.sample_id for s in plan if s.length_mm <= clamp_mm]
    if short:  # no free length: nothing to bend, and the procedure's geometry would divide by zero
        raise dataset.CampaignError(
            f"{', '.join(short[:5])}{' and more' if len(short) > 5 else ''}: a tube must be longer than the "
            f"{clamp_mm:g} mm the vise grips (vise.clamp_length_mm in {rig_config.source}); fix the plan")
    measurer = PhotoMeasurer.from_config(rig_config.camera, source=rig_config.source)
    stop = stop or threading.Event()
    t0 = time.monotonic()
    n_run = 0
    stopped = False
    stop_reason = ""
    by_operator = False
    with open_campaign(out, plan, simulated=rig_config.sim is not None, operator=operator,
                       printer=printer) as writer:
        skipped = dict(writer.meta.get("skipped", {}))
        todo = pending_samples(plan, writer.entries(), skipped=skipped, max_attempts=max_attempts)
        if reporter:
            reporter.started(total=len(plan), done=len(plan) - len(todo))
        with open_rig(rig_config, clock=clock) as session:
            for sample in todo:
                if stop.is_set():
                    stopped = True
                    break
                while True:
                    attempt = writer.next_attempt(sample.sample_id)
                    if reporter:
                        reporter.sample_started(sample, attempt)
                    try:
                        entry, fault = _one_test(session, sample, attempt, stop=stop, reporter=reporter,
                                                 insert=insert, run_bend_test=run_bend_test, mechanics=mechanics,
                                                 measurer=measurer, slope_check=slope_check)
                    except _NotStarted as exc:
                        stopped, by_operator = True, exc.by_operator
                        stop_reason = (f"{'aborted by the operator' if by_operator else 'stopped'} at "
                                       f"{sample.sample_id}.{attempt}, before it reached the tube: {exc}. Nothing "
                                       f"was stored for it and {sample.sample_id} is still to do: run the same "
                                       "command again to resume")
                        log.info("%s", stop_reason)  # the caller reports it (the summary's stop_reason)
                        break
                    writer.add_test(entry)
                    n_run += 1
                    if entry.interrupted or stop.is_set() or fault:
                        stopped = True
                        if fault:
                            stop_reason = (f"stopped at {entry.test_id}: {fault}; every later test would fail the "
                                           "same way, so fix the set-up and run the campaign again to resume")
                            log.error("%s", stop_reason)
                        if reporter:
                            reporter.sample_finished(entry, done=False)
                        break
                    failures = sample_state(writer.entries(), skipped)[sample.sample_id]["failures"]
                    try:
                        decision = decide(entry, failures=failures, on_failure=on_failure,
                                          max_attempts=max_attempts, ask=(lambda e, s=sample: ask(s, e)) if ask else None)
                    except OperatorAbort as exc:  # the test is stored; what to do next was not answered
                        decision, by_operator = "stop", True
                        stop_reason = (f"aborted by the operator after {entry.test_id}: {exc}. The test is stored; "
                                       "run the same command again to resume")
                        log.info("%s", stop_reason)
                    if decision == "skip":
                        skipped[sample.sample_id] = entry.reason
                        writer.update_meta(skipped=skipped)
                    if reporter:
                        reporter.sample_finished(entry, done=decision in ("done", "skip"))
                    if decision == "stop":
                        stopped = True
                    if decision != "retry":
                        break
                if stopped:
                    break
        remaining = pending_samples(plan, writer.entries(), skipped=skipped, max_attempts=max_attempts)
        state = sample_state(writer.entries(), skipped)
    ids = {s.sample_id for s in plan}
    return CampaignSummary(
        path=str(out), n_planned=len(plan), n_ok=sum(1 for k, s in state.items() if k in ids and s["ok"]),
        n_skipped=sum(1 for k, s in state.items() if k in ids and not s["ok"] and k not in
                      {p.sample_id for p in remaining}),
        n_pending=len(remaining), n_tests_run=n_run, stopped=stopped, wall_s=time.monotonic() - t0,
        stop_reason=stop_reason, aborted_by_operator=by_operator)


def _one_test(session, sample: PlannedSample, attempt: int, *, stop, reporter, insert, run_bend_test,
              mechanics, measurer: PhotoMeasurer, slope_check: bool = True) -> tuple[TestEntry, str]:
    """One attempt, stored by the caller: (its entry, the set-up fault that must stop the campaign or "").

    Raises
    ------
    _NotStarted
        The attempt ended before it reached the tube (nothing to store).
    """
    import vision

    started = recordkit.utc_now()
    try:
        tube = mechanics.Tube.uniform(sample.diameter_mm, sample.thickness_mm, sample.length_mm)
        if session.specimen_loader is not None:  # the simulator loads it
            session.specimen_loader.load_specimen(tube, sample_id=sample.sample_id)
        elif insert is not None:
            insert(sample)
    # EOFError and KeyboardInterrupt: an ``insert`` that reads stdin itself, without OperatorAbort
    except (OperatorAbort, EOFError, KeyboardInterrupt) as exc:
        raise _NotStarted(str(exc) or "the operator prompt got no answer", by_operator=True) from None
    except Exception as exc:  # the rig has not touched the tube: a set-up problem, not a failure of the sample
        log.exception("test %s.%d could not start", sample.sample_id, attempt)
        raise _NotStarted(f"{type(exc).__name__}: {exc}", by_operator=False) from None
    if stop.is_set():  # Ctrl-C while the operator was at the prompt: the test was never started
        raise _NotStarted("stopped by the operator (Ctrl-C) before the test started", by_operator=True)
    try:
        record = run_bend_test(session, tube, progress=reporter.phase if reporter else None,
                               capture=_capture, stop=stop)
    except Exception as exc:  # the procedure records its own aborts; this is one it could not: stored, counted
        log.exception("test %s.%d failed", sample.sample_id, attempt)
        return failed_entry(sample, attempt, f"{type(exc).__name__}: {exc}", started_at=started,
                            clamp_length_mm=session.config.vise.clamp_length_mm), ""
    truth = session.truth()
    interrupted = stop.is_set() and record.status != "ok"
    fault = record.reason if getattr(record, "abort_kind", None) in SETUP_FAULTS else ""
    measurement, failure = None, ""
    if record.status == "ok":
        if record.photo is None:
            failure = "no photo was taken: the rig config has no [camera] section or the camera failed"
        elif measurer.mismatch(record.photo):  # every photo of this camera would fail: a set-up fault too
            failure = fault = measurer.mismatch(record.photo)
        else:
            try:
                measurement = measurer.measure(record.photo, diameter_mm=sample.diameter_mm)
            except vision.VisionError as exc:
                failure = f"vision: {exc}"
            if measurement is not None and slope_check and record.deflection_mm is not None:
                failure = slope_mismatch(float(measurement.phi_rad), float(record.deflection_mm),
                                         float(_get(record.specimen, "free_length_mm")))
    entry = entry_from_record(sample, attempt, record, measurement=measurement, failure=failure,
                              interrupted=interrupted, truth=truth)
    return entry, fault


def _capture(session):
    """The bend test's capture hook: one photo during the hold, or None without a camera."""
    return session.camera.capture() if session.camera is not None else None
