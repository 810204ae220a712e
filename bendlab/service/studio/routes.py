"""The design studio's routes: pages, static files, the REST API and the field WebSocket (docs/studio.md).

The server keeps one :class:`design.studio.DesignSession` per opened mesh (the factorized Laplacian of its
thickness field among it), so a drag costs one model evaluation and one back-substitution; the answer goes
back over the socket as a binary frame.  Skeletons and hollowing run as jobs in child processes.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fastapi import Body, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from bendlab.service.static import static_file
from bendlab.service.studio import work
from bendlab.service.studio.jobs import JobRunner
from bendlab.service.studio.workspace import ModelShelf, Workspace, checked_id

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
GRIDS = (64, 96, 128, 192, 256, 384)
#: As `bendlab hollow`: a 120 mm part's 1 mm walls need two cells of 0.5 mm, grid 241 or finer
DEFAULT_GRID = 256
#: Sessions kept in memory (each holds its mesh and a factorized Laplacian: ~50 MB for 43k triangles).
MAX_SESSIONS = 4
_RESULT_FILES = {"hollowed.stl": "model/stl", "hollowed.3mf": "model/3mf", "hollowed.bin": "application/octet-stream",
                 "design.json": "application/json", "report.json": "application/json",
                 "tube.stl": "model/stl", "thickness.png": "image/png"}


@dataclass
class _Open:
    """An opened mesh: its session and where it came from."""

    sid: str
    mesh_id: str
    name: str
    path: Path
    scale_to_mm: float | None
    scale: float
    session: object  # design.studio.DesignSession
    describe_cache: bytes | None = None


class Studio:
    """State shared by the studio's routes: the workspace, the models, the jobs and the open sessions."""

    def __init__(self, workspace: Workspace, models: ModelShelf, *, executor: str = "local"):
        self.ws = workspace
        self.models = models
        self.executor = executor
        self.jobs = JobRunner(workspace.private / "jobs")
        self._sessions: OrderedDict[str, _Open] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[str, threading.Lock] = {}
        self._update_lock = threading.Lock()

    # --- sessions --------------------------------------------------------------------------------------
    def load(self, mesh_id: str, scale_to_mm):
        """(mesh, load report, entry) of a workspace mesh, or 422 with the reasons `bendlab hollow` gives."""
        from design.meshio import MeshError

        entry = self.ws.mesh(mesh_id)
        scale_to = entry.scale_to_mm if scale_to_mm is None else float(scale_to_mm)
        if scale_to is not None and not (1.0 <= scale_to <= 2000.0):
            raise HTTPException(400, f"scale_to_mm {scale_to:g} refused: give 1-2000 mm (the longest side)")
        cached = self.ws.checked_mesh(entry.path, scale_to)
        if cached is not None:
            return *cached, entry, scale_to
        try:
            mesh, rep = work.load_scaled(entry.path, scale_to, max_triangles=self.ws.max_triangles)
        except MeshError as exc:
            raise MeshRefused(entry, exc) from None
        self.ws.keep_checked_mesh(entry.path, scale_to, mesh, rep)
        return mesh, rep, entry, scale_to

    def open(self, mesh_id: str, scale_to_mm) -> dict:
        from design.skeleton import load_skeleton
        from design.studio import mesh_sha256

        mesh, rep, entry, scale_to = self.load(mesh_id, scale_to_mm)
        sha = mesh_sha256(mesh)
        sid = sha[:16]
        with self._lock:
            if sid in self._sessions:
                self._sessions.move_to_end(sid)
                return {"session": sid, "job": None}
        cache = self.ws.skeleton_path(sha)
        if not cache.is_file():
            job = self.jobs.submit("skeleton", work.skeleton_job,
                                   {"path": str(entry.path), "scale_to_mm": scale_to, "cache": str(cache),
                                    "max_triangles": self.ws.max_triangles})
            return {"session": sid, "job": job.id}
        self._build(sid, mesh, load_skeleton(cache), entry, scale_to, rep)
        return {"session": sid, "job": None}

    def _build(self, sid, mesh, skel, entry, scale_to, rep) -> _Open:
        from design.studio import DesignSession

        lock = self._building.setdefault(sid, threading.Lock())
        with lock:
            with self._lock:
                if sid in self._sessions:
                    return self._sessions[sid]
            try:
                session = DesignSession(mesh, skel)
            except ValueError as exc:
                raise HTTPException(422, f"mesh {entry.id!r}: its skeleton gives no thickness field ({exc})") from None
            opened = _Open(sid, entry.id, entry.name, entry.path, scale_to, float(rep.get("scale") or 1.0), session)
            with self._lock:
                self._sessions[sid] = opened
                while len(self._sessions) > MAX_SESSIONS:
                    self._sessions.popitem(last=False)
            return opened

    def session(self, sid: str) -> _Open:
        checked_id(sid, "session id")
        with self._lock:
            got = self._sessions.get(sid)
        if got is None:
            raise HTTPException(404, f"no open session {sid!r}: open its mesh first (POST /studio/api/meshes/ID/open)")
        return got

    def find_session(self, mesh_id: str, scale_to_mm) -> dict:
        """Open a mesh whose skeleton job has finished (used by the client after the job, same as open)."""
        return self.open(mesh_id, scale_to_mm)

    # --- updates ---------------------------------------------------------------------------------------
    def parse_update(self, opened: _Open, msg: dict):
        """(model entry, targets, loads, method) from an update message, or 400 naming what is wrong."""
        from design.studio import Load

        if not isinstance(msg, dict):
            raise HTTPException(400, "an update is a JSON object: {seq, model, method, targets, loads}")
        method = msg.get("method", "local")
        if method not in ("local", "load-aware"):
            raise HTTPException(400, f"method {method!r} refused: use 'local' (paper Eq. 13-14) or 'load-aware'")
        model_id = msg.get("model")
        if not model_id:
            raise HTTPException(400, "no model chosen: pick one from GET /studio/api/models")
        model = self.models.get(str(model_id))
        session = opened.session
        raw = msg.get("targets") or {}
        if not isinstance(raw, dict):
            raise HTTPException(400, "targets must map branch index -> list of [x, y, z] points (mm)")
        try:
            changed = {int(k): np.asarray(v, dtype=float) for k, v in raw.items()}
            targets = session.targets_from(changed)
        except (TypeError, ValueError) as exc:
            raise HTTPException(400, f"targets refused: {exc}") from None
        loads = []
        for item in msg.get("loads") or []:
            try:
                loads.append(Load(branch=int(item["branch"]), force_n=np.asarray(item["force_n"], dtype=float)))
            except (KeyError, TypeError, ValueError) as exc:
                raise HTTPException(400, f"load {item!r} refused ({exc}): give {{branch, force_n: [fx, fy, fz]}} in N") from None
        return model, targets, loads, method

    def field(self, opened: _Open, msg: dict):
        model, targets, loads, method = self.parse_update(opened, msg)
        try:
            # one update at a time: the model's warnings are collected with warnings.catch_warnings,
            # which is process-wide state (and one update is a few ms)
            with self._update_lock:
                return opened.session.update(model.model, targets, method=method, loads=loads)
        except ValueError as exc:
            raise HTTPException(400, f"the field cannot be computed: {exc}") from None

    def design(self, opened: _Open, msg: dict, upd=None) -> dict:
        from design.studio import design_document

        model, targets, loads, method = self.parse_update(opened, msg)
        free = msg.get("free_branches")
        free = list(range(len(opened.session.skeleton.branches))) if free is None else [int(b) for b in free]
        doc = design_document(opened.session, mesh_name=opened.name, targets=targets, loads=loads,
                              free_branches=free, model_id=model.id, model=model.model,
                              model_sha256=model.sha256, method=method, field=upd)
        doc["mesh"]["id"] = opened.mesh_id
        doc["mesh"]["scale_to_mm"] = opened.scale_to_mm
        return doc


