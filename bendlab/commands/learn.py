"""``bendlab train``, ``bendlab thickness`` and ``bendlab models compare``: thickness models t(D, M)."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.batching import EXECUTOR, EXECUTOR_CONFIG, seam_for
from bendlab.commands.common import EXIT_BAD_INPUT, fail, print_json


def _load(campaign: Path):
    from design.models import load_campaign

    try:
        return load_campaign(campaign)
    except (FileNotFoundError, ValueError, KeyError, OSError) as exc:
        fail(f"cannot load campaign {campaign}: {exc}", EXIT_BAD_INPUT)


class _MethodProgress:
    """A rich progress bar over the methods being cross-validated (stderr; silent with --json)."""

    def __init__(self, n_methods: int, quiet: bool):
        from rich.console import Console
        from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.quiet = quiet
        self.progress = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                                 TextColumn("{task.completed}/{task.total} methods"), TimeElapsedColumn(),
                                 console=Console(stderr=True), transient=True, disable=quiet)
        self.task = self.progress.add_task("cross-validating", total=n_methods)
        self.started = 0

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def __call__(self, name: str):
        if self.started:
            self.progress.advance(self.task)
        self.started += 1
        self.progress.update(self.task, description=f"leave-one-out: {name}")


def _folds(seam):
    """The executor the cross-validation folds go to; None (in order, here) when the seam is one thread.

    Plain ``local`` keeps them here: with each method's own leave-one-out they take less than a spawned
    process needs to start (benchmarks/learn.py --auto --pool 2: 2.7 s here against 2.9 s in a pool of 2);
    ``local:N`` or a cluster sends each method's cross-validation to a worker.
    """
    return None if seam.in_process else seam.executor


def _print_table(results, title: str):
    from rich.console import Console
    from rich.table import Table

    from design.models.validation import TABLE_COLUMNS, table_rows

    table = Table(title=title)
    for head, _, _ in TABLE_COLUMNS:
        table.add_column(head, justify="left" if head == "method" else "right", no_wrap=head == "method")
    for row in table_rows(results):
        table.add_row(*row)
    console = Console() if sys.stdout.isatty() else Console(width=200)  # piped: do not squeeze to 80
    console.print(table)
    floor = results[0].noise_floor_pct if results else float("nan")
    if floor == floor:
        console.print(f"measurement-noise floor of M: {floor:.2f} % RMS; achieved-M judged by the simulator's "
                      "true material")
    else:
        console.print("no true material known (not a simulated campaign): achieved-M columns are empty; "
                      "'LOO fwd M' compares with the measurements")


def train_cmd(
    campaign: Path = typer.Argument(..., help="Campaign file (.h5) or a CSV (dataset export or import format)."),
    out: Path = typer.Option(..., "--out", help="Model file to write (JSON)."),
    method: str = typer.Option("auto", "--method", help="auto, elastica, elastica-gp, euler-bernoulli, "
                               "paper-esn or esn-fixed."),
    report: Optional[Path] = typer.Option(None, "--report", help="Folder for plots and the comparison table."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice."),
    t_min: Optional[float] = typer.Option(None, "--t-min", help="Thinnest printable wall, mm (default: campaign's)."),
    t_max: Optional[float] = typer.Option(None, "--t-max", help="Thickest wall, mm (default: campaign's)."),
    min_bore: Optional[float] = typer.Option(None, "--min-bore", help="Smallest bore diameter D - 2t, mm "
                                             "(default: the campaign's smallest)."),
    executor: Optional[str] = EXECUTOR,
    executor_config: Optional[Path] = EXECUTOR_CONFIG,
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Learn the thickness function t(D, M) from a campaign and write the model file."""
    from design.models import METHODS, fit_method
    from design.models.training import train_with_results

    if method != "auto" and method not in METHODS:
        fail(f"unknown method {method!r}; choose auto or one of {', '.join(METHODS)}")
    camp = _load(campaign)
    try:
        with seam_for(executor, executor_config, None, quiet=True, local_in_process=True) as seam, \
                _MethodProgress(len(METHODS) if method == "auto" else 1, as_json) as progress:
            result = train_with_results(camp.frame, camp.metadata, method=method, seed=seed,
                                        campaign=camp.provenance(), t_min_mm=t_min, t_max_mm=t_max,
                                        min_bore_mm=min_bore, progress=progress, executor=_folds(seam))
        model = result.model
        model.save(out)
    except ValueError as exc:
        fail(str(exc))
    files = []
    if report is not None:
        from design.models.report import write_report

        models = {model.method: model}
        if model.method != "elastica":  # the physics baseline beside whatever was picked
            models["elastica"] = fit_method("elastica", result.data, envelope=model.envelope,
                                            load_case=model.load_case)
        files = [str(p) for p in write_report(report, data=result.data, models=models,
                                              results=list(result.results))]
    cv = model.cv
    if as_json:
        print_json({"model": str(out), "method": model.method, "cv": cv, "report": files,
                    "n_samples": model.provenance.get("n_samples")})
        return
    typer.echo(f"wrote {out}: method {model.method}, {model.provenance.get('n_samples')} tubes")
    if cv.get("candidates"):
        typer.echo("auto compared: " + ", ".join(f"{c['method']} {c['loo_achieved_rms_pct'] or c['loo_metric_rms_pct']:.2f} %"
                                               for c in cv["candidates"]))
    if cv:
        ach = cv.get("loo_achieved_rms_pct")
        fig = f"LOO achieved-M RMS {ach:.2f} %" if ach is not None else f"LOO forward-M RMS {cv['loo_metric_rms_pct']:.2f} %"
        typer.echo(f"{fig}, t RMS {cv['t_rms_mm']:.3f} mm")
    for f in files:
        typer.echo(f"report: {f}")


