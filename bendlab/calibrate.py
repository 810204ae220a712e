"""The calibration of a material in one resumable call: plan, campaign, check, model, comparison, report.

Everything goes into one folder ``out``::

    plan.csv          the plan (made from the options, or the one given)
    campaign.h5       the campaign (and its test folder, campaign.tests/)
    model.json        the thickness model (``method="auto"``: cross-validation picks)
    comparison.json   every method's cross-validated figures (and comparison.csv, the same table)
    report/report.html
    calibration.json  what was done: each stage's inputs, outputs and times, the versions, the summary

Run it again after a stop (Ctrl-C, a crash, a device that stopped answering) and it goes on where it was.
A stage is skipped when its output exists and was made from the inputs it would be made from now; the
inputs are hashed (sha256): the plan's for the campaign, the campaign file's for the check, the model and
the comparison, those three files' for the report.  The campaign stage resumes the campaign file
(:func:`bendlab.campaign.run_campaign`): a stop loses at most the test in flight.

The stages are methods of :class:`Calibration`, so that the demo runs the same code for its own stages;
:func:`calibrate` runs them all.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import recordkit

log = logging.getLogger(__name__)

#: The stages, in order.
STAGES = ("plan", "campaign", "check", "model", "comparison", "report")
RECORD_NAME = "calibration.json"
RECORD_VERSION = 1
#: The packages whose versions calibration.json records (the ones the numbers depend on).
VERSIONED = ("numpy", "scipy", "pandas", "h5py", "scikit-learn", "scikit-image", "pymodbus")


class CalibrationError(ValueError):
    """Bad input for a calibration (a plan that contradicts the folder's, a folder that cannot be one);
    nothing was changed.  The message says why and what to do."""


class StageFailed(Exception):
    """A stage ran and could not do its job (the check found problems, training failed): the calibration
    ends there; its record says why."""

    def __init__(self, stage: str, reason: str):
        super().__init__(f"{stage}: {reason}")
        self.stage, self.reason = stage, reason


class CalibrationStopped(Exception):
    """The campaign stopped before every sample was done (Ctrl-C, a set-up fault, an unanswered prompt):
    run the same calibration again to resume."""


@dataclass(frozen=True)
class Trained:
    """The model stage's result: the model, and the cross-validation behind it (empty when the stage was
    skipped: the comparison stage then computes the figures again if it has to)."""

    model: object
    results: tuple = ()


def sha256_file(path) -> str:
    """sha256 (hex) of a file's bytes, read in blocks (the same hash a model file's provenance holds)."""
    from dataset.integrity import file_sha256  # the dataset layer's, without importing the models and pandas

    return file_sha256(path)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def versions() -> dict:
    """The software this calibration ran with: bendlab, Python, and the packages of :data:`VERSIONED`."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"bendlab": recordkit.software_version(), "python": platform.python_version()}
    for name in VERSIONED:
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


def _write_json_atomic(path: Path, doc: dict) -> None:
    from dataset.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(recordkit.json_safe(doc), indent=1, allow_nan=False) + "\n")


def _plan_difference(old, new) -> str:
    """How two plans differ, in words (the first few samples), or ``""`` when they are the same."""
    def spec(s):
        return f"D {s.diameter_mm:g} t {s.thickness_mm:g} L {s.length_mm:g} mm ({s.material})"

    a, b = {s.sample_id: s for s in old}, {s.sample_id: s for s in new}
    notes = []
    for sid in [s.sample_id for s in old] + [s.sample_id for s in new if s.sample_id not in a]:
        x, y = a.get(sid), b.get(sid)
        if x is None:
            notes.append(f"{sid} is new ({spec(y)})")
        elif y is None:
            notes.append(f"{sid} ({spec(x)}) is left out")
        elif (x.material, x.diameter_mm, x.thickness_mm, x.length_mm) != (y.material, y.diameter_mm,
                                                                            y.thickness_mm, y.length_mm):
            notes.append(f"{sid} is {spec(x)} there, {spec(y)} here")
    if not notes and [s.sample_id for s in old] != [s.sample_id for s in new]:
        notes.append("the samples are in another order")
    if not notes and [s.notes for s in old] != [s.notes for s in new]:
        notes.append("the notes differ")
    more = f" and {len(notes) - 3} more" if len(notes) > 3 else ""
    return "; ".join(notes[:3]) + more