class MeshRefused(Exception):
    """A mesh `bendlab hollow` would refuse: answered 422 ``{detail, problems, repairable, id}``."""

    def __init__(self, entry, exc, *, prefix=""):
        # the loader names the file by its server path and speaks of CLI flags: say it in the page's terms
        why = str(exc).replace(str(entry.path), entry.name).replace("pass --repair to repair it", "use Repair")
        self.body = {"detail": prefix + why, "problems": exc.problems,
                     "repairable": not prefix and _repairable(exc.problems), "id": entry.id}
        super().__init__(self.body["detail"])


async def _mesh_refused(request, exc: MeshRefused):
    return JSONResponse(exc.body, status_code=422)


def _repairable(problems) -> bool:
    return bool(problems) and not ({"too_large", "unreadable", "empty"} & set(problems or {}))


def _moved(original, repaired) -> dict:
    """How far the repair moved the surface: distances (mm) of the repaired vertices to the original."""
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.asarray(repaired.vertices, float),
                                               np.asarray(original.vertices, float),
                                               np.asarray(original.faces, np.int64))
    d = np.sqrt(d2)
    return {"max": float(d.max()) if len(d) else 0.0, "p95": float(np.percentile(d, 95)) if len(d) else 0.0,
            "moved_vertices": int(np.sum(d > 1e-9 * max(1.0, float(np.ptp(original.vertices))))),
            "units": "mm (in the file's units)"}


