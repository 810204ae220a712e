"""What the batch commands share: the ``--executor`` options, per-job progress on the console, exit codes."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.common import EXIT_BAD_INPUT, EXIT_FAILED, fail

#: Exit code after Ctrl-C (128 + SIGINT), as a shell reports it.
EXIT_INTERRUPTED = 130

EXECUTOR = typer.Option(None, "--executor", envvar="BENDLAB_EXECUTOR", show_envvar=True,
                        help="Where the jobs run: local (a process pool sized to the cores; the default), "
                             "local:N, or a Dask cluster dask://HOST:8786 (docs/scale.md).")
EXECUTOR_CONFIG = typer.Option(None, "--executor-config", help="TOML file with an [executor] table: address, "
                               "local_workers, connect_timeout_s, [executor.tls] (docs/scale.md).")


@contextlib.contextmanager
def seam_for(executor: Optional[str], config: Optional[Path], n_jobs: int | None, *, quiet: bool = False,
             local_in_process: bool = False):
    """Open the executor the options name, or exit 2 with the reason (a bad address, no cluster)."""
    from bendlab.executors import open_executor, resolve_config
    from confkit import ConfigError

    try:
        cfg = resolve_config(executor, config)
    except ConfigError as exc:
        fail(str(exc), EXIT_BAD_INPUT)
    with contextlib.ExitStack() as stack:
        try:
            seam = stack.enter_context(open_executor(cfg, n_jobs=n_jobs, local_in_process=local_in_process))
        except ConfigError as exc:
            fail(str(exc), EXIT_BAD_INPUT)
        if not quiet:
            typer.echo(f"running on {seam.description}", err=True)
        yield seam


class JobLines:
    """Per-job lines on stderr as each job ends: ``[3/8] done arm.stl in 2.4 s (host pid 123)``."""

    def __init__(self, quiet: bool = False):
        self.quiet = quiet

    def __call__(self, oc, k: int, n: int) -> None:
        if self.quiet:
            return
        if oc.state == "done":
            typer.echo(f"[{k}/{n}] done {oc.name} in {oc.seconds:.1f} s ({oc.where})", err=True)
        else:
            typer.echo(f"[{k}/{n}] {oc.state.upper()} {oc.name}: {oc.error}", err=True)


class Outcomes(list):
    """The outcomes of a batch, in input order; ``interrupted`` is True after a Ctrl-C, ``executor`` says
    what ran the jobs."""

    interrupted = False
    executor = ""


def run_on(executor: Optional[str], config: Optional[Path], jobs, *, on_done, early=(), quiet: bool = False,
           spinner: str | None = None) -> Outcomes:
    """Open the executor the options name and :func:`run_jobs` on it (``spinner``: a status line instead of
    per-job lines, for a one-input command).  With every input refused before the batch, no executor is
    opened (a cluster is not contacted for nothing)."""
    if not jobs:
        out = run_jobs(jobs, None, on_done=on_done, early=early, quiet=quiet)
        out.executor = "nothing (every input was refused before the batch)"
        return out
    with seam_for(executor, config, len(jobs), quiet=quiet or spinner is not None) as seam:
        if spinner is not None:
            from rich.console import Console

            with Console(stderr=True).status(spinner):
                out = run_jobs(jobs, seam, on_done=on_done, early=early, quiet=True)
        else:
            out = run_jobs(jobs, seam, on_done=on_done, early=early, quiet=quiet)
    out.executor = seam.description
    return out


def the_one(outcomes):
    """The outcome of a one-input command; exit 2 (its input was refused) or 1 (it failed) with the reason."""
    oc = outcomes[0]
    if oc.state != "done":
        fail(oc.error, EXIT_BAD_INPUT if oc.bad_input else EXIT_FAILED)
    return oc


def run_jobs(jobs, seam, *, on_done, early=(), quiet: bool = False) -> Outcomes:
    """:func:`bendlab.batch.run_batch` with console lines.

    ``early`` are the outcomes of inputs refused before the batch (a file that does not load): said first,
    and returned first.  After a Ctrl-C the outcomes so far come back with ``interrupted`` set (what
    finished is written; :func:`finish_batch` exits 130); after a second Ctrl-C in a thread the process
    ends here, since a running job thread cannot be stopped (nothing of it is written).
    """
    from bendlab.batch import run_batch, summary_counts

    lines = JobLines(quiet)
    early = list(early)
    n = len(early) + len(jobs)
    for k, oc in enumerate(early, start=1):
        lines(oc, k, n)
    if not jobs:
        return Outcomes(early)

    def report(oc, k, _n):
        lines(oc, len(early) + k, n)

    try:
        return Outcomes(early + run_batch(jobs, seam, on_done=on_done, report=report,
                                          say=lambda m: typer.echo(m, err=True)))
    except KeyboardInterrupt as exc:
        out = Outcomes(early + list(getattr(exc, "outcomes", [])))
        out.interrupted = True
        c = summary_counts(out)
        typer.echo(f"stopped by Ctrl-C: {c['done']} done and written, {c['cancelled']} cancelled, "
                   f"{c['interrupted']} ended, {c['failed']} failed", err=True)
        if seam.kind == "thread" and c["interrupted"]:
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        return out


def finish_batch(outcomes, *, quiet: bool = False) -> None:
    """The closing line; exit 1 when any job failed (the others' files are written)."""
    from bendlab.batch import summary_counts

    c = summary_counts(outcomes)
    failed = [oc for oc in outcomes if oc.state != "done"]
    if not quiet:
        typer.echo(f"{len(outcomes)} jobs: {c['done']} done, {c['failed']} failed", err=True)
        for oc in failed:
            typer.echo(f"  failed: {oc.name}: {oc.error}", err=True)
    if getattr(outcomes, "interrupted", False):
        raise typer.Exit(EXIT_INTERRUPTED)
    if failed:
        raise typer.Exit(EXIT_FAILED)
