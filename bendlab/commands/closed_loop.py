"""CLI: design-tube, verify, demo."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.batching import EXECUTOR, EXECUTOR_CONFIG, finish_batch, run_on, the_one
from bendlab.commands.common import EXIT_FAILED, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("design-tube")(design_tube_cmd)
    app.command("verify")(verify_cmd)
    app.command("demo")(demo_cmd)


def _read_targets_csv(path: Path, *, length: float, method: str) -> list[dict]:
    """Rows of a targets CSV: name, target (a curve JSON, relative to the CSV), diameter_mm[, length_mm, method]."""
    import csv

    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        fail(f"{path}: cannot read the targets CSV ({exc})")
    need = {"name", "target", "diameter_mm"}
    if not rows or not need <= set(rows[0]):
        fail(f"{path}: a targets CSV needs the columns name, target, diameter_mm (and optionally length_mm, "
             f"method); found {', '.join(rows[0]) if rows else 'no rows'}")
    out, seen = [], set()
    for k, row in enumerate(rows, start=2):
        name = (row.get("name") or "").strip()
        if not name or "/" in name or name.startswith(".") or name in seen:
            fail(f"{path}, line {k}: name {name!r} must be a plain folder name, unique in the file")
        seen.add(name)
        try:
            d = float(row["diameter_mm"])
            ln = float(row.get("length_mm") or length)
        except ValueError:
            fail(f"{path}, line {k}: diameter_mm and length_mm must be numbers (mm)")
        m = (row.get("method") or method).strip()
        if m not in ("paper", "load-aware"):
            fail(f"{path}, line {k}: method must be 'paper' or 'load-aware', not {m!r}")
        target = Path(row["target"].strip())
        out.append({"name": name, "target": target if target.is_absolute() else path.parent / target,
                    "diameter_mm": d, "length_mm": ln, "method": m})
    return out


def design_tube_cmd(
    model: Path = typer.Option(..., "--model", help="Thickness model file (bendlab train)."),
    target: Optional[Path] = typer.Option(None, "--target", help="Target curve JSON: points_mm [[x, y], ...] clamp "
                                          "to tip (one tube; with --diameter and --out)."),
    targets: Optional[Path] = typer.Option(None, "--targets", help="A batch: CSV with columns name, target (curve "
                                           "JSON, relative to the CSV), diameter_mm[, length_mm, method]."),
    diameter: Optional[float] = typer.Option(None, "--diameter", help="Outer diameter, mm (one tube)."),
    length: float = typer.Option(100.0, "--length", help="Printed length, mm (the clamp grips the rest)."),
    method: str = typer.Option("load-aware", "--method", help="paper | load-aware"),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder of one tube: design.json, tube.stl, "
                                       "thickness.png."),
    out_dir: Optional[Path] = typer.Option(None, "--out-dir", help="A batch's folder: one such folder per name, "
                                           "and batch.json."),
    grid: int = typer.Option(256, "--grid", help="Hollowing grid resolution (cells along the longest side)."),
    executor: Optional[str] = EXECUTOR,
    executor_config: Optional[Path] = EXECUTOR_CONFIG,
    json_out: bool = typer.Option(False, "--json", help="Print design.json's summary as JSON."),
):
    """Design the wall of a straight tube so it bends into a target curve under the rig's load (or a batch)."""
    from bendlab.batch import Job, Outcome
    from bendlab.closed_loop import load_target, write_tube_files
    from bendlab.jobs import design_tube_part
    from design.models import load_model

    if method not in ("paper", "load-aware"):
        fail(f"--method must be 'paper' or 'load-aware', not {method!r}")
    single = targets is None
    if single:
        if target is None or diameter is None or out is None or out_dir is not None:
            fail("give --target, --diameter and --out for one tube, or --targets CSV and --out-dir for a batch")
        rows = [{"name": str(target), "target": target, "diameter_mm": diameter, "length_mm": length,
                 "method": method, "out": out}]
    else:
        if target is not None or diameter is not None or out is not None or out_dir is None:
            fail("--targets takes --out-dir (not --target, --diameter or --out)")
        rows = _read_targets_csv(targets, length=length, method=method)
        for r in rows:
            r["out"] = out_dir / r["name"]
    try:
        mdl = load_model(model)
    except (ValueError, OSError) as exc:
        fail(str(exc))
    jobs, early = [], []
    for r in rows:
        try:
            pts = load_target(r["target"])
        except ValueError as exc:
            if single:
                fail(str(exc))
            early.append(Outcome(r["name"], "failed", error=str(exc), bad_input=True))
            continue
        jobs.append(Job(r["name"], design_tube_part, (mdl, pts),
                        {"diameter_mm": r["diameter_mm"], "length_mm": r["length_mm"], "method": r["method"],
                         "grid": grid}, context=r))

    def write(job, value):
        doc = write_tube_files(value["design"], mdl, model_ref={"path": str(model)}, out=job.context["out"],
                               mesh=_trimesh(value), hollowing=value["hollowing"])
        return {"out": str(job.context["out"]), "design": value["design"], "doc": doc}

    outcomes = run_on(executor, executor_config, jobs, on_done=write, early=early, quiet=json_out or single)
    if single:
        _say_designed(the_one(outcomes).written, json_out)
        return
    summary = {"out_dir": str(out_dir), "executor": outcomes.executor,
               "jobs": [oc.to_json_dict() | ({"out": oc.written["out"],
                                              "predicted_max_deviation_pct": oc.written["doc"]["predicted_max_deviation_pct"],
                                              "reachable": oc.written["doc"]["reachable"]} if oc.written else {})
                        for oc in outcomes]}
    out_dir.mkdir(parents=True, exist_ok=True)
    from dataset.atomic import write_text_atomic

    write_text_atomic(out_dir / "batch.json", json.dumps(summary, indent=1, default=str))
    if json_out:
        print_json(summary)
    else:
        for oc in outcomes:
            if oc.written:
                des = oc.written["design"]
                typer.echo(f"{oc.name}: wall {des.thickness_mm.min():.2f}-{des.thickness_mm.max():.2f} mm, predicted "
                           f"max deviation {des.predicted_max_deviation_pct:.2f} % ({len(des.shortfalls)} unreachable "
                           f"stretches) -> {oc.written['out']}")
    finish_batch(outcomes, quiet=json_out)


