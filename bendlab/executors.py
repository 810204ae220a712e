"""The one seam for batch work: a :class:`concurrent.futures.Executor`, local or a Dask cluster.

Every batch command (``hollow``, ``design-tube``, ``verify``, ``models compare``, ``train``) and the studio's
hollowing jobs get their executor from :func:`open_executor`, and hand it work as ``executor.submit(fn,
*args)`` with a module-level ``fn`` and picklable arguments (meshes, fields, models, pixels: never a path a
worker would have to open).  What the seam can be:

``local``
    A pool of processes sized to the cores (spawned, so they share no threads or locks with the caller), or
    one thread in this process when there is only one job or one core: nothing to gain from a pool, and
    nothing to pickle.  ``local:N`` asks for N processes.
``dask://HOST:PORT`` (or ``tcp://``, ``tls://``)
    A Dask cluster, through ``distributed.Client(address).get_executor()``.  The scheduler reruns a task on
    another worker when its worker dies (distributed's ``allowed-failures``, 3 by default); a task whose
    workers keep dying fails with ``KilledWorker``, which the batch reports as that job's failure.

Which one: the ``--executor`` option, else the ``BENDLAB_EXECUTOR`` environment variable, else the
``[executor]`` table of a TOML file given by ``--executor-config`` (:class:`ExecutorConfig`: the address,
the local pool's size, the connect timeout and the TLS files), else ``local``.  docs/scale.md says how to
start a cluster.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing as mp
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from pydantic import Field

from confkit import ConfigError, Strict, load

log = logging.getLogger(__name__)

ENV = "BENDLAB_EXECUTOR"
_DASK_SCHEMES = ("dask://", "tcp://", "tls://")


class TLSFiles(Strict):
    """Client-side TLS for a cluster that leaves one host (PEM files; docs/scale.md shows how to make them)."""

    ca_file: str
    cert_file: str
    key_file: str


class ExecutorConfig(Strict):
    """The ``[executor]`` table of an executor config file."""

    address: str = "local"
    #: processes of the local pool; 0: one per core
    local_workers: int = Field(0, ge=0, le=256)
    #: how long to wait for the scheduler and its first worker
    connect_timeout_s: float = Field(10.0, gt=0, le=600)
    tls: TLSFiles | None = None


class ExecutorFile(Strict):
    executor: ExecutorConfig = ExecutorConfig()


def cores() -> int:
    """CPU cores this process may use (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def resolve_config(executor: str | None, config_path: Path | None = None) -> ExecutorConfig:
    """The executor asked for: ``--executor``, else ``$BENDLAB_EXECUTOR``, else the config file, else local.

    Raises ConfigError naming the file or the value when it is not one of the forms this module takes.
    """
    cfg = load(ExecutorFile, config_path).executor if config_path is not None else ExecutorConfig()
    address = executor or os.environ.get(ENV) or cfg.address
    parse_address(address)  # refuse a bad address before anything starts
    return cfg.model_copy(update={"address": address})


def parse_address(address: str) -> tuple[str, str | int | None]:
    """("local", N or None) or ("dask", "tcp://HOST:PORT" / "tls://HOST:PORT")."""
    a = address.strip()
    if a == "local":
        return "local", None
    if a.startswith("local:"):
        try:
            n = int(a.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"executor {address!r}: local:N needs a whole number of processes N >= 1")
        return "local", n
    if a.startswith(_DASK_SCHEMES):
        scheme, rest = a.split("://", 1)
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"executor {address!r}: a cluster is given as dask://HOST:PORT (the scheduler's "
                              "address, port 8786 by default), or tls://HOST:PORT")
        return "dask", f"{'tcp' if scheme == 'dask' else scheme}://{rest}"
    raise ConfigError(f"executor {address!r} is not one of: local, local:N, dask://HOST:PORT, tls://HOST:PORT")


def _init_pool_process() -> None:
    # a pool process lets its job finish on Ctrl-C: the coordinator decides what stops (run_batch)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one job per core already: a BLAS thread pool per process would only fight the other jobs for the
    # cores (set before numpy loads in the job; an explicit setting of the user's is kept)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