def thickness_cmd(
    model_path: Path = typer.Option(..., "--model", help="Model file from `bendlab train`."),
    diameter: float = typer.Option(..., "--diameter", help="Outer diameter D, mm."),
    metric: float = typer.Option(..., "--metric", help="Bending metric M = phi / s, rad/mm."),
    as_json: bool = typer.Option(False, "--json", help="Print {\"thickness_mm\": ...} and details as JSON."),
):
    """The wall thickness t (mm) for a diameter and a bending metric."""
    from design.models import ModelFileError, load_model

    try:
        model = load_model(model_path)
    except ModelFileError as exc:
        fail(str(exc))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            t = float(model.thickness_mm(diameter, metric))
            lo, hi = (float(v) for v in model.thickness_bounds_mm(diameter))
        except ValueError as exc:
            fail(str(exc))
    notes = [str(w.message) for w in caught]
    for n in notes:
        typer.echo(f"warning: {n}", err=True)
    if as_json:
        print_json({"thickness_mm": t, "diameter_mm": diameter, "metric_per_mm": metric, "bounds_mm": [lo, hi],
                    "method": model.method, "warnings": notes})
    else:
        typer.echo(f"{t:.3f} mm  (D {diameter:g} mm, M {metric:g} rad/mm, printable {lo:.2f}-{hi:.2f} mm, "
                   f"{model.method})")


def compare_cmd(
    campaign: Path = typer.Argument(..., help="Campaign file (.h5) or CSV."),
    methods: Optional[str] = typer.Option(None, "--methods", help="Comma-separated methods (default: all)."),
    seed: int = typer.Option(0, "--seed"),
    report: Optional[Path] = typer.Option(None, "--report", help="Folder for plots and the table (CSV)."),
    executor: Optional[str] = EXECUTOR,
    executor_config: Optional[Path] = EXECUTOR_CONFIG,
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
):
    """Cross-validated comparison table of the methods on a campaign (folds on the executor)."""
    from design.models import METHODS, compare_data, fit_method
    from design.models.data import TrainingData, envelope_from, load_case_from
    from design.models.oracle import oracle_from_campaign

    names = [m.strip() for m in methods.split(",")] if methods else list(METHODS)
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        fail(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    camp = _load(campaign)
    try:
        data = TrainingData.from_frame(camp.frame)
    except ValueError as exc:
        fail(str(exc))
    env, lc = envelope_from(data), load_case_from(camp.metadata, data)
    with seam_for(executor, executor_config, None, quiet=as_json, local_in_process=True) as seam, \
            _MethodProgress(len(names), as_json) as progress:
        results = compare_data(data, envelope=env, load_case=lc, methods=names, seed=seed,
                               oracle=oracle_from_campaign(camp.frame, camp.metadata), progress=progress,
                               executor=_folds(seam))
    files = []
    if report is not None:
        from design.models.report import write_report

        models = {n: fit_method(n, data, envelope=env, load_case=lc, seed=seed) for n in names}
        files = [str(p) for p in write_report(report, data=data, models=models, results=results)]
    if as_json:
        print_json({"campaign": str(campaign), "results": [r.summary() for r in results], "report": files})
        return
    _print_table(results, f"{campaign.name}: {len(data)} tubes, leave-one-out")
    for f in files:
        typer.echo(f"report: {f}")


def register(app: typer.Typer) -> None:
    """Add ``train``, ``thickness`` and ``models compare`` to the bendlab command."""
    app.command("train")(train_cmd)
    app.command("thickness")(thickness_cmd)
    models = typer.Typer(help="Thickness-model methods: cross-validated comparison.", no_args_is_help=True)
    models.command("compare")(compare_cmd)
    app.add_typer(models, name="models")
