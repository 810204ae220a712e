"""What `campaign run` and `calibrate` share around a run on the rig: the console and its progress, the
operator's prompts, Ctrl-C, the bench page's live file and controls, and the exit codes of a run's errors."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bendlab.commands.common import EXIT_BAD_INPUT, EXIT_DEVICE, EXIT_FAILED, fail
from bendlab.console import RichReporter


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

    from bendlab.commands.dataset import operator_prompts, say_on_failure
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
