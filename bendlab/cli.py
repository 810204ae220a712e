"""The one ``bendlab`` command.  Sub-commands live in ``bendlab/commands/<topic>.py``; each module
exposes ``register(app)``.  Heavy imports happen inside the commands, so ``bendlab --help`` is fast.
Logging is configured here and nowhere else."""

from __future__ import annotations

import importlib
import logging

import typer

from bendlab import __version__

app = typer.Typer(
    name="bendlab",
    help="Design how 3D-printed elastic parts bend: rig, vision, datasets, models, hollowing.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: Command modules, in the order their commands appear in --help.
COMMAND_MODULES = ["rig", "vision", "dataset", "learn", "calibrate", "report", "geometry", "closed_loop"]


def _version(value: bool):
    if value:
        typer.echo(f"bendlab {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More log output (-v info, -vv debug)."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
):
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


for _name in COMMAND_MODULES:
    try:
        _mod = importlib.import_module(f"bendlab.commands.{_name}")
    except ModuleNotFoundError as _exc:  # a topic not built yet must not break the rest of the CLI
        if _exc.name != f"bendlab.commands.{_name}":
            raise
        continue
    _mod.register(app)


def main() -> None:
    app()
