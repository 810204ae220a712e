"""CLI: design-tube, verify, demo."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.common import EXIT_FAILED, fail, print_json


def register(app: typer.Typer) -> None:
    app.command("design-tube")(design_tube_cmd)
    app.command("verify")(verify_cmd)
    app.command("demo")(demo_cmd)


def design_tube_cmd(
    model: Path = typer.Option(..., "--model", help="Thickness model file (bendlab train)."),
    target: Path = typer.Option(..., "--target", help="Target curve JSON: points_mm [[x, y], ...] clamp to tip."),
    diameter: float = typer.Option(..., "--diameter", help="Outer diameter, mm."),
    length: float = typer.Option(100.0, "--length", help="Printed length, mm (the clamp grips the rest)."),
    method: str = typer.Option("load-aware", "--method", help="paper | load-aware"),
    out: Path = typer.Option(..., "--out", help="Output folder: design.json, tube.stl, thickness.png."),
    grid: int = typer.Option(256, "--grid", help="Hollowing grid resolution (cells along the longest side)."),
    json_out: bool = typer.Option(False, "--json", help="Print design.json's summary as JSON."),
):
    """Design the wall of a straight tube so it bends into a target curve under the rig's load."""
    from bendlab.closed_loop import load_target, write_tube_design
    from design.models import load_model
    from design.tube import design_tube

    if method not in ("paper", "load-aware"):
        fail(f"--method must be 'paper' or 'load-aware', not {method!r}")
    try:
        mdl = load_model(model)
        pts = load_target(target)
        des = design_tube(mdl, pts, diameter_mm=diameter, length_mm=length, method=method)
    except (ValueError, OSError) as exc:
        fail(str(exc))
    doc = write_tube_design(des, mdl, model_ref={"path": str(model)}, out=out, grid=grid)
    if json_out:
        print_json({k: doc[k] for k in ("method", "diameter_mm", "predicted_max_deviation_pct", "reachable",
                                        "shortfalls", "notes")} | {"out": str(out)})
    else:
        typer.echo(f"designed ({method}): wall {des.thickness_mm.min():.2f}-{des.thickness_mm.max():.2f} mm, "
                   f"predicted max deviation {des.predicted_max_deviation_pct:.2f} % of the length")
        for sf in des.shortfalls:
            typer.echo(f"  unreachable: {sf.describe()}")
        for note in des.notes:
            typer.echo(f"  note: {note}")
        typer.echo(f"wrote {out / 'design.json'}, {out / 'tube.stl'}")


def verify_cmd(
    photo: Path = typer.Argument(..., help="Photo of the printed part bent on the rig."),
    design: Path = typer.Option(..., "--design", help="design.json from design-tube."),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="Camera calibration (camera calibrate)."),
    mm_per_px: Optional[float] = typer.Option(None, "--mm-per-px", help="Scale, mm per pixel, without calibration."),
    background: Optional[Path] = typer.Option(None, "--background", help="Photo of the empty rig (same view, no "
                                              "part): isolates the part on a cluttered bench."),
    campaign: Optional[Path] = typer.Option(None, "--campaign", help="Store the verification in this campaign."),
    tolerance: float = typer.Option(1.5, "--tolerance", help="Max deviation allowed, % of the length."),
    clamp: str = typer.Option("left", "--clamp", help="Side of the photo the vise is on."),
    json_out: bool = typer.Option(False, "--json"),
    report: Optional[Path] = typer.Option(None, "--report", help="Write a Fig. 8-style plot here (PNG)."),
):
    """Measure a photo of a printed part and compare its centerline with the designed curve."""
    import vision
    from bendlab.closed_loop import measure_file, verify_design

    try:
        doc = json.loads(design.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        fail(f"{design}: cannot read the design ({exc}); give the design.json that `bendlab design-tube` wrote")
    try:
        # the design's diameter picks the part among tube-like bands (a ruler, a cable)
        meas = measure_file(photo, calibration=calibration, mm_per_px=mm_per_px, clamp=clamp, background=background,
                            diameter_mm=doc.get("diameter_mm"))
    except (ValueError, OSError, vision.VisionError) as exc:
        fail(str(exc))
    ver = verify_design(doc, meas, tolerance_pct=tolerance, report=report)
    out = ver.to_json_dict() | {"photo": str(photo), "design": str(design)}
    if campaign is not None:
        from dataset import store_verification

        try:
            store_verification(campaign, out | {"measurement": meas.to_json_dict()})
        except (ValueError, OSError) as exc:
            fail(f"{campaign}: cannot store the verification ({exc})")
    if json_out:
        print_json(out)
    else:
        verdict = "PASS" if ver.passed else "FAIL"
        typer.echo(f"{verdict}: max deviation {ver.max_deviation_pct:.2f} % of the length "
                   f"(tolerance {tolerance:.2f} %), rms {ver.rms_deviation_pct:.2f} %")
        for p in ver.problems:
            typer.echo(f"  {p}")
    if not ver.passed:
        raise typer.Exit(EXIT_FAILED)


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