def _trimesh(value):
    import trimesh

    return trimesh.Trimesh(value["vertices"], value["faces"], process=False)


def _say_designed(written: dict, json_out: bool) -> None:
    des, doc, out = written["design"], written["doc"], Path(written["out"])
    if json_out:
        print_json({k: doc[k] for k in ("method", "diameter_mm", "predicted_max_deviation_pct", "reachable",
                                        "shortfalls", "notes")} | {"out": str(out)})
        return
    typer.echo(f"designed ({des.method}): wall {des.thickness_mm.min():.2f}-{des.thickness_mm.max():.2f} mm, "
               f"predicted max deviation {des.predicted_max_deviation_pct:.2f} % of the length")
    for sf in des.shortfalls:
        typer.echo(f"  unreachable: {sf.describe()}")
    for note in des.notes:
        typer.echo(f"  note: {note}")
    typer.echo(f"wrote {out / 'design.json'}, {out / 'tube.stl'}")


def _design_for(photo: Path, designs: Path) -> Path:
    """The design.json a photo belongs to: ``DESIGNS/NAME/design.json`` for the longest NAME its stem starts with."""
    names = sorted((p.parent.name for p in designs.glob("*/design.json")), key=len, reverse=True)
    stem = photo.name.split(".")[0]
    hit = next((n for n in names if stem == n or stem.startswith(n + "-") or stem.startswith(n + "_")), None)
    if hit is None:
        example = names[-1] if names else "taper"
        raise ValueError(f"{photo}: no design in {designs} for it (name each photo after its design's folder, "
                         f"e.g. {example}.png or {example}-2.png)")
    return designs / hit / "design.json"


def _read_design(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the design ({exc}); give the design.json that `bendlab design-tube` "
                         "wrote") from None


