"""Running a batch of jobs through the executor seam (:mod:`bendlab.executors`), as the coordinator.

The coordinator (this process) reads the inputs, submits one job per input, and is the only one to write:
``on_done(job, value)`` runs here as each result comes back, so no worker ever writes a file, and a worker
that dies leaves nothing half-written.  Each job's failure is reported with its input and the others go
on.  Ctrl-C cancels what has not started and lets the running jobs finish and be written; a second Ctrl-C
ends them too.
"""

from __future__ import annotations

import concurrent.futures as cf
from concurrent.futures.process import BrokenProcessPool
import logging
import os
import signal
import socket
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

from bendlab.executors import Seam

log = logging.getLogger(__name__)


@dataclass
class Job:
    """One unit of batch work: ``fn(*args, **kwargs)`` where it runs, named by its input for the user."""

    name: str
    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    #: what the coordinator keeps for writing the result (never sent)
    context: dict = field(default_factory=dict)


@dataclass
class Outcome:
    """What became of one job.

    ``state`` is "done", "failed" (``error`` says why), "cancelled" (never started) or "interrupted" (was
    running at the second Ctrl-C).  ``seconds`` is the job's own time where it ran, ``where`` the host and
    process that ran it, ``written`` what ``on_done`` returned (the files it wrote, for the summary).
    """

    name: str
    state: str
    seconds: float | None = None
    where: str | None = None
    error: str | None = None
    written: Any = None
    #: the failure is the input's (the library raised ValueError: a mesh, a wall, a photo it refuses)
    bad_input: bool = False

    def to_json_dict(self) -> dict:
        return {"name": self.name, "state": self.state, "seconds": self.seconds, "where": self.where,
                "error": self.error}


def _call(fn, args, kwargs):
    """What travels: the job itself, timed where it runs, with where that is."""
    t0 = time.perf_counter()
    value = fn(*args, **kwargs)
    return value, time.perf_counter() - t0, f"{socket.gethostname()} pid {os.getpid()}"


def _reason(exc: BaseException) -> str:
    # the library's own errors say what is wrong in words; anything else also names its type
    if isinstance(exc, ValueError):
        return str(exc)
    name = type(exc).__name__
    if name == "KilledWorker":
        return f"the Dask workers running it died ({exc})"
    if isinstance(exc, BrokenProcessPool):
        return "a pool process died while running it (killed, or out of memory)"
    return f"{name}: {exc}"


def run_batch(jobs: list[Job], seam: Seam, *, on_done: Callable[[Job, Any], Any] | None = None,
              report: Callable[[Outcome, int, int], None] | None = None,
              say: Callable[[str], None] = log.warning) -> list[Outcome]:
    """Run ``jobs`` on ``seam``; call ``on_done(job, value)`` here for each success, in completion order.

    Parameters
    ----------
    jobs : list of Job
    seam : Seam
        From :func:`bendlab.executors.open_executor`.
    on_done : callable, optional
        Writes a result; what it returns goes into the outcome's ``written``.  An exception in it fails
        that job (with the reason), not the batch.
    report : callable(outcome, k, n), optional
        Called as each job ends (k of n ended so far), for the console.
    say : callable(str)
        Messages about Ctrl-C.

    Returns
    -------
    list of Outcome
        In the order of ``jobs``.

    Raises
    ------
    KeyboardInterrupt
        After a Ctrl-C, once the running jobs have ended (and been written) or been ended; the outcomes so
        far are on the exception's ``outcomes`` attribute.
    """
    return _Batch(jobs, seam, on_done, report, say).run()