@dataclass
class Seam:
    """An open executor and what the batch needs to know about it.

    Attributes
    ----------
    executor : concurrent.futures.Executor
    kind : str
        "thread" (one job at a time in this process), "process" (a local pool) or "dask".
    slots : int
        Jobs that run at once.
    description : str
        For the console: what runs the jobs.
    """

    executor: cf.Executor
    kind: str
    slots: int
    description: str
    client: object = None

    @property
    def in_process(self) -> bool:
        """True when jobs run in this process (a progress callback can be handed to them)."""
        return self.kind == "thread"

    def cancel_all(self) -> None:
        """Stop at once: cancel what is queued and end what runs (a second Ctrl-C)."""
        if self.kind == "process":
            procs = list((getattr(self.executor, "_processes", None) or {}).values())
            self.executor.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # the pool ignores SIGINT; end its jobs the hard way
                with contextlib.suppress(Exception):
                    p.kill()
        elif self.kind == "dask":
            self.executor.shutdown(wait=False)  # cancels the cluster's tasks of ours
        else:
            self.executor.shutdown(wait=False, cancel_futures=True)


def _worker_software():
    from recordkit import software_version

    return software_version()


@contextlib.contextmanager
def open_executor(config: ExecutorConfig | str = "local", *, n_jobs: int | None = None,
                  local_in_process: bool = False) -> Iterator[Seam]:
    """Open the executor of ``config`` (an :class:`ExecutorConfig` or an address) for ``n_jobs`` jobs.

    Parameters
    ----------
    config : ExecutorConfig or str
    n_jobs : int, optional
        How many jobs the batch has; a local batch of one job (or a machine of one core) runs in one thread
        of this process, and a pool is never larger than the batch.  None: as many as there are cores.
    local_in_process : bool
        Plain ``local`` (no ``:N``, no ``local_workers``) runs in this process: for work whose jobs take less
        than a spawned process needs to start (about 1.3 s of imports), such as the folds of ``train``.

    Yields
    ------
    Seam

    Raises
    ------
    ConfigError
        A bad address, a cluster that cannot be reached or has no worker, or one whose workers run other
        software than this process (their results would not be this version's).
    """
    if isinstance(config, str):
        config = ExecutorConfig(address=config)
    kind, arg = parse_address(config.address)
    if kind == "local":
        want = int(arg) if arg else (config.local_workers or (1 if local_in_process else cores()))
        size = max(1, min(want, n_jobs if n_jobs is not None else want))
        if size == 1:
            ex = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="bendlab-job")
            seam = Seam(ex, "thread", 1, "one job at a time in this process")
        else:
            ex = cf.ProcessPoolExecutor(max_workers=size, mp_context=mp.get_context("spawn"),
                                        initializer=_init_pool_process)
            seam = Seam(ex, "process", size, f"a local pool of {size} processes")
        try:
            yield seam
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
        return
    yield from _dask(config, str(arg))


def _dask(config: ExecutorConfig, address: str):
    try:
        from distributed import Client
    except ImportError as exc:  # the package is a dependency; this is a broken install
        raise ConfigError(f"executor {config.address!r} needs the 'distributed' package ({exc})") from None
    security = None
    if address.startswith("tls://"):
        if config.tls is None:
            raise ConfigError(f"executor {config.address!r}: a TLS cluster needs [executor.tls] ca_file, "
                              "cert_file and key_file in the --executor-config file (docs/scale.md)")
        from distributed.security import Security

        for key in ("ca_file", "cert_file", "key_file"):
            if not Path(getattr(config.tls, key)).is_file():
                raise ConfigError(f"executor.tls.{key}: {getattr(config.tls, key)} is not a file")
        security = Security(tls_ca_file=config.tls.ca_file, tls_client_cert=config.tls.cert_file,
                            tls_client_key=config.tls.key_file, require_encryption=True)
    timeout = config.connect_timeout_s
    try:
        client = Client(address, timeout=f"{timeout}s", security=security, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({exc}); start "
                          "one with `dask scheduler` and workers with `dask worker` (docs/scale.md), or use "
                          "--executor local") from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError):
            raise ConfigError(f"the Dask scheduler at {address} has no worker (waited {timeout:g} s): start "
                              f"one with `dask worker {address}`") from None
        ours = _worker_software()
        theirs = client.run(_worker_software)
        other = {w: v for w, v in theirs.items() if v != ours}
        if other:
            raise ConfigError(f"Dask workers run other software than this process ({ours}): "
                              + "; ".join(f"{w}: {v}" for w, v in sorted(other.items()))
                              + ". Install the same bendlab on every worker (docs/scale.md)")
        threads = sum(client.nthreads().values())
        # pure=False: two equal jobs (the same mesh twice) are two jobs, and no argument is hashed
        ex = client.get_executor(pure=False)
        yield Seam(ex, "dask", max(1, threads),
                   f"the Dask cluster at {address} ({len(theirs)} worker{'s' * (len(theirs) != 1)}, {threads} threads)", client)
    finally:
        client.close()
