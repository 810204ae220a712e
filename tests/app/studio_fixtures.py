"""Shared pieces of the studio tests: a workspace with the 5k Armadillo, a trained model, a live server."""

from __future__ import annotations

import functools
import shutil
import socket
import threading
import time
import warnings
from pathlib import Path

with warnings.catch_warnings():
    # starlette 1.x announces a move of its test client to httpx2; the httpx one works as is
    # (tests/app/test_service.py)
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
    from fastapi.testclient import TestClient  # noqa: F401  (re-exported for the studio tests)

MESHES = Path(__file__).resolve().parents[1] / "data" / "meshes"


@functools.lru_cache(maxsize=None)
def _model_document() -> str:
    import design.models
    from design.models import simulate_campaign

    sim = simulate_campaign(seed=0)
    model = design.models.train(sim.frame, sim.metadata, method="elastica", seed=0, cross_validated=False)
    from design.models.modelfile import model_document
    import json

    return json.dumps(model_document(model), indent=1)


def write_model(folder: Path, name: str = "tpu-sim") -> Path:
    """A real elastica model (trained on a simulated 45-tube campaign) as ``folder/<name>.json``."""
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.json"
    p.write_text(_model_document())
    return p


def make_workspace(root: Path) -> tuple[Path, Path]:
    """(workspace with armadillo_5k.obj and hand_10k.obj, models folder with one model)."""
    ws = root / "studio"
    ws.mkdir(parents=True, exist_ok=True)
    for name in ("armadillo_5k.obj",):
        shutil.copy(MESHES / name, ws / name)
    models = root / "models"
    write_model(models)
    return ws, models


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """The service app under uvicorn in a thread on a free loopback port (real HTTP and WebSocket)."""

    def __init__(self, app):
        import uvicorn

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                                    ws="websockets-sansio"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(timeout=10)


def wait_job(client, job_id: str, *, timeout_s: float = 240.0, headers=None) -> dict:
    """Poll a job until it ends; returns its last state (fails the test on timeout)."""
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        st = client.get(f"/studio/api/jobs/{job_id}", headers=headers or {}).json()
        seen.append((st["stage"], st["progress"]))
        if st["state"] not in ("queued", "running"):
            st["seen"] = seen
            return st
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still running after {timeout_s} s: {seen[-3:]}")
