"""Helpers shared by the CLI command modules: error exits and JSON output."""

from __future__ import annotations

import json
import sys
from typing import Any, NoReturn

import typer

#: Exit codes: 0 ok, 1 the job ran and failed (test aborted, check found problems),
#: 2 bad input (config, file, arguments), 3 a device did not answer.
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DEVICE = 3


def fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def print_json(obj: Any) -> None:
    """Print one JSON object on stdout (numpy scalars and arrays converted)."""

    def default(o):
        if hasattr(o, "tolist"):
            return o.tolist()
        if hasattr(o, "isoformat"):
            return o.isoformat()
        return str(o)

    sys.stdout.write(json.dumps(obj, default=default) + "\n")
    sys.stdout.flush()