def register_studio(app: FastAPI, studio: Studio) -> None:
    """Add the studio's pages and API to ``app``."""
    app.add_exception_handler(MeshRefused, _mesh_refused)
    _page_routes(app)
    _mesh_routes(app, studio)
    _job_routes(app, studio)
    _session_routes(app, studio)
    _socket_route(app, studio)
    from bendlab.service.studio.tube import register_tube_routes

    register_tube_routes(app, models=studio.models, jobs=studio.jobs)


def _static_file(rel: str) -> FileResponse:
    return static_file(STATIC, rel, what="studio")


def _page_routes(app: FastAPI) -> None:
    @app.api_route("/studio", methods=["GET", "HEAD"], include_in_schema=False)
    def studio_page():
        return _static_file("studio.html")

    @app.api_route("/studio/tube", methods=["GET", "HEAD"], include_in_schema=False)
    def tube_page():
        return _static_file("tube.html")

    @app.api_route("/studio/static/{rel:path}", methods=["GET", "HEAD"], include_in_schema=False)
    def static(rel: str):
        return _static_file(rel)


def _mesh_routes(app: FastAPI, studio: Studio) -> None:
    ws = studio.ws

    @app.get("/studio/api/info", tags=["studio"], summary="Limits, grids and formats of the studio")
    def info():
        from bendlab import __version__

        busy = studio.jobs.running()
        return {"version": __version__,
                "limits": {"max_upload_bytes": ws.max_upload_bytes, "max_triangles": ws.max_triangles},
                "grids": list(GRIDS), "default_grid": DEFAULT_GRID, "formats": list(work_formats()),
                "busy": busy.to_dict() if busy else None}

    @app.get("/studio/api/models", tags=["studio"], summary="Thickness models of the --models folder")
    def models():
        return studio.models.list()

    @app.get("/studio/api/meshes", tags=["studio"], summary="Meshes of the workspace (and the example)")
    def meshes():
        return [m.to_dict() for m in ws.meshes()]

    @app.post("/studio/api/meshes", tags=["studio"], status_code=201, summary="Upload a mesh (raw bytes)")
    async def upload(request: Request, filename: str):
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > ws.max_upload_bytes:
            raise HTTPException(413, f"{int(declared) / 1e6:.1f} MB is over the upload limit of "
                                     f"{ws.max_upload_bytes / 1e6:.0f} MB")
        path = ws.new_upload_path(filename)
        size = 0
        try:
            with open(path, "wb") as fh:
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > ws.max_upload_bytes:
                        raise HTTPException(413, f"the upload is over the limit of {ws.max_upload_bytes / 1e6:.0f} MB")
                    fh.write(chunk)
            if size == 0:
                raise HTTPException(400, "the upload is empty: send the mesh file's bytes as the request body")
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        try:
            mesh, rep, entry, _ = await run_in_threadpool(studio.load, path.name, None)
        except MeshRefused as exc:
            if not exc.body["repairable"]:
                path.unlink(missing_ok=True)
            # a repairable one is kept, so the repair can work on it; the listing shows it like any mesh
            return JSONResponse(exc.body, status_code=422)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
        log.info("upload %s: %d bytes, %d faces", path.name, size, len(mesh.faces))
        return entry.to_dict() | {"faces": int(len(mesh.faces)), "vertices": int(len(mesh.vertices))}

    @app.post("/studio/api/meshes/{mesh_id}/repair", tags=["studio"], status_code=201,
              summary="Repair a refused mesh; report what moved")
    def repair(mesh_id: str):
        import trimesh

        from design.meshio import MeshError, load_mesh

        entry = ws.mesh(mesh_id)
        if entry.example:
            raise HTTPException(400, "the example needs no repair")
        try:
            fixed, rep = load_mesh(entry.path, repair=True, max_triangles=ws.max_triangles)
        except MeshError as exc:
            raise MeshRefused(entry, exc, prefix="the repair failed: ") from None
        original = trimesh.load(entry.path, force="mesh", process=False)
        out = ws.new_upload_path(f"{Path(entry.name).stem}-repaired.ply")
        fixed.export(out)
        return {"id": out.name, "repairs": rep.get("repairs", []), "problems_before": rep.get("problems", {}),
                "moved_mm": _moved(original, fixed), "faces": int(len(fixed.faces))}

    @app.post("/studio/api/meshes/{mesh_id}/open", tags=["studio"],
              summary="Open a mesh: a session now, or after its skeleton job")
    def open_mesh(mesh_id: str, body: dict | None = Body(default=None)):
        body = body or {}
        return studio.open(mesh_id, body.get("scale_to_mm"))


