"""``bendlab campaign plan|run``, ``bendlab dataset show|check|export|import`` and ``bendlab serve``.

Exit codes: 0 done; 1 the job ran and did not fully succeed (check found problems; a campaign stopped or
left samples without an ok test); 2 bad input; 3 a device did not answer.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer

from bendlab.commands.common import EXIT_FAILED, fail, print_json
from bendlab.commands.runs import (MAX_ATTEMPTS_OPTION, ON_FAILURE_OPTION, OPERATOR_OPTION, OVERRIDES_OPTION,
                                   PRINTER_OPTION, on_failure_policy)
from bendlab.console import dataset_warnings_collected


campaign_app = typer.Typer(help="Plan and run calibration campaigns (bend tests of a set of tubes).",
                           no_args_is_help=True)
dataset_app = typer.Typer(help="Inspect, check, export and import campaign files.", no_args_is_help=True)


def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        fail(f"{what} {text!r}: give two numbers in mm, LO,HI (for example 6,14)")
    if not lo < hi:
        fail(f"{what} {text!r}: LO must be below HI")
    return lo, hi


@campaign_app.command("plan")
def plan_cmd(
    material: str = typer.Option(..., "--material", help="Material label (for example tpu-a)."),
    out: Path = typer.Option(..., "--out", help="Plan CSV to write."),
    seed: int = typer.Option(1, "--seed", help="Seed of the random part."),
    grid: str = typer.Option("5x5", "--grid", help="Grid part: N_DxN_t (diameters x walls per diameter)."),
    n_random: int = typer.Option(20, "--random", help="Number of random tubes."),
    d_range: str = typer.Option("6,14", "--d-range", help="Outer diameter range, mm: LO,HI."),
    t_range: str = typer.Option("1,6", "--t-range", help="Wall thickness range, mm: LO,HI."),
    min_bore_mm: float = typer.Option(2.0, "--min-bore", help="Smallest bore diameter D - 2t, mm."),
    length_mm: float = typer.Option(100.0, "--length", help="Tube length, mm."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing plan file."),
    as_json: bool = typer.Option(False, "--json", help="Print the plan as JSON."),
):
    """Write the calibration plan: a boundary-fitted grid over the feasible D x t region plus seeded random tubes."""
    from dataclasses import asdict

    from dataset import make_plan, write_plan_csv
    from dataset.plan import PlanOptionError

    try:
        n_d, n_t = (int(x) for x in grid.lower().split("x"))
    except ValueError:
        fail(f"--grid {grid!r}: give N_DxN_t, for example 5x5")
    if out.is_dir():
        fail(f"--out {out} is a folder; give the plan CSV to write, for example {out / 'plan.csv'}")
    if out.exists() and not force:
        fail(f"{out} exists; pass --force to overwrite it (a technician may have edited it)")
    given = {"material": ("--material", material), "grid": ("--grid", grid), "n_random": ("--random", n_random),
             "d_range_mm": ("--d-range", d_range), "t_range_mm": ("--t-range", t_range),
             "min_bore_mm": ("--min-bore", min_bore_mm), "length_mm": ("--length", length_mm)}
    try:
        plan = make_plan(material=material, seed=seed, grid=(n_d, n_t), n_random=n_random,
                         d_range_mm=_pair(d_range, "--d-range"), t_range_mm=_pair(t_range, "--t-range"),
                         min_bore_mm=min_bore_mm, length_mm=length_mm)
    except PlanOptionError as exc:  # worded with this command's option names and the values as typed
        flag, value = given.get(exc.option, (exc.option, exc.value))
        fail(f"{flag} {value!r}: {exc.rule}")
    except ValueError as exc:
        fail(str(exc))
    write_plan_csv(out, plan)
    if as_json:
        print_json({"path": str(out), "samples": [asdict(s) for s in plan]})
    else:
        typer.echo(f"wrote {out}: {len(plan)} tubes ({n_d * n_t} on the grid, {n_random} random, seed {seed})")


def _check_campaign_out(out: Path) -> None:
    """Refuse an ``--out`` that cannot be a campaign file, before anything is read or connected."""
    if out.is_dir():
        fail(f"--out {out} is a folder; give the campaign file in it, for example {out / 'campaign.h5'}")
    if out.suffix != ".h5":
        fail(f"--out {out}: a campaign file name must end in .h5 (for example campaigns/tpu-a.h5)")
    if out.exists() and not out.is_file():
        fail(f"--out {out} exists and is not a file")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:  # the folders that will be made
        parent = parent.parent
    if not parent.is_dir():
        fail(f"--out {out}: {parent} is a file, not a folder")


@campaign_app.command("run")
def run_cmd(
    plan_csv: Path = typer.Argument(..., help="Plan CSV (from `bendlab campaign plan`, maybe edited)."),
    rig: Path = typer.Option(..., "--rig", help="Rig config (TOML), for example configs/rig-sim.toml."),
    out: Path = typer.Option(..., "--out", help="Campaign file (.h5); an existing one is resumed."),
    overrides: List[str] = OVERRIDES_OPTION,
    on_failure: Optional[str] = ON_FAILURE_OPTION,
    max_attempts: int = MAX_ATTEMPTS_OPTION,
    operator: str = OPERATOR_OPTION,
    printer: str = PRINTER_OPTION,
    min_bore_mm: float = typer.Option(0.0, "--min-bore", help="Refuse plan rows with a bore under this, mm."),
    slope_check: bool = typer.Option(True, "--slope-check/--no-slope-check",
                                     help="Fail a test whose photo slope disagrees with the vise deflection."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Run (or resume) a campaign: each planned tube is bend-tested, photographed, measured and stored.

    Ctrl-C once: the test in flight is aborted (the vise retracts), stored as interrupted, and the run ends;
    run the same command again to resume.  Ctrl-C twice: stop at once (the test in flight is lost and redone).
    """
    import getpass


    from confkit import ConfigError
    from dataset import CsvError, read_plan_csv

    on_failure, on_failure_why = on_failure_policy(on_failure)
    if max_attempts < 1:
        fail("--max-attempts must be >= 1")
    _check_campaign_out(out)
    try:
        plan = read_plan_csv(plan_csv, min_bore_mm=min_bore_mm)
    except CsvError as exc:
        fail(str(exc))
    from rig.config import load_rig_config

    try:
        config = load_rig_config(rig, overrides)
    except ConfigError as exc:
        fail(str(exc))
    from bendlab.campaign import run_campaign
    from bendlab.commands.runs import run_controls

    with run_controls(out, config, on_failure=on_failure, on_failure_why=on_failure_why, max_attempts=max_attempts,
                      stop_note="stopping: aborting the test in flight") as run:
        run.summary = summary = run_campaign(
            plan, rig_config=config, out=out, on_failure=on_failure, max_attempts=max_attempts,
            operator=operator or getpass.getuser(), printer=printer, stop=run.stop, reporter=run.reporter,
            ask=run.ask, insert=run.insert, slope_check=slope_check)
    if as_json:
        print_json({**summary.to_json_dict(), "on_failure": on_failure, "on_failure_reason": on_failure_why})
    else:
        typer.echo(f"{out}: {'aborted by the operator; ' if summary.aborted_by_operator else ''}"
                   f"{summary.n_ok} of {summary.n_planned} samples ok, {summary.n_skipped} left failed, "
                   f"{summary.n_pending} to do; {summary.n_tests_run} tests in {summary.wall_s:.0f} s")
    if summary.stop_reason:
        typer.echo(f"error: {summary.stop_reason}", err=True)
    elif summary.stopped:
        typer.echo("stopped; run the same command to resume", err=True)
    if summary.stopped or summary.n_ok < summary.n_planned:
        raise typer.Exit(EXIT_FAILED)


