"""Long studio work (a skeleton, a hollowing, a tube's files) in a child process, one job at a time.

A job runs a module-level function ``fn(params, outdir, progress) -> dict`` in a process of its own (spawned,
so it shares no threads or locks with the server), which is what makes cancel real: the process is killed,
where a thread deep in a C++ library could not be stopped.  The child reports ``progress(stage, fraction,
message)`` through a queue; a thread of the server turns the queue into the job's state.  One job at a
time per workspace: a second submit is answered 409 naming the running one, since hollowing holds a few
GB at fine grids and two would only slow each other down on a lab PC.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import HTTPException

log = logging.getLogger(__name__)

#: Finished jobs kept in memory (their files stay in the workspace).
KEEP_FINISHED = 50


@dataclass
class Job:
    id: str
    kind: str
    outdir: Path
    state: str = "queued"  # queued | running | done | failed | cancelled
    stage: str = "queued"
    progress: float = 0.0
    message: str = ""
    result: dict | None = None
    error: str | None = None
    started: float = field(default_factory=time.time)
    finished: float | None = None
    _process: object = None

    @property
    def active(self) -> bool:
        return self.state in ("queued", "running")

    def to_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "state": self.state, "stage": self.stage,
                "progress": round(float(self.progress), 4), "message": self.message, "result": self.result,
                "error": self.error, "elapsed_s": round((self.finished or time.time()) - self.started, 2)}


class _Progress:
    """The child's side: ``progress(stage, fraction, message='')`` puts a message on the queue."""

    def __init__(self, queue):
        self.queue = queue

    def __call__(self, stage: str, fraction: float, message: str = "") -> None:
        self.queue.put(("progress", str(stage), float(fraction), str(message)))


def _child(fn, params, outdir, queue):
    try:
        result = fn(params, Path(outdir), _Progress(queue))
        queue.put(("done", result))
    except Exception as exc:  # the job's failure is its result: said to the client, logged by the parent
        queue.put(("failed", f"{type(exc).__name__}: {exc}" if not isinstance(exc, ValueError) else str(exc),
                   traceback.format_exc()))


class JobRunner:
    """Runs jobs for one workspace, one at a time; ``root`` holds one folder per job."""

    def __init__(self, root):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._ctx = mp.get_context("spawn")

    def running(self) -> Job | None:
        with self._lock:
            return next((j for j in self._jobs.values() if j.active), None)

    def submit(self, kind: str, fn, params: dict, *, prepare=None) -> Job:
        """Start ``fn(params, outdir, progress)`` in a child process; 409 while another job runs.

        ``prepare(outdir)``, if given, runs first in the server (to write input files the child reads).
        """
        with self._lock:
            busy = next((j for j in self._jobs.values() if j.active), None)
            if busy is not None:
                raise HTTPException(409, f"another job ({busy.kind} {busy.id}, {busy.stage}, "
                                         f"{100 * busy.progress:.0f} %) is running in this workspace: wait for it "
                                         f"or cancel it (DELETE /studio/api/jobs/{busy.id})")
            job = Job(id=uuid.uuid4().hex[:12], kind=kind, outdir=self.root)
            job.outdir = self.root / job.id
            job.outdir.mkdir(parents=True)
            self._jobs[job.id] = job
            self._trim()
        try:
            if prepare is not None:
                prepare(job.outdir)
            queue = self._ctx.Queue()
            # daemon: multiprocessing kills the child when the server exits, so no job outlives it
            proc = self._ctx.Process(target=_child, args=(fn, params, str(job.outdir), queue), daemon=True,
                                     name=f"bendlab-job-{kind}-{job.id}")
            proc.start()
        except Exception as exc:
            job.state, job.error, job.finished = "failed", f"could not start the job: {exc}", time.time()
            raise
        job._process = proc
        job.state, job.stage, job.message = "running", "starting", "starting a worker process"
        threading.Thread(target=self._watch, args=(job, proc, queue), daemon=True,
                         name=f"watch-{job.id}").start()
        log.info("job %s (%s) started", job.id, kind)
        return job

    def get(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no job {job_id!r} (jobs are kept while the service runs)")
        return job

    def cancel(self, job_id: str) -> Job:
        job = self.get(job_id)
        if job.active:
            job.state, job.stage, job.message = "cancelled", "cancelled", "cancelled by the user"
            job.finished = time.time()
            proc = job._process
            if proc is not None and proc.is_alive():
                proc.kill()
            log.info("job %s (%s) cancelled", job.id, job.kind)
        return job

    def _watch(self, job: Job, proc, queue) -> None:
        import queue as queue_mod

        while True:
            try:
                msg = queue.get(timeout=0.2)
            except queue_mod.Empty:
                if not proc.is_alive():
                    # the child can die between its last put and our read: drain once more
                    try:
                        msg = queue.get(timeout=0.5)
                    except queue_mod.Empty:
                        if job.active:
                            job.state, job.finished = "failed", time.time()
                            job.error = f"the worker process ended unexpectedly (exit code {proc.exitcode})"
                            log.error("job %s: %s", job.id, job.error)
                        return
                else:
                    continue
            if job.state == "cancelled":
                return
            kind = msg[0]
            if kind == "progress":
                _, job.stage, job.progress, job.message = msg
            elif kind == "done":
                job.result, job.progress, job.stage, job.state = msg[1], 1.0, "done", "done"
                job.finished = time.time()
                log.info("job %s (%s) done in %.1f s", job.id, job.kind, job.finished - job.started)
                break
            elif kind == "failed":
                job.error, job.state, job.finished = msg[1], "failed", time.time()
                log.error("job %s (%s) failed: %s\n%s", job.id, job.kind, msg[1], msg[2])
                break
        proc.join(timeout=5)

    def _trim(self) -> None:
        done = [j for j in self._jobs.values() if not j.active]
        for j in sorted(done, key=lambda j: j.started)[:max(0, len(done) - KEEP_FINISHED)]:
            del self._jobs[j.id]