class Calibration:
    """The calibration of ``material`` into the folder ``out``, stage by stage (see the module docstring).

    Each stage method runs its stage or skips it (its output is there and was made from the same inputs),
    records what it did in ``calibration.json`` (written after every stage, atomically) and reports it
    through ``progress(text)``.  Use as a context manager: it holds a lock on the folder, so that two
    calibrations never write one folder at once.

    Parameters
    ----------
    material : str
        The material label (the plan's and the campaign's).
    out : path
        The calibration folder (created).
    rig_config : rig.config.RigConfig
        The rig the campaign runs on.
    seed : int
        Seeds the plan's random tubes and every random choice of the training and the comparison.
    progress : callable(str), optional
        Told what each stage does, one line at a time (and each method as its cross-validation starts).
    """

    def __init__(self, material: str, *, out, rig_config, seed: int = 1,
                 progress: Callable[[str], None] | None = None):
        self.material = material
        self.out = Path(out)
        self.rig_config = rig_config
        self.seed = int(seed)
        self._say = progress or (lambda text: None)
        self._lock_fd: int | None = None
        self.plan_path = self.out / "plan.csv"
        self.campaign_path = self.out / "campaign.h5"
        self.model_path = self.out / "model.json"
        self.comparison_path = self.out / "comparison.json"
        self.comparison_csv = self.out / "comparison.csv"
        self.report_dir = self.out / "report"
        self.record_path = self.out / RECORD_NAME
        self.this_run: dict[str, str] = {}
        self._t0 = time.monotonic()
        self._started_at = recordkit.utc_now()
        self._trained: Trained | None = None
        self._campaign_summary = None

    # -- the folder, the lock and the record --------------------------------------------------------------

    def __enter__(self) -> "Calibration":
        if self.out.exists() and not self.out.is_dir():
            raise CalibrationError(f"--out {self.out} is a file; give the calibration folder (for example "
                                   f"materials/{self.material}/)")
        self.out.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.out / ".calibration.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise CalibrationError(f"{self.out}: another calibration is running in this folder; wait for it "
                                   "to finish or stop it first") from None
        self._lock_fd = fd
        try:
            self.record = self._read_record()
        except BaseException:
            self.__exit__()
            raise
        self.record.update(status="running", error="")
        return self

    def __exit__(self, *exc) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def _read_record(self) -> dict:
        try:
            record = json.loads(self.record_path.read_text())
        except FileNotFoundError:
            record = {}
        except (OSError, ValueError) as exc:  # damaged: every stage is checked against its files anyway
            log.warning("%s cannot be read (%s); starting a new record", self.record_path, exc)
            record = {}
        if not isinstance(record, dict) or not isinstance(record.get("stages"), dict):
            record = {}
        if record.get("material", self.material) != self.material:
            raise CalibrationError(f"{self.out} holds the calibration of {record['material']!r}, not "
                                   f"{self.material!r}; choose another --out")
        return {"record_version": RECORD_VERSION, "material": self.material, "stages": {}, **record}

    def _stage_record(self, stage: str) -> dict:
        rec = self.record["stages"].get(stage)
        return rec if isinstance(rec, dict) else {}

    def _done(self, stage: str, inputs: dict, outputs_ok: bool) -> bool:
        """Whether ``stage`` may be skipped: recorded done from these inputs, and its outputs are there."""
        rec = self._stage_record(stage)
        return rec.get("status") == "done" and rec.get("inputs") == inputs and outputs_ok

    def _skip(self, stage: str, why: str) -> None:
        self.this_run[stage] = "skipped"
        self._say(f"{stage}: skipped ({why})")
        log.info("calibration %s: %s skipped (%s)", self.out, stage, why)
        self.save()

    def _finish(self, stage: str, *, status: str, inputs: dict, outputs: dict, t0: float, detail: str = "",
                **extra) -> None:
        self.this_run[stage] = "ran" if status == "done" else status
        self.record["stages"][stage] = {"status": status, "inputs": inputs, "outputs": outputs,
                                        "finished_at": recordkit.utc_now(), "wall_s": time.monotonic() - t0,
                                        "detail": detail, **extra}
        self._say(f"{stage}: {status}{' (' + detail + ')' if detail else ''}")
        self.save()

    def save(self, *, status: str | None = None, error: str = "") -> dict:
        """Write ``calibration.json`` (what every stage did, this run, the versions, the summary); returns it."""
        rig = self.rig_config
        self.record.update({
            "material": self.material, "out": str(self.out), "seed": self.seed,
            "rig": {"source": rig.source, "name": rig.name, "simulated": rig.simulated,
                    "config_sha256": _config_hash(rig)},
            "versions": versions(), "updated_at": recordkit.utc_now(),
            "last_run": {"started_at": self._started_at, "wall_s": time.monotonic() - self._t0,
                         "stages": {s: self.this_run.get(s, "not reached") for s in STAGES}},
            "summary": self.summary(),
        })
        if status is not None:
            self.record["status"] = status
            self.record["error"] = error
        _write_json_atomic(self.record_path, self.record)
        return self.record

    def summary(self) -> dict:
        """The numbers a reader wants first: tubes tested, the model picked and its figures, where the report is."""
        stages = self.record.get("stages", {})
        camp = stages.get("campaign", {}).get("outputs", {})
        model = stages.get("model", {}).get("outputs", {})
        out = {"n_planned": camp.get("n_planned"), "n_ok": camp.get("n_ok"),
               "n_left_failed": camp.get("n_left_failed"), "n_tests": camp.get("n_tests"),
               "model_method": model.get("method"), "loo_achieved_rms_pct": model.get("loo_achieved_rms_pct"),
               "loo_metric_rms_pct": model.get("loo_metric_rms_pct"), "t_rms_mm": model.get("t_rms_mm"),
               "modulus_mpa": model.get("modulus_mpa")}
        if stages.get("report", {}).get("status") == "done":
            out["report"] = str(self.report_dir / "report.html")
        return out

    # -- the stages ----------------------------------------------------------------------------------------

    def plan(self, plan_path=None, *, grid: tuple[int, int] = (5, 5), n_random: int = 20) -> list:
        """The plan: ``plan_path`` as given, or made from the options (:func:`dataset.make_plan`), written
        to ``plan.csv``.  A plan that differs from the folder's ``plan.csv`` is refused.

        Raises
        ------
        CalibrationError
            The given plan cannot be read, is of another material, or differs from the folder's plan.
        """
        import dataset
        from dataset.plan import PlanOptionError, plan_to_csv

        t0 = time.monotonic()
        if plan_path is not None:
            plan_path = Path(plan_path)
            try:
                plan = dataset.read_plan_csv(plan_path)
            except dataset.CsvError as exc:
                raise CalibrationError(str(exc)) from None
            other = sorted({s.material for s in plan} - {self.material})
            if other:
                raise CalibrationError(f"{plan_path} plans tubes of {', '.join(map(repr, other))}; this is the "
                                       f"calibration of {self.material!r}")
            if not plan:
                raise CalibrationError(f"{plan_path} plans no tubes")
            source = {"plan_file": str(plan_path)}
        else:
            try:
                plan = dataset.make_plan(material=self.material, seed=self.seed, grid=tuple(grid),
                                         n_random=n_random)
            except PlanOptionError as exc:
                raise CalibrationError(f"{exc.option} {exc.value!r}: {exc.rule}") from None
            except ValueError as exc:
                raise CalibrationError(str(exc)) from None
            source = {"seed": self.seed, "grid": list(grid), "n_random": int(n_random)}
        text = plan_to_csv(plan)
        digest = sha256_text(text)
        if self.plan_path.exists():
            try:
                there = dataset.read_plan_csv(self.plan_path)
            except dataset.CsvError as exc:
                raise CalibrationError(f"the folder's plan cannot be read: {exc}; fix it, or move it away to "
                                       "start this calibration afresh") from None
            difference = _plan_difference(there, plan)
            if difference:
                was = self._stage_record("plan").get("inputs", {})
                if plan_path is not None:
                    given = f"the given plan {plan_path}"
                    hint = (f"run with the plan of the folder (--plan {self.plan_path}), or choose another --out "
                            "for the new plan")
                else:
                    given = f"the plan of --seed {self.seed} --grid {grid[0]}x{grid[1]} --random {n_random}"
                    if "plan_file" in was:
                        hint = f"this folder's plan came from {was['plan_file']}: pass --plan {self.plan_path}"
                    elif was:
                        hint = (f"this folder's plan was made with --seed {was.get('seed')} --grid "
                                f"{'x'.join(map(str, was.get('grid', ['?', '?'])))} --random {was.get('n_random')}: "
                                f"run with those, or pass --plan {self.plan_path}")
                    else:
                        hint = f"pass --plan {self.plan_path} to run the folder's plan as it is"
                    hint += ", or choose another --out"
                raise CalibrationError(f"{given} differs from {self.plan_path}, the plan this folder's "
                                       f"calibration runs: {difference}. A calibration is one plan: {hint}")
            self._skip("plan", f"{self.plan_path} is this plan, {len(plan)} tubes, sha256 {digest[:12]}")
        else:
            from dataset.atomic import write_text_atomic

            write_text_atomic(self.plan_path, text)
            self._finish("plan", status="done", inputs=source, outputs={"plan_sha256": digest, "n_tubes": len(plan)},
                         t0=t0, detail=f"{len(plan)} tubes -> {self.plan_path}")
        rec = self.record["stages"].setdefault("plan", {})
        rec.update(status="done", outputs={"plan_sha256": digest, "n_tubes": len(plan)})
        rec.setdefault("inputs", source)
        self.plan_sha256 = digest
        return plan

    def campaign(self, plan, *, on_failure: str = "retry", max_attempts: int = 3, operator: str = "",
                 printer: str = "", stop=None, reporter=None, ask=None, insert=None, slope_check: bool = True):
        """Run (or resume) the campaign of ``plan`` into ``campaign.h5``; skipped when it was completed from
        this plan and the campaign file is unchanged since.

        ``reporter`` is closed (its ``close()``, when it has one) when the campaign ends.  Returns the
        runner's summary (None when skipped).

        Raises
        ------
        CalibrationStopped
            The campaign stopped with samples still to do.
        dataset.CampaignError, confkit.ConfigError, rig.session.RigConnectError
            As :func:`bendlab.campaign.run_campaign`.
        """
        import dataset
        from bendlab.campaign import run_campaign

        t0 = time.monotonic()
        inputs = {"plan_sha256": self.plan_sha256}
        rec = self._stage_record("campaign")
        if self._done("campaign", inputs, self.campaign_path.is_file()) \
                and rec.get("outputs", {}).get("campaign_sha256") == sha256_file(self.campaign_path):
            out = rec["outputs"]
            self._skip("campaign", f"{self.campaign_path} is complete and unchanged: {out.get('n_ok')} of "
                                   f"{out.get('n_planned')} ok, {out.get('n_tests')} tests")
            self.campaign_sha256 = out["campaign_sha256"]
            return None
        if self.campaign_path.exists():
            self._say(f"campaign: resuming {self.campaign_path}")
        try:
            summary = run_campaign(plan, rig_config=self.rig_config, out=self.campaign_path, on_failure=on_failure,
                                   max_attempts=max_attempts, operator=operator, printer=printer, stop=stop,
                                   reporter=reporter, ask=ask, insert=insert, slope_check=slope_check)
        finally:
            if reporter is not None and hasattr(reporter, "close"):
                reporter.close()
        self._campaign_summary = summary
        n_tests = len(dataset.list_tests(self.campaign_path))
        outputs = {"campaign_sha256": sha256_file(self.campaign_path), "n_planned": summary.n_planned,
                   "n_ok": summary.n_ok, "n_left_failed": summary.n_skipped, "n_pending": summary.n_pending,
                   "n_tests": n_tests}
        run = {"n_tests_run": summary.n_tests_run, "on_failure": on_failure, "stop_reason": summary.stop_reason}
        if summary.n_pending:  # (a stop after the last sample leaves nothing to resume: done)
            self._finish("campaign", status="stopped", inputs=inputs, outputs=outputs, t0=t0, run=run,
                         detail=f"{summary.n_ok} of {summary.n_planned} ok, {summary.n_pending} to do")
            raise CalibrationStopped(summary.stop_reason or
                                     f"the campaign stopped with {summary.n_pending} of {summary.n_planned} "
                                     "samples to do")
        left = f", {summary.n_skipped} left failed" if summary.n_skipped else ""
        self._finish("campaign", status="done", inputs=inputs, outputs=outputs, t0=t0, run=run,
                     detail=f"{summary.n_ok} of {summary.n_planned} ok{left}, {summary.n_tests_run} tests run "
                            f"in {summary.wall_s:.0f} s")
        self.campaign_sha256 = outputs["campaign_sha256"]
        return summary

    def check(self) -> None:
        """``dataset check`` of the campaign file; skipped when it passed for this very file.

        Raises
        ------
        StageFailed
            The check found problems (they are in the record).
        """
        import dataset

        t0 = time.monotonic()
        inputs = {"campaign_sha256": self._campaign_hash()}
        if self._done("check", inputs, True):
            self._skip("check", "passed for this campaign file")
            return
        report = dataset.check(self.campaign_path)
        outputs = {"ok": report.ok, "n_tests": report.n_tests, "n_ok": report.n_ok, "problems": list(report.problems),
                   "warnings": list(report.warnings)}
        if not report.ok:
            self._finish("check", status="failed", inputs=inputs, outputs=outputs, t0=t0,
                         detail=f"{len(report.problems)} problems")
            raise StageFailed("check", "; ".join(report.problems[:5]) + f". Run `bendlab dataset check --repair "
                              f"{self.campaign_path}`, then this command again")
        for w in report.warnings:
            self._say(f"check: warning: {w}")
        self._finish("check", status="done", inputs=inputs, outputs=outputs, t0=t0,
                     detail=f"{report.n_tests} tests, {report.n_ok} samples ok")

    def model(self) -> Trained:
        """Train the thickness model (``method="auto"``) on the campaign into ``model.json``; skipped when
        ``model.json`` was trained on this campaign file (its provenance's sha256) with this seed.

        Raises
        ------
        StageFailed
            Training failed (too few good tubes, no method with a finite score).
        """
        import design.models

        t0 = time.monotonic()
        digest = self._campaign_hash()
        inputs = {"campaign_sha256": digest, "method": "auto", "seed": self.seed}
        model = self._load_model(digest)
        if model is not None:  # the model file says what it was trained on: no need of the record
            self.record["stages"]["model"] = {**self._stage_record("model"), "status": "done", "inputs": inputs,
                                              "outputs": _model_outputs(model, self.model_path)}
            self._skip("model", f"{self.model_path} was trained on this campaign: {model.method}")
            self._trained = Trained(model)
            return self._trained
        camp = design.models.load_campaign(self.campaign_path)
        methods = list(design.models.METHODS)

        def each(name):
            self._say(f"model: cross-validating {name} ({methods.index(name) + 1}/{len(methods)})"
                      if name in methods else f"model: cross-validating {name}")

        try:
            trained = design.models.train_with_results(camp.frame, camp.metadata, method="auto", seed=self.seed,
                                                       campaign=camp.provenance(), progress=each)
        except ValueError as exc:
            self._finish("model", status="failed", inputs=inputs, outputs={}, t0=t0, detail=str(exc))
            raise StageFailed("model", str(exc)) from None
        model = trained.model
        model.save(self.model_path)
        self._finish("model", status="done", inputs=inputs, outputs=_model_outputs(model, self.model_path), t0=t0,
                     detail=f"{model.method} (auto, by cross-validation) -> {self.model_path}")
        self._trained = Trained(model, tuple(trained.results))
        return self._trained

    def comparison(self) -> list[dict]:
        """Every method's cross-validated figures on the campaign (what ``bendlab models compare`` prints)
        into ``comparison.json`` and ``comparison.csv``; the model stage's figures when it ran just now (the
        same computation), else :func:`design.models.compare`.  Skipped when ``comparison.json`` was made
        from this campaign file with this seed.  Returns the rows (one dict per method)."""
        import design.models

        t0 = time.monotonic()
        digest = self._campaign_hash()
        inputs = {"campaign_sha256": digest, "seed": self.seed}
        doc = self._read_comparison()
        if (doc is not None and doc.get("campaign", {}).get("sha256") == digest and doc.get("seed") == self.seed
                and self.comparison_csv.is_file()):  # the file says what it was made from
            self.record["stages"]["comparison"] = {
                **self._stage_record("comparison"), "status": "done", "inputs": inputs,
                "outputs": {"comparison_sha256": sha256_file(self.comparison_path),
                            "methods": [r.get("method") for r in doc["results"]], "picked": doc.get("picked")}}
            self._skip("comparison", f"{self.comparison_path} was made from this campaign")
            return doc["results"]
        results = list(self._trained.results) if self._trained is not None else []
        if not results:
            camp = design.models.load_campaign(self.campaign_path)
            methods = list(design.models.METHODS)
            results = design.models.compare(camp.frame, camp.metadata, methods=methods, seed=self.seed,
                                            progress=lambda name: self._say(f"comparison: cross-validating {name}"))
        rows = [r.summary() for r in results]
        picked = design.models.pick_best(results).method if results else None
        doc = {"campaign": {"path": str(self.campaign_path), "sha256": digest}, "seed": self.seed,
               "picked": picked, "results": rows, "created_at": recordkit.utc_now(),
               "software_version": recordkit.software_version()}
        _write_json_atomic(self.comparison_path, doc)
        _write_table_csv(self.comparison_csv, results)
        outputs = {"comparison_sha256": sha256_file(self.comparison_path), "methods": [r["method"] for r in rows],
                   "picked": picked}
        self._finish("comparison", status="done", inputs=inputs, outputs=outputs, t0=t0,
                     detail=f"{len(rows)} methods -> {self.comparison_path}")
        return rows

    def report(self, *, tubes=None, title: str | None = None) -> Path:
        """The HTML report (:func:`bendlab.report.write_report`) into ``report/report.html``; skipped when it
        was made from these campaign, model and comparison files (and these ``tubes``)."""
        from bendlab.report import ReportError, write_report

        t0 = time.monotonic()
        inputs = {"campaign_sha256": self._campaign_hash(), "model_sha256": sha256_file(self.model_path),
                  "comparison_sha256": sha256_file(self.comparison_path)}
        if tubes is not None:
            inputs["tubes_sha256"] = sha256_text(json.dumps(recordkit.json_safe(tubes), sort_keys=True, default=str))
        html = self.report_dir / "report.html"
        if self._done("report", inputs, html.is_file()):
            self._skip("report", f"{html} was made from these files")
            return html
        doc = self._read_comparison()
        said = []

        def step(what, done, total):  # one line per part of the report, not one per photo
            if what not in said:
                said.append(what)
                self._say(f"report: {what}")

        try:
            path = Path(write_report(self.campaign_path, self.report_dir, model_path=self.model_path,
                                     comparison=None if doc is None else doc["results"], tubes=tubes,
                                     title=title or f"Calibration of {self.material}", progress=step))
        except ReportError as exc:
            self._finish("report", status="failed", inputs=inputs, outputs={}, t0=t0, detail=str(exc))
            raise StageFailed("report", str(exc)) from None
        self._finish("report", status="done", inputs=inputs, outputs={"report": str(path)}, t0=t0,
                     detail=str(path))
        return path

    # -- helpers ----------------------------------------------------------------------------------------------

    def _campaign_hash(self) -> str:
        digest = getattr(self, "campaign_sha256", None)
        if digest is None:  # a stage run on its own, after the campaign of an earlier run
            if not self.campaign_path.is_file():
                raise CalibrationError(f"{self.campaign_path} does not exist: run the campaign stage first")
            digest = self.campaign_sha256 = sha256_file(self.campaign_path)
        return digest

    def _load_model(self, campaign_sha256: str):
        """``model.json`` when it exists, loads, and was trained on the campaign file of this hash; else None."""
        from design.models import ModelFileError, load_model

        if not self.model_path.is_file():
            return None
        try:
            model = load_model(self.model_path)
        except ModelFileError as exc:
            self._say(f"model: {self.model_path} cannot be used ({exc}); training again")
            return None
        prov = model.provenance or {}
        if (prov.get("campaign", {}).get("sha256") != campaign_sha256 or prov.get("seed") != self.seed
                or (model.cv or {}).get("selected_by") != "auto"):
            return None
        return model

    def _read_comparison(self) -> dict | None:
        try:
            doc = json.loads(self.comparison_path.read_text())
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) and isinstance(doc.get("results"), list) else None