def _open_error(exc: Exception, path: Path):
    # campaign errors name the path already
    fail(str(exc) if str(path) in str(exc) else f"{path}: {exc}")


@dataset_app.command("show")
def show_cmd(path: Path = typer.Argument(..., help="Campaign file (.h5)."),
             as_json: bool = typer.Option(False, "--json", help="Print metadata and samples as JSON.")):
    """Summary table of a campaign's samples."""
    import dataset

    with dataset_warnings_collected() as notes:
        try:
            meta, table = dataset.load_metadata(path), dataset.load(path)
            damaged = dataset.damaged_files(path)
        except (dataset.CampaignError, OSError) as exc:
            _open_error(exc, path)
    meta_note = [n for n in notes if "campaign.json" in n]
    if as_json:
        print_json({"metadata": meta, "samples": table.to_dict(orient="records"),
                    "damaged": [{"file": f, "reason": r} for f, r in damaged], "warnings": meta_note})
        if damaged or meta_note:
            raise typer.Exit(EXIT_FAILED)
        return
    from rich.console import Console
    from rich.table import Table

    n_ok = int((table["status"] == "ok").sum())
    t = Table(title=f"{path.name}: {meta['material']}, {n_ok}/{len(table)} ok"
                    f"{' (simulated)' if meta.get('simulated') else ''}, updated {meta['updated_at']}")
    for head in ("sample", "D mm", "t mm", "status", "F N", "δ mm", "φ deg", "s mm", "M 1/mm"):
        t.add_column(head, justify="left" if head in ("sample", "status") else "right", no_wrap=True)

    def f(x, fmt):
        return "" if x != x else format(x, fmt)

    for r in table.itertuples():
        t.add_row(r.sample_id, f(r.diameter_mm, "g"), f(r.thickness_mm, "g"), r.status, f(r.force_n, ".3f"),
                  f(r.deflection_mm, ".2f"), f(math.degrees(r.phi_rad), ".1f"), f(r.arc_length_mm, ".1f"),
                  f(r.metric_per_mm, ".5f"))
    console = Console()
    console.print(t)
    for r in table.itertuples():
        if r.status != "ok":  # reasons are long: one line each, under the table
            console.print(f"{r.sample_id} {r.status}: {r.reason}", highlight=False)
    # damage goes to stderr and the exit code, so that a script notices although the table printed
    for n in meta_note:
        typer.echo(f"warning: {n}", err=True)
    for name, why in damaged:
        typer.echo(f"warning: test file {name} is damaged ({why}); its row is what the index recorded; "
                   "`bendlab dataset check --repair` moves it to quarantine", err=True)
    if damaged or meta_note:
        raise typer.Exit(EXIT_FAILED)