def verify_cmd(
    photos: list[Path] = typer.Argument(..., help="Photo(s) of printed parts bent on the rig."),
    design: Optional[Path] = typer.Option(None, "--design", help="design.json from design-tube (for every photo)."),
    designs: Optional[Path] = typer.Option(None, "--designs", help="A design-tube --out-dir: each photo is compared "
                                           "with NAME/design.json, NAME being how its file name starts."),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="Camera calibration (camera calibrate)."),
    mm_per_px: Optional[float] = typer.Option(None, "--mm-per-px", help="Scale, mm per pixel, without calibration."),
    background: Optional[Path] = typer.Option(None, "--background", help="Photo of the empty rig (same view, no "
                                              "part): isolates the part on a cluttered bench."),
    campaign: Optional[Path] = typer.Option(None, "--campaign", help="Store the verifications in this campaign."),
    tolerance: float = typer.Option(1.5, "--tolerance", help="Max deviation allowed, % of the length."),
    clamp: str = typer.Option("left", "--clamp", help="Side of the photo the vise is on."),
    executor: Optional[str] = EXECUTOR,
    executor_config: Optional[Path] = EXECUTOR_CONFIG,
    json_out: bool = typer.Option(False, "--json"),
    report: Optional[Path] = typer.Option(None, "--report", help="Write a Fig. 8-style plot here (PNG; with "
                                          "several photos a folder, one PHOTO-NAME.png each)."),
):
    """Measure photos of printed parts and compare their centerlines with the designed curves."""
    import vision
    from bendlab.batch import Job, Outcome
    from bendlab.jobs import verify_photo

    if (design is None) == (designs is None):
        fail("give --design design.json (for every photo) or --designs DIR (a design-tube --out-dir)")
    if calibration is None and mm_per_px is None:
        fail("give the scale: --calibration cal.json (from camera calibrate) or --mm-per-px S")
    if designs is not None and not any(designs.glob("*/design.json")):
        fail(f"--designs {designs}: no NAME/design.json in it; give the folder `bendlab design-tube --targets "
             "... --out-dir` wrote")
    single = len(photos) == 1
    try:
        cal = None
        if calibration is not None:
            from vision.calibration import load_calibration

            cal = load_calibration(calibration)
        empty = vision.read_image(background) if background is not None else None
    except (ValueError, OSError, vision.VisionError) as exc:
        fail(str(exc))
    jobs, early = [], []
    for photo in photos:
        try:
            dpath = design if design is not None else _design_for(photo, designs)
            doc = _read_design(dpath)
            image = vision.read_image(photo)  # pixels travel, not the path
        except (ValueError, OSError, vision.VisionError) as exc:
            if single:
                fail(str(exc))
            early.append(Outcome(str(photo), "failed", error=str(exc), bad_input=True))
            continue
        jobs.append(Job(str(photo), verify_photo, (image, doc),
                        {"calibration": cal, "mm_per_px": mm_per_px, "clamp": clamp, "background": empty,
                         "tolerance_pct": tolerance}, context={"photo": photo, "design": dpath, "doc": doc}))
    if report is not None and not single:
        report.mkdir(parents=True, exist_ok=True)

    def write(job, value):
        import numpy as np

        from design.verify import plot_verification

        ver, meas = value["verification"], value["measurement"]
        photo, doc = job.context["photo"], job.context["doc"]
        out = ver.to_json_dict() | {"photo": str(photo), "design": str(job.context["design"])}
        if report is not None:
            path = report if single else report / f"{photo.name.split('.')[0]}.png"
            plot_verification(path, designed_mm=np.asarray(doc["target_curve_mm"], dtype=float),
                              measured_mm=meas.centerline_mm, verification=ver, title=str(doc.get("method", "")))
            out["report"] = str(path)
        if campaign is not None:
            from dataset import store_verification

            try:
                store_verification(campaign, out | {"measurement": meas.to_json_dict()})
            except (ValueError, OSError) as exc:
                raise ValueError(f"{campaign}: cannot store the verification ({exc})") from None
        return {"out": out, "verification": ver}

    outcomes = run_on(executor, executor_config, jobs, on_done=write, early=early, quiet=json_out or single)
    if single:
        oc = the_one(outcomes)
        _say_verified(oc.written, tolerance, json_out)
        if not oc.written["verification"].passed:
            raise typer.Exit(EXIT_FAILED)
        return
    done = [oc for oc in outcomes if oc.written]
    passed = sum(oc.written["verification"].passed for oc in done)
    if json_out:
        print_json({"executor": outcomes.executor, "passed": passed, "failed": len(done) - passed,
                    "photos": [oc.written["out"] if oc.written else oc.to_json_dict() for oc in outcomes]})
    else:
        for oc in done:
            _say_verified(oc.written, tolerance, False, name=oc.name)
        typer.echo(f"{passed} of {len(photos)} photos pass")
    finish_batch(outcomes, quiet=json_out)
    if passed < len(done):
        raise typer.Exit(EXIT_FAILED)


def _say_verified(written: dict, tolerance: float, json_out: bool, *, name: str | None = None) -> None:
    ver = written["verification"]
    if json_out:
        print_json(written["out"])
        return
    verdict = "PASS" if ver.passed else "FAIL"
    typer.echo(f"{name + ': ' if name else ''}{verdict}: max deviation {ver.max_deviation_pct:.2f} % of the length "
               f"(tolerance {tolerance:.2f} %), rms {ver.rms_deviation_pct:.2f} %")
    for p in ver.problems:
        typer.echo(f"  {p}")


def demo_cmd(
    out: Path = typer.Option(Path("demo"), "--out", help="Report folder."),
    seed: int = typer.Option(1, "--seed", help="Seed of the campaign plan and the simulator."),
    grid: int = typer.Option(256, "--grid", help="Hollowing grid resolution."),
    sets: list[str] = typer.Option([], "--set", help="Override a rig config key: KEY=VALUE (dotted path)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """The end-to-end job on the simulated rig: calibrate a material, design, hollow, print, bend, verify."""
    from bendlab.demo import run_demo
    from confkit import ConfigError

    try:
        summary = run_demo(out, seed=seed, grid=grid, quiet=json_out, overrides=tuple(sets))
    except (ConfigError, ValueError, OSError) as exc:
        fail(str(exc))
    if json_out:
        print_json(summary)
    if any(not t["pass"] for t in summary["tubes"] if t["method"] == "load-aware"):
        raise typer.Exit(EXIT_FAILED)