def work_formats():
    from bendlab.service.studio.workspace import MESH_FORMATS

    return MESH_FORMATS


def _job_routes(app: FastAPI, studio: Studio) -> None:
    @app.get("/studio/api/jobs/{job_id}", tags=["studio"], summary="State and progress of a job")
    def job(job_id: str):
        return studio.jobs.get(checked_id(job_id, "job id")).to_dict()

    @app.delete("/studio/api/jobs/{job_id}", tags=["studio"], summary="Cancel a job")
    def cancel(job_id: str):
        return studio.jobs.cancel(checked_id(job_id, "job id")).to_dict()

    @app.get("/studio/api/jobs/{job_id}/files/{name}", tags=["studio"], summary="A job's result file")
    def job_file(job_id: str, name: str):
        job = studio.jobs.get(checked_id(job_id, "job id"))
        if name not in _RESULT_FILES:
            raise HTTPException(404, f"no result file {name!r}: jobs give {', '.join(_RESULT_FILES)}")
        if job.state != "done":
            raise HTTPException(409, f"job {job.id} is {job.state}: its files are there once it is done")
        p = job.outdir / name
        if not p.is_file():
            raise HTTPException(404, f"job {job.id} ({job.kind}) made no {name}")
        download = name.replace("hollowed", f"hollowed-{job.id}")
        return FileResponse(p, media_type=_RESULT_FILES[name],
                            headers={"Content-Disposition": f'attachment; filename="{download}"'})