@dataset_app.command("check")
def check_cmd(path: Path = typer.Argument(..., help="Campaign file (.h5)."),
              repair: bool = typer.Option(False, "--repair", help="Rebuild the campaign file from its test files first."),
              as_json: bool = typer.Option(False, "--json", help="Print the report as JSON.")):
    """Check schema, checksums and integrity; exit 1 when there are problems.

    --repair first moves damaged files to <campaign>.tests/quarantine/ (never deletes), restores a damaged
    campaign.json from the copy in the campaign file, and rebuilds the campaign file from the test files.
    """
    import dataset

    repaired = None
    if repair:
        with dataset_warnings_collected():  # what repair did is printed below, once
            try:
                repaired = dataset.repair(path)
            except (dataset.CampaignError, OSError) as exc:
                _open_error(exc, path)
    report = dataset.check(path)
    if as_json:
        out = report.to_json_dict()
        if repaired is not None:
            out["quarantined"] = [{"file": n, "reason": why, "moved_to": dest} for n, why, dest in repaired.quarantined]
            out["restored_campaign_json"] = repaired.restored_meta
        print_json(out)
    else:
        for name, why, dest in (repaired.quarantined if repaired else ()):
            typer.echo(f"repaired: moved {name} to {dest} ({why})")
        if repaired is not None and repaired.restored_meta:
            typer.echo(f"repaired: restored campaign.json from the copy in the campaign file "
                       f"({repaired.restored_meta})")
        for p in report.problems:
            typer.echo(f"problem: {p}")
        for w in report.warnings:
            typer.echo(f"warning: {w}")
        typer.echo(f"{path}: {'ok' if report.ok else 'PROBLEMS'} ({report.n_tests} tests, {report.n_samples} "
                   f"samples, {report.n_ok} ok, {report.n_planned} planned)")
    if not report.ok:
        raise typer.Exit(EXIT_FAILED)


