"""``bendlab calibrate``: the whole calibration of a material in one resumable command (bendlab/calibrate.py).

Exit codes: 0 done; 1 the job ran and did not fully succeed (the campaign stopped: run the same command to
resume; the check found problems; training failed; samples were left failed, though the model is trained on
the rest); 2 bad input (config, plan, folder); 3 a device did not answer.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from bendlab.commands.common import EXIT_FAILED, fail, print_json
from bendlab.commands.runs import (MAX_ATTEMPTS_OPTION, ON_FAILURE_OPTION, OPERATOR_OPTION, OVERRIDES_OPTION,
                                   PRINTER_OPTION)


def calibrate_cmd(
    material: str = typer.Option(..., "--material", help="Material label (for example tpu-b)."),
    rig: Path = typer.Option(..., "--rig", help="Rig config (TOML), for example configs/rig-sim.toml."),
    out: Path = typer.Option(..., "--out", help="Calibration folder (for example materials/tpu-b/); an existing "
                             "one is resumed."),
    plan: Optional[Path] = typer.Option(None, "--plan", help="Plan CSV to run (default: made from --seed, --grid, "
                                        "--random)."),
    seed: int = typer.Option(1, "--seed", help="Seed of the plan's random tubes and of the training."),
    grid: str = typer.Option("5x5", "--grid", help="Grid part of the plan: N_DxN_t."),
    n_random: int = typer.Option(20, "--random", help="Number of random tubes in the plan."),
    overrides: List[str] = OVERRIDES_OPTION,
    on_failure: Optional[str] = ON_FAILURE_OPTION,
    max_attempts: int = MAX_ATTEMPTS_OPTION,
    operator: str = OPERATOR_OPTION,
    printer: str = PRINTER_OPTION,
    as_json: bool = typer.Option(False, "--json", help="Print calibration.json's content as JSON."),
):
    """Calibrate a material in one command: plan, campaign, check, train (auto), compare the methods, report.

    Writes <out>/plan.csv, campaign.h5, model.json, comparison.json (and .csv), report/report.html and
    calibration.json.  Stopped (Ctrl-C, a crash, a device that stopped answering)?  Run the same command
    again: each stage whose output is there and made from the same inputs is skipped.
    """
    import getpass


    from bendlab.calibrate import CalibrationError, calibrate
    from bendlab.commands.runs import on_failure_policy
    from confkit import ConfigError

    try:
        n_d, n_t = (int(x) for x in grid.lower().split("x"))
    except ValueError:
        fail(f"--grid {grid!r}: give N_DxN_t, for example 5x5")
    if max_attempts < 1:
        fail("--max-attempts must be >= 1")
    if out.exists() and not out.is_dir():
        fail(f"--out {out} is a file; give the calibration folder, for example materials/{material}/")
    if plan is not None and not plan.is_file():
        fail(f"--plan {plan}: no such file")
    on_failure, on_failure_why = on_failure_policy(on_failure)
    from rig.config import load_rig_config

    try:
        config = load_rig_config(rig, overrides)
    except ConfigError as exc:
        fail(str(exc))
    from bendlab.commands.runs import run_controls

    with run_controls(Path(out) / "campaign.h5", config, on_failure=on_failure, on_failure_why=on_failure_why,
                      max_attempts=max_attempts, errors=(CalibrationError,),
                      stop_note="stopping: the test in flight is aborted, or the stage running ends first") as run:
        result = calibrate(material, rig_config=config, out=out, plan=plan, seed=seed, grid=(n_d, n_t),
                           n_random=n_random, on_failure=on_failure, max_attempts=max_attempts, stop=run.stop,
                           reporter=run.reporter, progress=lambda text: run.console.print(text, highlight=False),
                           ask=run.ask, insert=run.insert, operator=operator or getpass.getuser(), printer=printer)
    result = {**result, "on_failure": on_failure, "on_failure_reason": on_failure_why}
    status, summary = result["status"], result["summary"]
    if as_json:
        print_json(result)
    else:
        done = ", ".join(f"{s} {a}" for s, a in result["last_run"]["stages"].items())
        typer.echo(f"{out}: {status} ({done})")
        if status == "done":
            fig = summary.get("loo_achieved_rms_pct")
            fig = (f"LOO achieved-M RMS {fig:.2f} %" if fig is not None else
                   f"LOO forward-M RMS {summary.get('loo_metric_rms_pct') or float('nan'):.2f} %")
            typer.echo(f"{summary['n_ok']} of {summary['n_planned']} tubes ok; model {summary['model_method']} "
                       f"({fig}) -> {out / 'model.json'}; report {summary.get('report')}")
    if status == "stopped":
        typer.echo(f"error: {result['error']}" if result["error"] else "stopped", err=True)
        typer.echo("stopped; run the same command to resume", err=True)
        raise typer.Exit(EXIT_FAILED)
    if status != "done" or result["error"]:
        typer.echo(f"error: {result['error']}", err=True)
        raise typer.Exit(EXIT_FAILED)


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_cmd)
