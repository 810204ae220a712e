"""What `campaign run` and `calibrate` share around a run on the rig: the console and its progress, the
operator's prompts, Ctrl-C, the bench page's live file and controls, and the exit codes of a run's errors."""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import typer

from bendlab.commands.common import EXIT_BAD_INPUT, EXIT_DEVICE, EXIT_FAILED, fail
from bendlab.console import RichReporter

# the options of a run on the rig, the same for `campaign run` and `calibrate`
OVERRIDES_OPTION = typer.Option([], "--set", help="Override a rig config key: KEY=VALUE (repeatable).")
ON_FAILURE_OPTION = typer.Option(None, "--on-failure", help="After a failed test: retry, skip or ask "
                                 "(default: ask at a terminal, else retry).")
MAX_ATTEMPTS_OPTION = typer.Option(3, "--max-attempts", help="Tests per sample before it is left failed.")
OPERATOR_OPTION = typer.Option("", "--operator", help="Who runs the campaign (default: the login name).")
PRINTER_OPTION = typer.Option("", "--printer", help="Printer the tubes came from.")


def on_failure_policy(given: str | None) -> tuple[str, str]:
    """The ``--on-failure`` policy to use and why: as given (``ask`` refused without a terminal), else ``ask``
    at a terminal and ``retry`` when stdin is not one (a script, a service, CI: nobody to ask)."""
    if given is None:
        if sys.stdin.isatty():
            return "ask", "the default at a terminal"
        return "retry", "the default when stdin is not a terminal"
    if given not in ("retry", "skip", "ask"):
        fail(f"--on-failure {given!r}: use retry, skip or ask")
    if given == "ask" and not sys.stdin.isatty():
        fail("--on-failure ask needs a terminal; pass --on-failure retry or --on-failure skip")
    return given, "given"


def say_on_failure(console, policy: str, why: str) -> None:
    """The policy as one line of the run's log on the console (stderr) and in the logging records."""
    import logging

    console.print(f"on failure: {policy} ({why})", highlight=False)
    logging.getLogger("bendlab.campaign").info("on failure: %s (%s)", policy, why)


def operator_prompts(reporter: RichReporter):
    """The ``ask`` and ``insert`` callbacks of :func:`bendlab.campaign.run_campaign` at a terminal: prompts on
    stderr, around ``reporter``'s progress bar; an unanswered prompt raises ``OperatorAbort``."""
    from bendlab.campaign import OperatorAbort

    def prompt(text, **kwargs):
        # typer turns end of input (stdin at EOF, not a terminal) and Ctrl-C at the prompt into Abort; an
        # unanswered prompt must stop the campaign as the operator's, not be stored as a failed test
        try:  # on stderr, with the progress bar: stdout is the summary (JSON with --json)
            return typer.prompt(text, err=True, **kwargs)
        except (typer.Abort, EOFError, KeyboardInterrupt):
            raise OperatorAbort("the operator prompt got no answer (stdin is not a terminal / end of input): "
                                "run the campaign at a terminal, or give it one line on stdin per prompt") from None

    def ask(sample, entry):
        reporter.progress.stop()
        answer = prompt(f"{entry.test_id} {entry.status}: {entry.reason}\nretry, skip or stop?", default="retry")
        reporter.progress.start()
        return answer if answer in ("retry", "skip", "stop") else "stop"

    def insert(sample):
        reporter.progress.stop()
        prompt(f"insert {sample.sample_id} (D {sample.diameter_mm:g} mm, t {sample.thickness_mm:g} mm, "
               f"{sample.length_mm:g} mm long) and press Enter", default="", show_default=False)
        reporter.progress.start()

    return ask, insert


@dataclass
class RunControls:
    """Give ``reporter``, ``stop``, ``ask`` and ``insert`` to the run; set ``summary`` when it returns (the
    live file's end line carries it)."""

    console: object
    reporter: object  # the console's progress and the bench page's live file
    stop: threading.Event
    ask: object
    insert: object
    summary: object = None


@contextmanager
def run_controls(campaign_path, config, *, on_failure: str, on_failure_why: str, max_attempts: int,
                 stop_note: str, errors=()):
    """The controls of one run (see :class:`RunControls`), and its errors turned into exit codes.

    Ctrl-C once sets ``stop`` (the test in flight aborts, the vise retracts) and prints ``stop_note``; twice
    quits at once.  Leaving the block closes the console's progress and the live file, whatever the end.
    ``errors``: more exception types that mean bad input (exit 2).
    """
    from rich.console import Console

    from bendlab.live import TeeReporter, live_run_context, unless_stopped
    from confkit import ConfigError
    from dataset import CampaignError
    from rig.session import RigConnectError

    console = Console(stderr=True)
    say_on_failure(console, on_failure, on_failure_why)
    progress = RichReporter(console)
    stop = threading.Event()

    def on_sigint(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        console.print(f"[yellow]{stop_note} (Ctrl-C again to quit at once)[/yellow]")

    ask, insert = operator_prompts(progress)
    # the bench page (/bench of `bendlab serve --data`): a live view beside the campaign, and pause / resume /
    # abort from it (abort sets `stop`, as Ctrl-C does); see bendlab.live
    live, close_live = live_run_context(Path(campaign_path), stop, rig_config=config, max_attempts=max_attempts,
                                        notice=lambda text: console.print(f"[yellow]{text}[/yellow]"))
    controls = RunControls(console, TeeReporter(progress, live), stop, ask,
                           None if config.sim is not None else unless_stopped(insert, stop))
    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield controls
    except KeyboardInterrupt:
        progress.close()
        fail(f"stopped at once; run the same command to resume {campaign_path}", EXIT_FAILED)
    except RigConnectError as exc:  # a ConfigError too, so first
        progress.close()
        fail(str(exc), EXIT_DEVICE)
    except (CampaignError, ConfigError, *errors) as exc:
        progress.close()
        fail(str(exc), EXIT_BAD_INPUT)
    finally:
        signal.signal(signal.SIGINT, previous)
        close_live(controls.summary)
    progress.close()