@dataset_app.command("export")
def export_cmd(path: Path = typer.Argument(..., help="Campaign file (.h5)."),
               fmt: str = typer.Option("csv", "--format", help="csv or parquet."),
               out: Path = typer.Option(..., "--out", help="File to write.")):
    """Export the samples table (one row per sample) as CSV or Parquet."""
    import dataset

    if fmt not in ("csv", "parquet"):
        fail(f"--format {fmt!r}: use csv or parquet")
    try:
        table = dataset.export_samples(path, out, fmt=fmt)
    except (dataset.CampaignError, OSError) as exc:
        _open_error(exc, path)
    typer.echo(f"wrote {out}: {len(table)} samples")


@dataset_app.command("import")
def import_cmd(csv_path: Path = typer.Argument(..., help="Measurements CSV (see docs/dataset.md)."),
               material: str = typer.Option(..., "--material", help="Material label."),
               out: Path = typer.Option(..., "--out", help="New campaign file (.h5)."),
               operator: str = typer.Option("", "--operator"), printer: str = typer.Option("", "--printer")):
    """Import bench measurements (taken without the rig) into a new campaign; every bad line is reported."""
    import dataset

    try:
        n = dataset.import_csv(csv_path, material=material, out=out, operator=operator, printer=printer)
    except dataset.CsvError as exc:
        fail(str(exc))
    except dataset.CampaignError as exc:
        fail(str(exc))
    typer.echo(f"wrote {out}: {n} samples")


def serve_cmd(data: Optional[Path] = typer.Option(None, "--data", help="Folder of campaign files (the data API)."),
              workspace: Optional[Path] = typer.Option(None, "--workspace",
                                                       help="Design studio folder: meshes, uploads, results (/studio)."),
              models: Optional[Path] = typer.Option(None, "--models", help="Folder of thickness model files for the studio."),
              host: str = typer.Option("127.0.0.1", "--host", help="Address to bind; not loopback needs a token."),
              port: int = typer.Option(8000, "--port"),
              token: Optional[str] = typer.Option(None, "--token", envvar="BENDLAB_TOKEN",
                                                  help="Required on every request (Authorization: Bearer ...)."),
              executor: str = typer.Option("local", "--executor", envvar="BENDLAB_EXECUTOR",
                                           help="Where the studio's hollowing runs: local, or a Dask cluster "
                                                "dask://HOST:8786 (docs/scale.md).")):
    """Serve campaigns read-only over HTTP (OpenAPI at /docs) and/or the design studio (/studio)."""
    import uvicorn

    from bendlab.service import ServiceSettings, build_app

    if models is not None and workspace is None:
        fail("--models is for the design studio: give --workspace too")
    try:
        app = build_app(ServiceSettings(data_dir=None if data is None else str(data),
                                        workspace_dir=None if workspace is None else str(workspace),
                                        models_dir=None if models is None else str(models),
                                        host=host, port=port, token=token, executor=executor))
    except ValueError as exc:
        fail(str(exc))
    if workspace is not None:
        shown = host if ":" not in host else f"[{host}]"
        typer.echo(f"design studio: http://{shown}:{port}/studio" + ("?token=..." if token else ""), err=True)
    uvicorn.run(app, host=host, port=port, log_level="info", ws="websockets-sansio")


def register(app: typer.Typer) -> None:
    app.add_typer(campaign_app, name="campaign")
    app.add_typer(dataset_app, name="dataset")
    app.command("serve")(serve_cmd)