class _Batch:
    """The coordinator's loop (see :func:`run_batch`)."""

    def __init__(self, jobs, seam, on_done, report, say):
        self.jobs, self.seam, self.on_done, self.report, self.say = jobs, seam, on_done, report, say
        self.outcomes: dict[int, Outcome] = {}
        self.pending: dict[cf.Future, int] = {}
        self.queue = list(range(len(jobs)))
        # as many in flight as can run: the rest wait here, so a Ctrl-C cancels exactly what has not started
        # (a Dask task cancelled through its concurrent future is cancelled even while it runs)
        self.window = max(1, seam.slots)
        self.interrupts = 0
        self.writing = False
        self.deferred = 0

    def run(self) -> list[Outcome]:
        old = None
        if threading.current_thread() is threading.main_thread():
            old = signal.signal(signal.SIGINT, self._on_sigint)
        try:
            self._loop()
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old)
        result = [self.outcomes[i] for i in range(len(self.jobs)) if i in self.outcomes]
        if self.interrupts:
            exc = KeyboardInterrupt()
            exc.outcomes = result
            raise exc
        return result

    def _on_sigint(self, signum, frame):
        # a Ctrl-C while a result is being written waits until it is written (nothing recorded is lost)
        if self.writing:
            self.deferred += 1
        else:
            raise KeyboardInterrupt

    def _finish(self, i: int, oc: Outcome) -> None:
        self.outcomes[i] = oc
        if self.report is not None:
            self.report(oc, len(self.outcomes), len(self.jobs))

    def _top_up(self) -> None:
        while self.queue and len(self.pending) < self.window and not self.interrupts:
            i = self.queue.pop(0)
            jb = self.jobs[i]
            self.pending[self.seam.executor.submit(_call, jb.fn, jb.args, jb.kwargs)] = i

    def _loop(self) -> None:
        self._top_up()
        while self.pending:
            try:
                done, _ = cf.wait(list(self.pending), timeout=0.5, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    self._collect(fut)
                self._top_up()
            except KeyboardInterrupt:
                self.interrupts += 1
                if self.interrupts == 1:
                    self._cancel_queued()
                else:
                    self._end_running()
                    return

    def _cancel_queued(self) -> None:
        for i in self.queue:
            self._finish(i, Outcome(self.jobs[i].name, "cancelled", error="cancelled before it started (Ctrl-C)"))
        self.queue.clear()
        if self.seam.kind != "dask":
            for fut in list(self.pending):
                if fut.cancel():  # a pool's future cancels only before it starts
                    self._collect(fut)
        self.say(f"Ctrl-C: cancelled the jobs not started; waiting for the {len(self.pending)} running to "
                 "finish and be written (Ctrl-C again to end them now)")

    def _end_running(self) -> None:
        self.seam.cancel_all()
        for fut, i in list(self.pending.items()):
            if not fut.done() or fut.cancelled():
                self.pending.pop(fut)
                self._finish(i, Outcome(self.jobs[i].name, "interrupted", error="ended by a second Ctrl-C"))
        for fut in list(self.pending):
            self._collect(fut)

    def _collect(self, fut: cf.Future) -> None:
        self.writing = True
        try:
            self._outcome(fut)
        finally:
            self.writing = False
        if self.deferred:
            self.deferred -= 1
            raise KeyboardInterrupt

    def _outcome(self, fut: cf.Future) -> None:
        i = self.pending.pop(fut)
        jb = self.jobs[i]
        if fut.cancelled():
            self._finish(i, Outcome(jb.name, "cancelled", error="cancelled before it started (Ctrl-C)"))
            return
        exc = fut.exception()
        if exc is not None:
            log.debug("job %s failed:\n%s", jb.name, "".join(traceback.format_exception(exc)))
            self._finish(i, Outcome(jb.name, "failed", error=_reason(exc), bad_input=isinstance(exc, ValueError)))
            return
        value, seconds, where = fut.result()
        oc = Outcome(jb.name, "done", seconds=seconds, where=where)
        if self.on_done is not None:
            try:
                oc.written = self.on_done(jb, value)
            except Exception as e:  # a result that cannot be written fails its job, not the batch
                log.debug("writing %s failed:\n%s", jb.name, traceback.format_exc())
                oc.state, oc.error = "failed", f"the result could not be written: {_reason(e)}"
        self._finish(i, oc)


def summary_counts(outcomes: list[Outcome]) -> dict:
    """Jobs per state, for the summary line and the JSON."""
    out = {"done": 0, "failed": 0, "cancelled": 0, "interrupted": 0}
    for oc in outcomes:
        out[oc.state] = out.get(oc.state, 0) + 1
    return out