def _model_outputs(model, path: Path) -> dict:
    cv = model.cv or {}
    return {"model_sha256": sha256_file(path), "method": model.method,
            "n_samples": (model.provenance or {}).get("n_samples"),
            **{k: cv.get(k) for k in ("loo_achieved_rms_pct", "loo_metric_rms_pct", "t_rms_mm", "modulus_mpa")}}


def _config_hash(rig_config) -> str:
    import confkit

    return confkit.config_hash(rig_config)


def _write_table_csv(path: Path, results) -> None:
    """The comparison table as CSV (the columns ``bendlab models compare --report`` writes)."""
    import csv
    import io

    from dataset.atomic import write_text_atomic
    from design.models.validation import TABLE_COLUMNS, table_rows

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c[0] for c in TABLE_COLUMNS])
    w.writerows(table_rows(list(results)))
    write_text_atomic(path, buf.getvalue())


def calibrate(material: str, *, rig_config, out, plan=None, seed: int = 1, grid: tuple[int, int] = (5, 5),
              n_random: int = 20, on_failure: str = "retry", max_attempts: int = 3, stop=None, reporter=None,
              progress: Callable[[str], None] | None = None, ask=None, insert=None, operator: str = "",
              printer: str = "", slope_check: bool = True) -> dict:
    """Calibrate ``material`` on the rig of ``rig_config`` into the folder ``out``: every stage of
    :class:`Calibration` in order, each skipped when its output is there and consistent with its inputs.

    Parameters
    ----------
    material : str
    rig_config : rig.config.RigConfig
    out : path
        The calibration folder (see the module docstring for what it holds).
    plan : path, optional
        A plan CSV to run instead of the one made from ``seed``, ``grid`` and ``n_random``.
    seed : int
        The plan's seed, and the training's and the comparison's.
    grid, n_random
        The plan: an ``(n_D, n_t)`` grid and that many seeded random tubes (:func:`dataset.make_plan`).
    on_failure, max_attempts, stop, reporter, ask, insert, operator, printer, slope_check
        The campaign's, as :func:`bendlab.campaign.run_campaign` (``reporter`` is closed when it ends).
    progress : callable(str), optional
        One line per stage event.

    Returns
    -------
    dict
        What ``calibration.json`` holds: ``status`` ("done", "stopped" or "failed"; ``error`` says why),
        ``stages`` (each one's status, inputs, outputs and times), ``last_run`` (what this call did with each
        stage: "ran", "skipped", "stopped", "failed" or "not reached"), ``versions``, ``summary``.

    Raises
    ------
    CalibrationError
        Bad input (a plan that differs from the folder's, another material's folder); nothing changed.
    dataset.CampaignError, confkit.ConfigError, rig.session.RigConnectError
        As :func:`bendlab.campaign.run_campaign` (the record says which stage was reached).
    """
    def stopped(before: str) -> None:
        if stop is not None and stop.is_set():
            raise CalibrationStopped(f"stopped by the operator before the {before} stage")

    with Calibration(material, out=out, rig_config=rig_config, seed=seed, progress=progress) as cal:
        try:
            plan_rows = cal.plan(plan, grid=grid, n_random=n_random)
            cal.campaign(plan_rows, on_failure=on_failure, max_attempts=max_attempts, operator=operator,
                         printer=printer, stop=stop, reporter=reporter, ask=ask, insert=insert,
                         slope_check=slope_check)
            for stage in (cal.check, cal.model, cal.comparison, cal.report):
                stopped(stage.__name__)
                stage()
        except CalibrationError:  # refused before anything was done: the record stays as it was
            raise
        except CalibrationStopped as exc:
            return cal.save(status="stopped", error=str(exc))
        except StageFailed as exc:
            return cal.save(status="failed", error=str(exc))
        except KeyboardInterrupt:
            cal.save(status="stopped", error="stopped at once (a second Ctrl-C)")
            raise
        except BaseException as exc:
            with contextlib.suppress(Exception):
                cal.save(status="failed", error=f"{type(exc).__name__}: {exc}")
            raise
        left = cal.record["summary"].get("n_left_failed") or 0
        return cal.save(status="done", error="" if not left else f"{left} samples left failed")
