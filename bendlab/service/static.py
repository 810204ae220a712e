"""Static files of the service's pages (the studio's, the bench's), served from a folder of the package."""

from __future__ import annotations

from pathlib import Path

from fastapi import HTTPException
from fastapi.responses import FileResponse

#: Content types by suffix (anything else is served as bytes).
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8", ".json": "application/json", ".png": "image/png",
         ".svg": "image/svg+xml", ".txt": "text/plain; charset=utf-8", ".md": "text/plain; charset=utf-8"}


def static_file(folder: Path, rel: str, *, what: str) -> FileResponse:
    """The file ``rel`` under ``folder`` (a resolved path), or 404 naming ``what`` ("studio", "bench"):
    nothing outside the folder is served, whatever ``rel`` holds (``..``, links)."""
    p = (folder / rel).resolve()
    if not p.is_relative_to(folder) or not p.is_file():
        raise HTTPException(404, f"no {what} file {rel!r}")
    return FileResponse(p, media_type=TYPES.get(p.suffix.lower(), "application/octet-stream"),
                        headers={"Cache-Control": "no-cache"})
