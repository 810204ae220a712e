"""``bendlab report``: one self-contained HTML report of a campaign (``OUT/report.html``).

Exit codes: 0 written; 1 written, but the campaign has damaged files (left out of the report, named in it and
on stderr, as ``bendlab dataset show`` does); 2 bad input (not a campaign, unreadable metadata, a model file
that cannot be used or was trained on another material, an ``--out`` that is a file).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.common import EXIT_BAD_INPUT, EXIT_FAILED, fail, print_json


def report_cmd(
    campaign: Path = typer.Argument(..., help="Campaign file (.h5)."),
    out: Path = typer.Option(..., "--out", help="Folder to write report.html into (created)."),
    model: Optional[Path] = typer.Option(None, "--model", help="Model file (`bendlab train`): its curves M(D, t), "
                                         "the fit residuals and its cross-validation figures."),
    as_json: bool = typer.Option(False, "--json", help="Print the report's numbers as JSON."),
):
    """Write one self-contained HTML report of a campaign: M against t per diameter (with the model's curves),
    fit residuals, models compared, photos with their centerlines, force holds, failed tests.  Every image is
    embedded; it opens offline and prints on A4."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    import dataset
    from bendlab.report import ReportError, write_report_with_numbers
    from design.models import ModelFileError

    if out.exists() and not out.is_dir():
        fail(f"--out {out} is a file; give a folder (the report is written as {out / 'report.html'})")
    console = Console(stderr=True)
    progress = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                        TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                        console=console, transient=True, disable=as_json or not console.is_terminal)
    task = progress.add_task("reading the campaign", total=None)

    def step(what: str, done: int, total: int) -> None:
        progress.update(task, description=what, completed=done, total=total or None)

    try:
        with progress:
            path, numbers = write_report_with_numbers(campaign, out, model_path=model, progress=step)
    except ModelFileError as exc:  # names the model file
        fail(str(exc), EXIT_BAD_INPUT)
    except (ReportError, dataset.CampaignError, OSError) as exc:
        text = str(exc)
        fail(text if str(campaign) in text or str(out) in text else f"{campaign}: {text}", EXIT_BAD_INPUT)
    damaged = numbers["damaged"]
    if as_json:
        print_json({"report": str(path), "size_bytes": path.stat().st_size, **numbers})
    else:
        n = numbers["counts"]
        fit = (numbers["model"] or {}).get("fit")
        fig = (f"; model {numbers['model']['method']}: M residual RMS {fit['all']['rms_pct']:.2f} %"
               if fit and fit["all"]["rms_pct"] is not None else "" if numbers["model"] else "; no model given")
        typer.echo(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): {n['ok']} of {n['planned']} planned samples "
                   f"ok, {n['failed']} failed, {n['failed_tests']} failed tests{fig}")
    for d in damaged:
        typer.echo(f"warning: test file {d['file']} is damaged ({d['reason']}); left out of the report's photos "
                   "and traces; `bendlab dataset check --repair` moves it to quarantine", err=True)
    if damaged:
        raise typer.Exit(EXIT_FAILED)


def register(app: typer.Typer) -> None:
    """Add ``report`` to the bendlab command."""
    app.command("report")(report_cmd)
