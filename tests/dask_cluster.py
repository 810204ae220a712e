"""A real Dask cluster on 127.0.0.1 for the tests: ``dask scheduler`` and ``dask worker`` processes.

The same commands docs/scale.md gives a lab, run with this interpreter (``python -m dask ...``), so the
workers import this checkout of bendlab as a lab's workers import their install.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """A scheduler and ``n_workers`` single-threaded workers (named w1, w2, ...) as child processes.

    ``nanny=False`` makes a killed worker stay dead, as a machine that is switched off does (with a nanny,
    the nanny would start a new one).
    """

    def __init__(self, n_workers: int = 2, *, nanny: bool = True, log_dir: Path | None = None, tls=None,
                 nthreads: int = 1, extra_path: Path | None = None):
        self.n_workers = n_workers
        #: threads per worker process: 1 as docs/scale.md advises, more as a lab may start them anyway
        self.nthreads = nthreads
        #: a folder put first on the workers' (and scheduler's) PYTHONPATH, e.g. with a sitecustomize.py
        self.extra_path = extra_path
        self.nanny = nanny
        self.port = free_port()
        #: (ca_file, cert_file, key_file): every party speaks TLS with these (docs/scale.md)
        self.tls = tls
        self.address = f"{'tls' if tls else 'tcp'}://127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.scheduler = None
        self.workers: dict[str, subprocess.Popen] = {}

    def _spawn(self, args, name):
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        path = [str(p) for p in (self.extra_path, ROOT) if p is not None]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([*path, os.environ.get("PYTHONPATH", "")]))
        # own process group: a test's Ctrl-C to a CLI never reaches the cluster
        return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=ROOT, env=env, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)

    def __enter__(self):
        self.scheduler = self._spawn(["scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                      "--no-dashboard", *self._tls_args(), *(["--protocol", "tls"] if self.tls else [])],
                                     "scheduler")
        self._wait_port()
        for k in range(1, self.n_workers + 1):
            self.start_worker(f"w{k}")
        self.wait_workers(self.n_workers)
        return self

    def start_worker(self, name: str) -> None:
        args = ["worker", self.address, "--nthreads", str(self.nthreads), "--nworkers", "1", "--name", name, "--no-dashboard",
                "--memory-limit", "0"]
        if not self.nanny:
            args.append("--no-nanny")
        args += self._tls_args()
        self.workers[name] = self._spawn(args, name)

    def _tls_args(self):
        if not self.tls:
            return []
        ca, cert, key = self.tls
        return ["--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]

    def _wait_port(self, timeout: float = 60.0) -> None:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.scheduler.poll() is not None:
                raise RuntimeError(f"the dask scheduler exited with {self.scheduler.returncode}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.2)
        raise RuntimeError(f"the dask scheduler did not listen on {self.port} within {timeout:g} s")

    def client(self):
        from distributed import Client

        security = None
        if self.tls:
            from distributed.security import Security

            ca, cert, key = self.tls
            security = Security(tls_ca_file=str(ca), tls_client_cert=str(cert), tls_client_key=str(key),
                                require_encryption=True)
        return Client(self.address, timeout="30s", set_as_default=False, security=security)

    def wait_workers(self, n: int, timeout: float = 90.0) -> None:
        with self.client() as c:
            c.wait_for_workers(n, timeout=timeout)

    def kill(self, name: str) -> None:
        """SIGKILL a worker (and its nanny): it gets no chance to say goodbye."""
        proc = self.workers[name]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)

    def __exit__(self, *exc):
        for proc in [*self.workers.values(), self.scheduler]:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in [*self.workers.values(), self.scheduler]:
            if proc is None:
                continue
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        return False