def _session_routes(app: FastAPI, studio: Studio) -> None:
    @app.get("/studio/api/sessions/{sid}", tags=["studio"], summary="Mesh, skeleton and sections of a session")
    def session(sid: str):
        o = studio.session(sid)
        if o.describe_cache is None:  # the session never changes: describe and encode it once
            out = o.session.describe()
            out["mesh"] |= {"id": o.mesh_id, "name": o.name, "scale": o.scale, "scale_to_mm": o.scale_to_mm}
            # encoded here, not by FastAPI's generic encoder, which takes 0.3 s over the 43k Armadillo's loops
            o.describe_cache = json.dumps(out, separators=(",", ":")).encode()
        return Response(o.describe_cache, media_type="application/json")

    @app.get("/studio/api/sessions/{sid}/geometry.bin", tags=["studio"], summary="The session's mesh, binary")
    def geometry(sid: str):
        m = studio.session(sid).session.mesh
        return Response(work.geometry_bytes(m.vertices, m.faces), media_type="application/octet-stream")

    @app.post("/studio/api/sessions/{sid}/field", tags=["studio"], summary="One field update (the socket's answer)")
    def field(sid: str, msg: dict = Body(...)):
        o = studio.session(sid)
        upd = studio.field(o, msg)
        return Response(upd.to_bytes(int(msg.get("seq", 0))), media_type="application/octet-stream")

    @app.post("/studio/api/sessions/{sid}/design", tags=["studio"], summary="The design document of a state")
    def design(sid: str, msg: dict = Body(...)):
        o = studio.session(sid)
        upd = studio.field(o, msg)
        doc = studio.design(o, msg, upd)
        return JSONResponse(doc, headers={"Content-Disposition": 'attachment; filename="design.json"'})

    @app.post("/studio/api/sessions/{sid}/hollow", tags=["studio"], status_code=202,
              summary="Hollow the mesh to the current field (a job)")
    def hollow(sid: str, msg: dict = Body(...)):
        o = studio.session(sid)
        grid = msg.get("grid", DEFAULT_GRID)
        if not isinstance(grid, int) or not 16 <= grid <= 512:
            raise HTTPException(400, f"grid {grid!r} refused: give nodes along the longest side, 16-512 "
                                     f"(the page offers {', '.join(map(str, GRIDS))})")
        upd = studio.field(o, msg)
        doc = studio.design(o, msg, upd)
        doc["hollow"] = {"grid": grid, "allow_thin": bool(msg.get("allow_thin", False))}

        def prepare(outdir: Path):
            np.save(outdir / "thickness.npy", upd.thickness_mm)
            (outdir / "design.json").write_text(json.dumps(doc, indent=1))

        job = studio.jobs.submit("hollow", work.hollow_job,
                                 {"path": str(o.path), "scale_to_mm": o.scale_to_mm, "grid": grid,
                                  "allow_thin": bool(msg.get("allow_thin", False)),
                                  "max_triangles": studio.ws.max_triangles, "executor": studio.executor},
                                 prepare=prepare)
        return {"job": job.id}

    @app.post("/studio/api/designs", tags=["studio"], summary="Load a design document: restore its state")
    def load_design(doc: dict = Body(...)):
        from design.studio import read_design_document

        mesh = doc.get("mesh") if isinstance(doc, dict) else None
        if not isinstance(mesh, dict) or "id" not in mesh:
            raise HTTPException(400, "not a studio design document (no mesh.id): download one from the studio")
        opened = studio.open(str(mesh["id"]), mesh.get("scale_to_mm"))
        if opened["job"] is not None:
            return opened | {"pending": True}
        o = studio.session(opened["session"])
        try:
            got = read_design_document(doc, o.session)
        except ValueError as exc:
            raise HTTPException(409, str(exc)) from None
        model = studio.models.get(str(got["model_id"]))
        notes = []
        if got.get("model_sha256") and got["model_sha256"] != model.sha256:
            notes.append(f"model {model.id!r} changed since the design was made (sha256 {got['model_sha256'][:12]} "
                         f"then, {model.sha256[:12]} now): the field is recomputed with the current file")
        rest = [np.asarray(b.points_mm, float) for b in o.session.skeleton.branches]
        targets = {str(k): np.asarray(t, float).tolist() for k, t in enumerate(got["targets"])
                   if not np.array_equal(np.asarray(t, float), rest[k])}
        return {"session": o.sid, "job": None, "mesh": o.mesh_id, "model": model.id, "method": got["method"],
                "targets": targets, "free_branches": got.get("free_branches"),
                "loads": [{"branch": int(ld.branch), "force_n": np.asarray(ld.force_n, float).tolist()}
                          for ld in got["loads"]], "notes": notes}


def _socket_route(app: FastAPI, studio: Studio) -> None:
    @app.websocket("/studio/ws/{sid}")
    async def field_socket(socket: WebSocket, sid: str):
        gate = getattr(app.state, "socket_gate", None)
        if gate is not None and not gate(socket):
            await socket.close(code=1008, reason="missing or wrong token, or a page of another site")
            return
        await socket.accept()
        try:
            opened = studio.session(sid)
        except HTTPException as exc:
            await socket.send_text(json.dumps({"seq": None, "error": exc.detail}))
            await socket.close(code=1008)
            return
        pending: list[str] = []
        wake, closed = asyncio.Event(), asyncio.Event()

        async def reader():
            # keep only the newest message: a drag sends faster than the field is recomputed when busy
            try:
                while True:
                    pending[:] = [await socket.receive_text()]
                    wake.set()
            finally:
                closed.set()
                wake.set()

        task = asyncio.create_task(reader())
        try:
            while True:
                await wake.wait()
                wake.clear()
                if not pending:
                    if closed.is_set():
                        break
                    continue
                text = pending.pop()
                seq = None
                try:
                    msg = json.loads(text)
                    seq = msg.get("seq") if isinstance(msg, dict) else None
                    upd = await run_in_threadpool(studio.field, opened, msg)
                    await socket.send_bytes(upd.to_bytes(int(seq or 0)))
                except HTTPException as exc:
                    await socket.send_text(json.dumps({"seq": seq, "error": exc.detail}))
                except (json.JSONDecodeError, TypeError, ValueError) as exc:
                    await socket.send_text(json.dumps({"seq": seq, "error": f"bad update message: {exc}"}))
        except (WebSocketDisconnect, RuntimeError):
            pass  # the page went away mid-answer
        finally:
            task.cancel()
