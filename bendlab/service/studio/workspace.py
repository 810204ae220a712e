"""The studio's workspace folder: meshes, uploads, the skeleton cache, job folders, and the model shelf.

Layout::

    <workspace>/<name>.stl|obj|ply|off|3mf   meshes (uploads land here too)
    <workspace>/.studio/cache/<sha256>/skeleton.json   the rest skeleton of a scaled mesh, by its hash
    <workspace>/.studio/jobs/<job>/           a job's inputs, report and result files

Every id a client sends is a plain file name (:data:`ID_RE`, no ``..``); the path it names is resolved and
must stay inside the workspace, so a link to elsewhere is refused (403) and left out of listings.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fastapi import HTTPException

log = logging.getLogger(__name__)

ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
EXAMPLE_ID = "armadillo"
EXAMPLE_FILE = Path(__file__).resolve().parent / "examples" / "armadillo_43k.obj"
#: The Armadillo's units are arbitrary; the paper's figures and our tests take it 120 mm tall.
EXAMPLE_SCALE_TO_MM = 120.0
MESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".3mf")
#: Upload bounds said up front (GET /studio/api/info): a 2-million-triangle binary STL is 100 MB, an OBJ of
#: that size more; the studio is for parts a lab prints, which decimate to well under that.
DEFAULT_MAX_UPLOAD_BYTES = 64 * 1024 * 1024
DEFAULT_MAX_TRIANGLES = 2_000_000
_LINK_OUT = "links outside the workspace"


def checked_id(text: str, what: str = "name") -> str:
    """``text`` if it is a safe plain file name, else 400 naming what is allowed."""
    if not isinstance(text, str) or not ID_RE.match(text) or ".." in text:
        raise HTTPException(400, f"{what} {text!r} refused: use letters, digits, '_', '-' and '.', "
                                 "starting with a letter or digit, at most 100 characters, no '..'")
    return text


@dataclass(frozen=True)
class MeshEntry:
    id: str
    name: str
    path: Path
    example: bool
    scale_to_mm: float | None

    def to_dict(self) -> dict:
        return {"id": self.id, "name": self.name, "bytes": self.path.stat().st_size, "example": self.example,
                "scale_to_mm": self.scale_to_mm}


class Workspace:
    """The folder the studio reads meshes from and writes uploads, caches and job results to."""

    def __init__(self, root, *, max_upload_bytes=DEFAULT_MAX_UPLOAD_BYTES, max_triangles=DEFAULT_MAX_TRIANGLES):
        self.root = Path(root).resolve()
        if not self.root.is_dir():
            raise ValueError(f"workspace folder {root} does not exist (create it, or point --workspace elsewhere)")
        self.max_upload_bytes = int(max_upload_bytes)
        self.max_triangles = int(max_triangles)
        self.private = self.root / ".studio"
        (self.private / "cache").mkdir(parents=True, exist_ok=True)
        (self.private / "jobs").mkdir(parents=True, exist_ok=True)
        self._upload_lock = threading.Lock()

    # --- paths -----------------------------------------------------------------------------------------
    def inside(self, p: Path) -> bool:
        try:
            return p.resolve().is_relative_to(self.root)
        except OSError:
            return False

    def meshes(self) -> list[MeshEntry]:
        out = [MeshEntry(EXAMPLE_ID, "Armadillo (example, 43k triangles)", EXAMPLE_FILE, True, EXAMPLE_SCALE_TO_MM)]
        for p in sorted(self.root.iterdir()):
            if p.name.startswith(".") or p.suffix.lower() not in MESH_FORMATS or not ID_RE.match(p.name):
                continue
            if not self.inside(p):
                log.warning("not listing %s: it %s", p.name, _LINK_OUT)
                continue
            if p.is_file():
                out.append(MeshEntry(p.name, p.name, p, False, None))
        return out

    def mesh(self, mesh_id: str) -> MeshEntry:
        checked_id(mesh_id, "mesh id")
        if mesh_id == EXAMPLE_ID:
            return self.meshes()[0]
        p = self.root / mesh_id
        if p.is_symlink() and not self.inside(p):
            raise HTTPException(403, f"mesh {mesh_id!r} {_LINK_OUT}: it is not served")
        if p.suffix.lower() not in MESH_FORMATS or not p.is_file():
            raise HTTPException(404, f"no mesh {mesh_id!r} in the workspace")
        return MeshEntry(p.name, p.name, p, False, None)

    def _checked_key(self, path: Path, scale_to_mm) -> Path:
        st = path.stat()
        key = hashlib.sha256(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{scale_to_mm!r}".encode()).hexdigest()
        return self.private / "cache" / "checked" / f"{key}.npz"

    def checked_mesh(self, path: Path, scale_to_mm):
        """(mesh, load report) of a file already checked and scaled, or None: parsing and checking the 43k
        Armadillo takes about half a second of a first open's 2 s budget.  Keyed by path, size, modification
        time and scale, so an edited file is checked again."""
        import trimesh

        p = self._checked_key(path, scale_to_mm)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                mesh = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
                rep = json.loads(bytes(z["report"]).decode())
        except (OSError, ValueError, KeyError):
            return None  # a damaged cache entry is only a slower open
        return mesh, rep

    def keep_checked_mesh(self, path: Path, scale_to_mm, mesh, report) -> None:
        p = self._checked_key(path, scale_to_mm)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{threading.get_ident()}.tmp.npz")
        np.savez(tmp, vertices=np.asarray(mesh.vertices, float), faces=np.asarray(mesh.faces, np.int64),
                 report=np.frombuffer(json.dumps(report, default=str).encode(), np.uint8))
        tmp.replace(p)

    def skeleton_path(self, sha256: str) -> Path:
        return self.private / "cache" / sha256 / "skeleton.json"

    def job_dir(self, job_id: str) -> Path:
        return self.private / "jobs" / checked_id(job_id, "job id")

    # --- uploads ---------------------------------------------------------------------------------------
    def new_upload_path(self, filename: str) -> Path:
        """A fresh path in the workspace for an uploaded file (``name-2.stl`` when ``name.stl`` exists)."""
        name = str(filename)
        checked_id(name, "file name")  # a name with a folder in it is refused, not silently cut down
        suffix = Path(name).suffix.lower()
        if suffix not in MESH_FORMATS:
            raise HTTPException(400, f"file name {name!r}: unsupported format {suffix or '(none)'!r}; "
                                     f"use one of {', '.join(MESH_FORMATS)}")
        stem = Path(name).stem
        with self._upload_lock:
            p, k = self.root / name, 1
            while p.exists() or p.is_symlink() or p.name == EXAMPLE_ID:
                k += 1
                p = self.root / f"{stem}-{k}{suffix}"
            p.touch(exist_ok=False)  # reserve the name for this upload
        return p


@dataclass(frozen=True)
class ModelEntry:
    id: str
    path: Path
    sha256: str
    model: object

    def to_dict(self) -> dict:
        m = self.model
        env = m.envelope
        return {"id": self.id, "method": m.method, "sha256": self.sha256, "force_n": float(m.force_n),
                "free_length_mm": float(m.free_length_mm), "t_min_mm": float(env.t_min_mm),
                "t_max_mm": float(env.t_max_mm), "diameter_range_mm": [float(v) for v in env.diameter_range_mm],
                "metric_range_per_mm": [float(v) for v in env.metric_range_per_mm]}


class ModelShelf:
    """The thickness model files of a folder (``bendlab train`` output), loaded once each and kept while
    the file is unchanged (by size and modification time)."""

    def __init__(self, folder):
        self.folder = None if folder is None else Path(folder).resolve()
        if self.folder is not None and not self.folder.is_dir():
            raise ValueError(f"models folder {folder} does not exist")
        self._cache: dict[str, tuple[tuple, ModelEntry]] = {}
        self._lock = threading.Lock()

    def _files(self) -> list[Path]:
        if self.folder is None:
            return []
        out = []
        for p in sorted(self.folder.iterdir()):
            if p.name.startswith(".") or p.suffix.lower() != ".json" or not ID_RE.match(p.stem):
                continue
            try:
                if not p.resolve().is_relative_to(self.folder):
                    log.warning("not listing model %s: it links outside the models folder", p.name)
                    continue
            except OSError:
                continue
            if p.is_file():
                out.append(p)
        return out

    def list(self) -> list[dict]:
        out = []
        for p in self._files():
            try:
                out.append(self.get(p.stem).to_dict())
            except HTTPException as exc:
                out.append({"id": p.stem, "error": exc.detail})
        return out

    def get(self, model_id: str) -> ModelEntry:
        from design.models import load_model
        from design.models.campaign import file_sha256
        from design.models.fileformat import ModelFileError

        checked_id(model_id, "model id")
        if self.folder is None:
            raise HTTPException(404, "no models folder: start the service with --models <folder of model files>")
        p = self.folder / f"{model_id}.json"
        if p not in self._files():
            raise HTTPException(404, f"no model {model_id!r} in the models folder")
        st = p.stat()
        key = (st.st_size, st.st_mtime_ns)
        with self._lock:
            hit = self._cache.get(model_id)
            if hit and hit[0] == key:
                return hit[1]
            try:
                entry = ModelEntry(model_id, p, file_sha256(p), load_model(p))
            except (ModelFileError, OSError, ValueError) as exc:
                raise HTTPException(409, f"model {model_id!r} cannot be loaded: {exc}") from None
            self._cache[model_id] = (key, entry)
            return entry
